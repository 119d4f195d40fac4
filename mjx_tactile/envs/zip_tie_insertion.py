"""ZipTieInsertion (seed 003, Fig. 7): grasp a standing zip-tie strap, feel which face
carries the teeth, turn it so that the teeth face the head's pawl, and insert it.

Each episode draws which face is up (`randomization.teeth_flip_probability`): with no flip
the teeth face +y, the head's pawl side; flipped, they face -y and the strap must be
rolled half a turn about its long axis before it will go in. The faces look the same to
the cameras (the teeth are a tactile-only texture, scenes/zip_tie.py).

Action [14], observations: envs/bimanual.py. The right arm is free; the left one grasps.

Subtasks, as seed 003 defines them (Sec. V-A, Fig. 7):
- Grasp: both left pads touch the strap and it is lifted `grasp_lift` above its start;
- Align: the strap's tip is in front of the slot entrance, within `align_tolerance` of its
  axis, pointing along it, with the toothed side towards the pawl side (+y);
- Insert: the tip is `insert_depth` past the slot's exit, within the slot.
"""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from ml_collections import config_dict
from mujoco import mjx

from mjx_tactile.envs import bimanual
from mjx_tactile.scenes import zip_tie as scene


def default_config() -> config_dict.ConfigDict:
  cfg = bimanual.common_config()
  cfg.scene = scene.default_config()
  cfg.randomization = config_dict.create(
      teeth_flip_probability=0.5,   # chance that the teeth face -y (away from the pawl)
      strap_offset_max=0.004,       # m, uniform strap position noise per axis (x, y, z)
  )
  cfg.grasp_lift = 0.010            # m
  cfg.align_tolerance = 0.002       # m, tip off the slot axis (y and z)
  cfg.align_standoff = 0.025        # m, how far before the entrance the tip may be
  cfg.align_angle = 0.35            # rad, strap axis and teeth normal within this
  cfg.insert_depth = 0.008          # m, tip past the slot's exit
  cfg.reward_config = config_dict.create(
      scales=config_dict.create(grasp=0.5, align=1.0, insert=10.0, blowup=-10.0))
  return cfg


def _validate(cfg: config_dict.ConfigDict) -> None:
  bimanual.validate_common(cfg, cfg.scene.rig.timestep)
  scene.validate(cfg.scene)
  r = cfg.randomization
  if not 0 <= r.teeth_flip_probability <= 1:
    raise ValueError(f"randomization.teeth_flip_probability must be in [0, 1], got "
                     f"{r.teeth_flip_probability}")
  if not 0 <= r.strap_offset_max <= 0.01:
    raise ValueError(f"randomization.strap_offset_max must be in [0, 0.01] m, got "
                     f"{r.strap_offset_max}")
  positive = {"grasp_lift": cfg.grasp_lift, "align_tolerance": cfg.align_tolerance,
              "align_standoff": cfg.align_standoff, "align_angle": cfg.align_angle,
              "insert_depth": cfg.insert_depth}
  for field, value in positive.items():
    if not value > 0:
      raise ValueError(f"{field} must be > 0, got {value}")
  if cfg.insert_depth > scene.tip_offset(cfg.scene) - cfg.scene.slot_length:
    raise ValueError("insert_depth must be <= "
                     f"{scene.tip_offset(cfg.scene) - cfg.scene.slot_length} m "
                     f"(the strap's insertable length past the slot), got {cfg.insert_depth}")


class ZipTieInsertion(bimanual.BimanualEnv):
  SUBTASKS = ("grasp", "align", "insert")

  def __init__(self, config: config_dict.ConfigDict | None = None):
    cfg = config if config is not None else default_config()
    _validate(cfg)
    m = scene.load(cfg.scene)
    super().__init__(cfg, m, scene.distance_offsets(cfg.scene))
    name2id = lambda kind, name: mujoco.mj_name2id(m, kind, name)
    self._strap_body = name2id(mujoco.mjtObj.mjOBJ_BODY, "strap_0")
    self._strap_geom = name2id(mujoco.mjtObj.mjOBJ_GEOM, "strap_0")
    self._strap_qpos = int(m.jnt_qposadr[name2id(mujoco.mjtObj.mjOBJ_JOINT, "strap_root")])
    self._tip_site = name2id(mujoco.mjtObj.mjOBJ_SITE, "strap_tip")
    self._grasp_site = name2id(mujoco.mjtObj.mjOBJ_SITE, "strap_grasp")
    self._head_pos = np.asarray(cfg.scene.head_pos, np.float32)

  def _initial_qpos(self, rng, values):
    k_flip, k_pos = jax.random.split(rng)
    flip = jax.random.bernoulli(k_flip, values["teeth_flip_probability"])
    noise = values["strap_offset_max"]
    offset = jax.random.uniform(k_pos, (3,), minval=-noise, maxval=noise)
    pos = jnp.asarray(self._config.scene.strap_start, jnp.float32) + offset
    quat = jnp.where(flip, jnp.array([0.0, 1.0, 0.0, 0.0]), jnp.array([1.0, 0.0, 0.0, 0.0]))
    qpos = jnp.asarray(self._mj_model.qpos0, jnp.float32)
    qpos = qpos.at[self._strap_qpos:self._strap_qpos + 7].set(jnp.concatenate([pos, quat]))
    # where the strap's grasp point starts: a person sees where the strap stands
    grasp = pos + jnp.array([self._config.scene.grasp_offset, 0.0, 0.0])
    return qpos, {"teeth_flipped": flip, "strap_start": pos, "grasp_point": grasp}

  def tip_in_head_frame(self, data: mjx.Data) -> jax.Array:
    """[3] strap tip relative to the slot entrance (the head is not rotated), m."""
    return data.site_xpos[self._tip_site] - jnp.asarray(self._head_pos)

  def teeth_normal(self, data: mjx.Data) -> jax.Array:
    """[3] world direction the toothed face points to."""
    return data.xmat[self._strap_body][:, 1]

  def _subtask_conditions(self, data, info):
    cfg = self._config
    depth = self.tactile_reading(data).depth          # [4, N]
    held = jnp.all(jnp.max(depth[:2], axis=1) > 0)
    lifted = data.xpos[self._strap_body][2] > info["strap_start"][2] + cfg.grasp_lift
    grasp = held & lifted
    tip = self.tip_in_head_frame(data)
    axis = data.xmat[self._strap_body][:, 0]
    cos_max = jnp.cos(cfg.align_angle)
    oriented = (axis[0] > cos_max) & (self.teeth_normal(data)[1] > cos_max)
    on_axis = jnp.max(jnp.abs(tip[1:])) < cfg.align_tolerance
    before = (tip[0] > -cfg.align_standoff) & (tip[0] < cfg.scene.slot_length)
    align = oriented & on_axis & before
    inside = jnp.max(jnp.abs(tip[1:])) < cfg.scene.strap_width / 2
    insert = (tip[0] > cfg.scene.slot_length + cfg.insert_depth) & inside & oriented
    return jnp.stack([grasp, align, insert]), info
