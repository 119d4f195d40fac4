"""ExploratoryInsertion: seed 002's shape-consistent insertion, sensed at 100 Hz.

The peg scene (cube, cylinder, ellipse, hexagon) with a 1.5-2 mm clearance and uSkin-like
pads of 6 x 4 taxels x 3 axes. Each episode offsets the hole 3-10 mm from under the object
in one of `offset_directions` (36: every 10 degrees, seed 002 IV.B). Insertion is along
-z, the seed's X; the seed's (dY, dZ) error is the object's offset from the hole centre
in the hole plane, here (x, y) in mm: `info["label"]`.

Action [6]: the hand's target pose (x, y, z, roll, pitch, yaw) as an offset from home,
normalised: target = clip(action, -1, 1) * action_range. Absolute targets make the
scripted motions (mjx_tactile/experts/exploratory.py) exact: a tilt about the contact
point is a rotation plus the translation that keeps the pivot in place.

Observations as PegInsertion's, except `tactile` [2, N, 3] (F_n, F_t1, F_t2): the shear is
elastic (`tactile.elastic_shear`, integrated every physics step), as uSkin measures the
skin's deformation, so a steady press keeps its shear.
"""

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import State
from ml_collections import config_dict
from mujoco import mjx

from mjx_tactile import tactile
from mjx_tactile.envs import peg_insertion


def default_config() -> config_dict.ConfigDict:
  base = peg_insertion.default_config()
  scene = base.scene
  scene.update(tactile_layout="uskin", clearance=0.0015, peg_size=0.020)
  return config_dict.create(
      scene=scene,
      ctrl_dt=0.01,                 # s: uSkin's 100 Hz (seed 002 IV.A)
      episode_length=1000,          # policy steps; the motions set their own length
      action_range=config_dict.create(position=0.03, rotation=0.35),   # m, rad at |a| = 1
      randomization=config_dict.create(
          hole_offset_min=0.003,    # m (seed 002 IV.B: 3-10 mm)
          hole_offset_max=0.010,
          hole_tilt_min=0.0,
          hole_tilt_max=0.0,
          grasp_misalignment_min=0.0,
          grasp_misalignment_max=0.0,
      ),
      offset_directions=36,         # directions of the offset, evenly spaced
      tactile=config_dict.create(
          normal_stiffness=2.0e4,   # N/m per taxel (k_n)
          shear_stiffness=2.0e3,    # N/m per taxel: the skin's elastic shear (k_s)
          friction=1.0,             # mu: the shear's cap, mu F_n
      ),
      grasp_offset=config_dict.create(x=0.0, z=0.0),
      success_depth=0.015,          # m, object tip below the hole surface
      audio=False,
      blowup_velocity=50.0,
      reward_config=config_dict.create(
          scales=config_dict.create(progress=1.0, success=10.0, blowup=-10.0)),
  )


def _validate(cfg: config_dict.ConfigDict) -> None:
  known = set(default_config().keys())
  unknown = set(cfg.keys()) - known
  if unknown:
    raise ValueError(f"unknown ExploratoryInsertion field(s) {sorted(unknown)}; known: "
                     f"{sorted(known)}")
  peg_insertion.check_rate_and_offsets(cfg, (20, 500))
  r = cfg.randomization
  for k in ("hole_tilt_min", "hole_tilt_max", "grasp_misalignment_min", "grasp_misalignment_max"):
    if r[k] != 0:
      raise ValueError(f"randomization.{k} must be 0 here: seed 002 has position errors only")
  if not 1 <= cfg.offset_directions <= 360:
    raise ValueError(f"offset_directions must be in [1, 360], got {cfg.offset_directions}")
  positive = {"action_range.position": cfg.action_range.position,
              "action_range.rotation": cfg.action_range.rotation,
              "tactile.normal_stiffness": cfg.tactile.normal_stiffness,
              "tactile.shear_stiffness": cfg.tactile.shear_stiffness,
              "tactile.friction": cfg.tactile.friction,
              "success_depth": cfg.success_depth, "blowup_velocity": cfg.blowup_velocity}
  for field, value in positive.items():
    if not value > 0:
      raise ValueError(f"{field} must be > 0, got {value}")
  if cfg.success_depth > cfg.scene.hole_depth:
    raise ValueError(f"success_depth must be in (0, scene.hole_depth={cfg.scene.hole_depth}] m, "
                     f"got {cfg.success_depth}")
  if cfg.audio:
    raise ValueError("audio must be False: ExploratoryInsertion senses touch only")


class ExploratoryInsertion(peg_insertion.PegInsertion):
  """Brax-compatible env: `reset(rng) -> State`, `step(state, action) -> State`."""
  default_config = staticmethod(default_config)
  validate_config = staticmethod(_validate)
  # the object's size, taper and mass reach its programs through the model and the hole
  # radius (the shear state is per episode; the pads read geom sizes from the model)
  SCENE_VALUE_FIELDS = ("scene.peg_size", "scene.peg_taper", "scene.shaft_density")

  def __init__(self, config: config_dict.ConfigDict | None = None):
    super().__init__(config)
    r = self._config.action_range
    self._action_range = np.array([r.position] * 3 + [r.rotation] * 3, np.float32)

  @property
  def action_range(self) -> np.ndarray:
    """[6] hand-target offset at action = 1: m for x, y, z; rad for the three rotations."""
    return self._action_range

  def _offset_direction(self, rng: jax.Array) -> jax.Array:
    n = self._config.offset_directions
    return jax.random.randint(rng, (), 0, n) * (2 * jnp.pi / n)

  def offset_direction_index(self, hole_pos: jax.Array) -> jax.Array:
    """[] int32 index k of the direction k * 360 / offset_directions degrees of `hole_pos`."""
    n = self._config.offset_directions
    angle = jnp.arctan2(hole_pos[1], hole_pos[0])
    return jnp.mod(jnp.round(angle / (2 * jnp.pi / n)), n).astype(jnp.int32)

  def reset(self, rng: jax.Array, randomization: dict | None = None) -> State:
    state = super().reset(rng, randomization)
    hole = state.info["hole_pos"]
    taxels = self._sensors.num_taxels[0]
    info = {**state.info, "shear": jnp.zeros((2, taxels, 2)),
            "label": -1e3 * hole[:2],   # mm: the object's offset from the hole centre
            "direction": self.offset_direction_index(hole)}
    return state.replace(info=info, obs=self._observation(state.pipeline_state, info))

  def step(self, state: State, action: jax.Array) -> State:
    cfg = self._config
    t = cfg.tactile
    target = jnp.clip(action, -1.0, 1.0) * self._action_range
    data = state.pipeline_state.replace(
        ctrl=state.pipeline_state.ctrl.at[self._hand_ctrl].set(target))

    def substep(carry, _):
      data, shear = carry
      data = mjx.step(self._mjx_model, data)
      reading = self._sensors.read(data, self._mjx_model.geom_size)
      shear = tactile.elastic_shear(shear, reading, cfg.scene.timestep,
                                    t.normal_stiffness, t.shear_stiffness, t.friction)
      return (data, shear), None

    (data, shear), _ = jax.lax.scan(substep, (data, state.info["shear"]), None,
                                    length=self._n_substeps)
    info = {**state.info, "target": target, "shear": shear,
            "step_count": state.info["step_count"] + 1}
    blowup = self._blown_up(data)
    data = self._recover(data, info, blowup)
    info = {**info, "shear": jnp.where(blowup, 0.0, shear)}
    obs = self._observation(data, info)
    obs = jax.tree.map(lambda x: jnp.where(blowup, jnp.zeros_like(x), x), obs)

    tip_local = self._tip_in_hole_frame(data, info)
    depth = -tip_local[2]
    success = self._success(tip_local)
    terms = {"progress": jnp.clip(depth / cfg.success_depth, -1.0, 1.0),
             "success": success.astype(jnp.float32), "blowup": blowup.astype(jnp.float32)}
    scales = cfg.reward_config.scales
    reward = sum(terms[k] * scales[k] for k in terms)
    reward = jnp.where(jnp.isfinite(reward), reward, scales["blowup"])
    metrics = {"insertion_depth": jnp.where(blowup, 0.0, depth),
               "success": success.astype(jnp.float32), "blowup": blowup.astype(jnp.float32)}
    return state.replace(pipeline_state=data, obs=obs, reward=reward,
                         done=(success | blowup).astype(jnp.float32), metrics=metrics, info=info)

  def _observation(self, data: mjx.Data, info: dict) -> dict:
    obs = super()._observation(data, info)
    shear = info.get("shear", jnp.zeros(obs["tactile"].shape[:-1] + (2,)))
    return {**obs, "tactile": jnp.concatenate([obs["tactile"][..., :1], shear], axis=-1)}
