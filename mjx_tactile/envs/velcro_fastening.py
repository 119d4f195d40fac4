"""VelcroFastening (seed 003, Fig. 8): grasp a standing Velcro strip, feel which face is
hook and which loop, lay it loop side down on the fixed hook-side-up strip, and press it
home with the other hand.

Each episode draws the standing strip's orientation (`randomization.hook_flip_probability`):
with no flip its hook face looks +y, flipped -y; the expert must roll it a quarter turn one
way or the other so that its loop face ends up down. The faces look the same (tactile-only
textures, scenes/velcro.py).

Action [14], observations: envs/bimanual.py. The left arm grasps, the right arm presses.

Subtasks, as seed 003 defines them (Sec. V-A, Fig. 8):
- Grasp: both left pads touch strip_b and it is lifted `grasp_lift` above its start;
- Align: strip_b lies loop side down (within `align_angle`) over strip_a, overlapping it by
  at least `fasten_area` of its face, within `align_height` above it;
- Fasten: aligned, in contact, and pressed onto strip_a with at least `fasten_force` for
  `fasten_time` without a break: hook engages loop.
"""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from ml_collections import config_dict
from mujoco import mjx

from mjx_tactile import mjx_internals
from mjx_tactile.envs import bimanual
from mjx_tactile.scenes import velcro as scene


def default_config() -> config_dict.ConfigDict:
  cfg = bimanual.common_config()
  cfg.scene = scene.default_config()
  cfg.randomization = config_dict.create(
      hook_flip_probability=0.5,    # chance that strip_b's hook face looks -y
      strip_offset_max=0.004,       # m, uniform strip_b position noise per axis
  )
  cfg.grasp_lift = 0.010            # m
  cfg.align_angle = 0.3             # rad
  cfg.align_height = 0.015          # m, strip_b's loop face above strip_a's top
  cfg.fasten_area = 0.6             # fraction of strip_b's face over strip_a
  cfg.fasten_force = 2.0            # N, normal force strip_b -> strip_a
  cfg.fasten_time = 0.5             # s
  cfg.reward_config = config_dict.create(
      scales=config_dict.create(grasp=0.5, align=1.0, fasten=10.0, blowup=-10.0))
  return cfg


def _validate(cfg: config_dict.ConfigDict) -> None:
  bimanual.validate_common(cfg, cfg.scene.rig.timestep)
  scene.validate(cfg.scene)
  r = cfg.randomization
  if not 0 <= r.hook_flip_probability <= 1:
    raise ValueError(f"randomization.hook_flip_probability must be in [0, 1], got "
                     f"{r.hook_flip_probability}")
  if not 0 <= r.strip_offset_max <= 0.01:
    raise ValueError(f"randomization.strip_offset_max must be in [0, 0.01] m, got "
                     f"{r.strip_offset_max}")
  if not 0 < cfg.fasten_area <= 1:
    raise ValueError(f"fasten_area must be in (0, 1] (a fraction of strip_b's face), got "
                     f"{cfg.fasten_area}")
  for field in ("grasp_lift", "align_angle", "align_height", "fasten_force", "fasten_time"):
    if not cfg[field] > 0:
      raise ValueError(f"{field} must be > 0, got {cfg[field]}")


class VelcroFastening(bimanual.BimanualEnv):
  SUBTASKS = ("grasp", "align", "fasten")

  def __init__(self, config: config_dict.ConfigDict | None = None):
    cfg = config if config is not None else default_config()
    _validate(cfg)
    m = scene.load(cfg.scene)
    super().__init__(cfg, m, scene.distance_offsets(cfg.scene))
    name2id = lambda kind, name: mujoco.mj_name2id(m, kind, name)
    self._strip_body = name2id(mujoco.mjtObj.mjOBJ_BODY, "strip_b")
    self._strip_qpos = int(m.jnt_qposadr[name2id(mujoco.mjtObj.mjOBJ_JOINT, "strip_b_root")])
    self._fasten_steps = int(round(cfg.fasten_time / cfg.ctrl_dt))
    self._pair = np.array([m.geom("strip_a").id, m.geom("strip_b").id])

  def _initial_qpos(self, rng, values):
    k_flip, k_pos = jax.random.split(rng)
    flip = jax.random.bernoulli(k_flip, values["hook_flip_probability"])
    noise = values["strip_offset_max"]
    offset = jax.random.uniform(k_pos, (3,), minval=-noise, maxval=noise)
    pos = jnp.asarray(self._config.scene.strip_b_start, jnp.float32) + offset
    quat = jnp.where(flip, jnp.array([0.0, 1.0, 0.0, 0.0]), jnp.array([1.0, 0.0, 0.0, 0.0]))
    qpos = jnp.asarray(self._mj_model.qpos0, jnp.float32)
    qpos = qpos.at[self._strip_qpos:self._strip_qpos + 7].set(jnp.concatenate([pos, quat]))
    grasp = pos + jnp.array([self._config.scene.grasp_offset, 0.0, 0.0])
    return qpos, {"hook_flipped": flip, "strip_start": pos, "grasp_point": grasp,
                  "press_steps": jnp.zeros((), jnp.int32)}

  def press_force(self, data: mjx.Data) -> jax.Array:
    """Normal force between strip_b and strip_a (pyramid rows summed), N."""
    contact = mjx_internals.contacts(data)
    geom = jnp.sort(contact.geom, axis=1)
    ours = jnp.all(geom == jnp.asarray(np.sort(self._pair)), axis=1) & (contact.dist < 0)
    rows = contact.efc_address[:, None] + jnp.arange(4)[None]     # pyramidal, condim 3
    force = jnp.sum(mjx_internals.efc_force(data)[rows], axis=1)
    return jnp.sum(jnp.where(ours, force, 0.0))

  def overlap_fraction(self, data: mjx.Data) -> jax.Array:
    """Fraction of strip_b's face over strip_a's, from their footprints (axis-aligned)."""
    c = self._config.scene
    centre = data.xpos[self._strip_body]
    a = jnp.asarray(c.strip_a_pos)
    dx = jnp.clip(jnp.minimum(centre[0] + c.strip_b_length / 2, a[0] + c.strip_a_length / 2)
                  - jnp.maximum(centre[0] - c.strip_b_length / 2, a[0] - c.strip_a_length / 2), 0.0)
    dy = jnp.clip(c.strip_width - jnp.abs(centre[1] - a[1]), 0.0)
    return dx * dy / (c.strip_b_length * c.strip_width)

  def hook_normal(self, data: mjx.Data) -> jax.Array:
    """[3] world direction of strip_b's hook face (its loop face looks the other way)."""
    return data.xmat[self._strip_body][:, 1]

  def _subtask_conditions(self, data, info):
    cfg = self._config
    depth = self.tactile_reading(data).depth
    held = jnp.all(jnp.max(depth[:2], axis=1) > 0)
    lifted = data.xpos[self._strip_body][2] > info["strip_start"][2] + cfg.grasp_lift
    grasp = held & lifted
    loop_down = self.hook_normal(data)[2] > jnp.cos(cfg.align_angle)
    height = (data.xpos[self._strip_body][2] - cfg.scene.strip_thickness / 2
              - scene.strip_a_top(cfg.scene))
    over = self.overlap_fraction(data) >= cfg.fasten_area
    align = loop_down & over & (height < cfg.align_height)
    pressed = align & (self.press_force(data) >= cfg.fasten_force)
    press_steps = jnp.where(pressed, info["press_steps"] + 1, 0)
    fasten = press_steps >= self._fasten_steps
    return jnp.stack([grasp, align, fasten]), {**info, "press_steps": press_steps}
