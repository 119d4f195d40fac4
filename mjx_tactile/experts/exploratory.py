"""Seed 002's scripted exploratory motion for ExploratoryInsertion, batched (Fig. 3).

Approach straight down until the object hits the hole's edge (the pads' shear jumps),
press in parallel until a shear threshold (a), then tilt the hand about the contact point
`tilt_angle` each way and back (b), and hold. `motion="press"` is the pressing-only
baseline of Table I: it keeps pressing where the other tilts. A slip detector stops a
crash: when most touching taxels sit at their friction cap (the object is sliding in the
grasp), the hand backs off and the episode is marked `slipped`.

The sample of an episode is its `sample_steps` steps from the collision on (seed 002 IV.B:
750 at 100 Hz, collision to the end of the tilt), so the press and the tilt must fit in
it: `press_max_steps + tilt_steps <= sample_steps`. The baseline is the reading at the
last settling step, before the insertion starts. The controller senses only the pads and
its own hand targets; the pivot is the object's nominal tip under the hand.
"""

import enum
import math

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env
from flax import struct
from ml_collections import config_dict

from core.trees import scan_batch, tree_where
from mjx_tactile.envs import mjx_env
from mjx_tactile.scenes import peg_insertion as scene


class Phase(enum.IntEnum):
  SETTLE = 0
  APPROACH = 1
  PRESS = 2
  TILT = 3
  HOLD = 4
  RETREAT = 5    # after a slip


PHASE_NAMES = tuple(p.name.lower() for p in Phase)
MOTIONS = ("press_tilt", "press")
TILT_AXES = ("x", "y")


def default_config() -> config_dict.ConfigDict:
  return config_dict.create(
      motion="press_tilt",        # or "press": the pressing-only baseline (Table I)
      settle_steps=5,             # steps held at home; the last one is the baseline
      approach_speed=0.02,        # m/s down towards the hole
      approach_depth=0.020,       # m below home at most; no collision by then: no sample
      collision_shear=2.0,        # N, summed |F_t| change that means the object hit the edge
      press_speed=0.01,           # m/s, the parallel press after the collision
      press_shear=60.0,           # N, summed |F_t| change that ends the press
      press_max_steps=150,        # steps
      tilt_angle=math.radians(10.0),   # rad each way (seed 002 III.B)
      tilt_steps=600,             # steps of the tilt: 0 -> +angle -> -angle -> 0
      tilt_axis="x",              # the hand axis it tilts about
      sample_steps=750,           # steps from the collision on (seed: 750 at 100 Hz)
      slip_ratio=0.95,            # |F_t| / (mu F_n) at which a taxel counts as sliding
      slip_fraction=0.5,          # of touching taxels sliding: a slip
      retreat_speed=0.02,         # m/s up after a slip
      sensor_range=(40.0, 8.0),   # N: the |F_n| and |F_t| changes scaled to 1 (uSkin range)
  )


_POSITIVE = ("approach_speed", "approach_depth", "collision_shear", "press_speed",
             "press_shear", "tilt_angle", "retreat_speed")
_STEPS = ("settle_steps", "press_max_steps", "tilt_steps", "sample_steps")


def validate(cfg: config_dict.ConfigDict) -> None:
  """Raise ValueError naming the field for a setting that would stall the motion or leave
  its sample shorter than the press and the tilt."""
  unknown = set(cfg.keys()) - set(default_config().keys())
  if unknown:
    raise ValueError(f"unknown expert field(s) {sorted(unknown)}; "
                     f"known: {sorted(default_config().keys())}")
  if cfg.motion not in MOTIONS:
    raise ValueError(f"expert.motion must be one of {MOTIONS}, got {cfg.motion!r}")
  if cfg.tilt_axis not in TILT_AXES:
    raise ValueError(f"expert.tilt_axis must be one of {TILT_AXES}, got {cfg.tilt_axis!r}")
  for name in _POSITIVE:
    if not cfg[name] > 0:
      raise ValueError(f"expert.{name} must be > 0, got {cfg[name]}")
  for name in _STEPS:
    if not (isinstance(cfg[name], int) and cfg[name] >= 1):
      raise ValueError(f"expert.{name} must be an integer >= 1, got {cfg[name]}")
  if cfg.tilt_angle > math.radians(30):
    raise ValueError(f"expert.tilt_angle must be <= 30 deg, got {math.degrees(cfg.tilt_angle)}")
  if cfg.press_max_steps + cfg.tilt_steps > cfg.sample_steps:
    raise ValueError(f"expert.press_max_steps + tilt_steps ({cfg.press_max_steps} + "
                     f"{cfg.tilt_steps}) must be <= sample_steps ({cfg.sample_steps}): the "
                     "sample runs from the collision to the end of the tilt")
  if not 0 < cfg.slip_ratio <= 1 or not 0 < cfg.slip_fraction <= 1:
    raise ValueError(f"expert.slip_ratio and slip_fraction must be in (0, 1], got "
                     f"{cfg.slip_ratio}, {cfg.slip_fraction}")
  if len(cfg.sensor_range) != 2 or min(cfg.sensor_range) <= 0:
    raise ValueError(f"expert.sensor_range must be two positive forces (F_n, F_t), got "
                     f"{tuple(cfg.sensor_range)}")


def steps_needed(cfg: config_dict.ConfigDict, ctrl_dt: float) -> int:
  """Env steps an episode may need: settling, the longest approach, then the sample."""
  approach = math.ceil(cfg.approach_depth / (cfg.approach_speed * ctrl_dt))
  return cfg.settle_steps + approach + cfg.sample_steps


def tilt_profile(k: jax.Array, steps: int, angle: float) -> jax.Array:
  """[] tilt after `k` of `steps` steps: 0 -> +angle -> -angle -> 0, piecewise linear."""
  u = jnp.clip(k / steps, 0.0, 1.0)
  return angle * jnp.where(u < 0.25, 4 * u, jnp.where(u < 0.75, 2 - 4 * u, 4 * u - 4))


def pivot_offset(theta: jax.Array, lever: float, axis: str) -> jax.Array:
  """[3] hand translation that keeps the point `lever` m below the hand fixed while the
  hand turns by `theta` about its x (or y) axis: v - R(theta) v with v = (0, 0, -lever)."""
  s, c = jnp.sin(theta), jnp.cos(theta)
  if axis == "x":    # R_x v = (0, lever sin, -lever cos)
    return jnp.stack([0.0 * s, -lever * s, lever * (c - 1.0)])
  return jnp.stack([lever * s, 0.0 * s, lever * (c - 1.0)])   # R_y v = (-lever sin, 0, ...)


@struct.dataclass
class MotionState:
  phase: jax.Array          # [] int32 Phase
  phase_steps: jax.Array    # [] int32 steps spent in the phase
  step: jax.Array           # [] int32 env steps so far
  collision_step: jax.Array  # [] int32 step of the collision; -1 before
  baseline: jax.Array       # [pads, N, 3] reading before the insertion
  press_z: jax.Array        # [] hand z target offset where the tilt starts, m
  target: jax.Array         # [6] hand target offset from home (m, rad)
  slipped: jax.Array        # [] bool


def init(obs) -> MotionState:
  return MotionState(phase=jnp.array(Phase.SETTLE, jnp.int32), phase_steps=jnp.zeros((), jnp.int32),
                     step=jnp.zeros((), jnp.int32), collision_step=jnp.array(-1, jnp.int32),
                     baseline=obs["tactile"], press_z=jnp.zeros(()), target=jnp.zeros(6),
                     slipped=jnp.zeros((), bool))


def sliding(tactile: jax.Array, friction: float, cfg) -> jax.Array:
  """[] bool: most touching taxels of `tactile` [pads, N, 3] at their friction cap."""
  normal = tactile[..., 0]
  shear = jnp.sqrt(jnp.sum(tactile[..., 1:] ** 2, -1) + 1e-20)
  touching = normal > 1e-6
  at_cap = touching & (shear >= cfg.slip_ratio * friction * jnp.maximum(normal, 1e-9))
  return jnp.sum(at_cap) > cfg.slip_fraction * jnp.maximum(jnp.sum(touching), 1)


def act(obs, motion: MotionState, cfg, lever: float, friction: float,
        dt: float) -> MotionState:
  """The next motion state (its `target` is the hand's) after reading `obs`."""
  delta = obs["tactile"] - motion.baseline
  shear_change = jnp.sum(jnp.abs(delta[..., 1:]))
  phase, k = motion.phase, motion.phase_steps
  slip = (phase >= Phase.PRESS) & (phase <= Phase.HOLD) & sliding(obs["tactile"], friction, cfg)
  down = motion.target[2]
  tilting = cfg.motion == "press_tilt"
  transitions = [
      (phase == Phase.SETTLE) & (k + 1 >= cfg.settle_steps),
      (phase == Phase.APPROACH) & (shear_change > cfg.collision_shear),
      (phase == Phase.PRESS) & ((shear_change > cfg.press_shear) | (k + 1 >= cfg.press_max_steps)),
      (phase == Phase.TILT) & (k + 1 >= cfg.tilt_steps),
      slip,
  ]
  next_phase = jnp.select(
      transitions, [Phase.APPROACH, Phase.PRESS, Phase.TILT if tilting else Phase.HOLD,
                    Phase.HOLD, Phase.RETREAT], phase).astype(jnp.int32)
  theta = tilt_profile(k + 1.0, cfg.tilt_steps, cfg.tilt_angle)
  z = jnp.select([phase == Phase.APPROACH, phase == Phase.PRESS, phase == Phase.RETREAT],
                 [down - cfg.approach_speed * dt, down - cfg.press_speed * dt,
                  down + cfg.retreat_speed * dt], down)
  axis = 3 if cfg.tilt_axis == "x" else 4
  in_tilt = phase == Phase.TILT
  tilt_target = (jnp.zeros(6).at[2].set(motion.press_z).at[axis].set(theta)
                 .at[:3].add(pivot_offset(theta, lever, cfg.tilt_axis)))
  target = jnp.where(in_tilt, tilt_target, motion.target.at[2].set(z))
  target = jnp.where(phase == Phase.RETREAT, target.at[3:].set(0.0), target)
  started_tilt = (phase == Phase.PRESS) & (next_phase != Phase.PRESS)
  collided = (phase == Phase.APPROACH) & (next_phase == Phase.PRESS)
  baseline = jnp.where(phase == Phase.SETTLE, obs["tactile"], motion.baseline)
  return MotionState(
      phase=next_phase, phase_steps=jnp.where(next_phase == phase, k + 1, 0),
      step=motion.step + 1,
      collision_step=jnp.where(collided, motion.step, motion.collision_step),
      baseline=baseline, press_z=jnp.where(started_tilt, z, motion.press_z), target=target,
      slipped=motion.slipped | slip)


@struct.dataclass
class Demonstrations:
  obs: dict                # each [T, B, ...]
  action: jax.Array        # [T, B, 6] env actions in [-1, 1]
  phase: jax.Array         # [T, B] int32 Phase
  length: jax.Array        # [B] int32 steps recorded: to the sample's end (T without one)
  collision_step: jax.Array  # [B] int32, -1: no collision
  baseline_step: jax.Array   # [B] int32
  slipped: jax.Array       # [B] bool
  success: jax.Array       # [B] bool: a full sample without a slip
  label: jax.Array         # [B, 2] mm, the object's offset from the hole centre
  direction: jax.Array     # [B] int32 offset direction index
  hole_pos: jax.Array      # [B, 3]


def episode_keys(seed: int, first: int, count: int) -> jax.Array:
  """[count] keys of episodes first..first+count-1, each a function of (seed, index)."""
  base = jax.random.PRNGKey(seed)
  return jax.vmap(lambda i: jax.random.fold_in(base, i))(jnp.arange(first, first + count))


def lever_arm(env: Env) -> float:
  """m from the hand origin down to the object's nominal tip: the tilt's pivot."""
  return scene.GRIPPER_BELOW_HAND + scene.peg_tip_offset(env.config.scene)


def make_run(env: Env, cfg: config_dict.ConfigDict, steps: int, scene_env: Env | None = None):
  """A jitted `(keys [B], scene) -> Demonstrations` running the motion in B envs for `steps`
  steps. With `scene_env` (`env` itself), `scene` is the scene of any env that shares
  programs with it (`scene_inputs(reference=env)`: another object size or mass) and one
  compile serves them all; without it `scene` is None (or left out)."""
  validate(cfg)
  need = steps_needed(cfg, env.config.ctrl_dt)
  if steps < need:
    raise ValueError(f"episode_length must be >= {need} steps for this motion (settle, "
                     f"approach of up to approach_depth, sample_steps); got {steps}")
  lever, dt = lever_arm(env), env.config.ctrl_dt
  friction = env.config.tactile.friction
  scale = jnp.asarray(env.action_range)

  def start(state):
    return state, init(state.obs), jnp.zeros((), bool)

  def body(carry):
    state, motion, finished = carry
    motion = act(state.obs, motion, cfg, lever, friction, dt)
    action = jnp.clip(motion.target / scale, -1.0, 1.0)
    stepped = env.step(state, action)
    record = ({**state.obs, "qpos": state.pipeline_state.qpos}, action, motion.phase)
    end = motion.collision_step + cfg.sample_steps
    finished = finished | (stepped.metrics["blowup"] > 0) | (
        (motion.collision_step >= 0) & (motion.step >= end))
    return (tree_where(finished, state, stepped), motion, finished), record

  def episodes(keys):
    first = jax.vmap(env.reset)(keys)
    (_, motion, _), (obs, action, phase) = scan_batch(start, body, first, steps)
    collided = motion.collision_step >= 0
    length = jnp.where(collided, jnp.minimum(motion.collision_step + cfg.sample_steps, steps),
                       steps).astype(jnp.int32)
    full = collided & (motion.collision_step + cfg.sample_steps <= steps)
    return Demonstrations(
        obs=obs, action=action, phase=phase, length=length,
        collision_step=motion.collision_step,
        baseline_step=jnp.full_like(length, cfg.settle_steps - 1), slipped=motion.slipped,
        success=full & ~motion.slipped, label=first.info["label"],
        direction=first.info["direction"], hole_pos=first.info["hole_pos"])

  def run(keys, scene=None):
    return mjx_env.run_on_scene(scene_env, scene, episodes, keys)

  return jax.jit(run)


def sample_window(tactile: np.ndarray, baseline_step: int, collision_step: int, steps: int,
                  grid: np.ndarray, sensor_range) -> np.ndarray:
  """[steps, H, W, pads * 3] one sample from an episode's `tactile` [T, pads, N, 3]
  (F_n, F_t1, F_t2): the `steps` steps from the collision on, minus the baseline reading,
  divided by the sensor range (F_n, F_t) and clipped to [-1, 1] (seed 002 IV.C)."""
  window = tactile[collision_step:collision_step + steps] - tactile[baseline_step]
  if len(window) != steps:
    raise ValueError(f"the episode has {len(tactile)} steps: too few for a sample of {steps} "
                     f"from its collision at step {collision_step}")
  scale = np.array([sensor_range[0], sensor_range[1], sensor_range[1]], np.float32)
  window = np.clip(window / scale, -1.0, 1.0)                 # [T, pads, N, 3]
  pixels = window[:, :, grid]                                 # [T, pads, H, W, 3]
  t, pads, h, w, c = pixels.shape
  return np.transpose(pixels, (0, 2, 3, 1, 4)).reshape(t, h, w, pads * c).astype(np.float32)


EMBODIMENT = "floating_hand"   # what exploratory episodes record as their embodiment
PADS = ("left", "right")


def episodes_from_demonstrations(demo: Demonstrations, env: Env, first_index: int, seed: int,
                                 config: dict):
  """Yield (episode arrays, attrs) per env of a batch, in the layout of
  mjx_tactile.datasets.episodes: `observations/tactile/<pad>` [T, N, 4] (depth, F_n, F_t1,
  F_t2), qpos, ee_pose and gripper_pose [T, 7], ft [T, 6], `action` [T, 6], `phase` [T];
  attrs carry what makes the sample (collision_step, baseline_step, sample_steps,
  sensor_range, taxel_grid [H, W] taxel ids) and its label (label_mm, direction, shape, motion)."""
  arrays = {k: np.asarray(v) for k, v in demo.obs.items()}
  action, phase = np.asarray(demo.action), np.asarray(demo.phase)
  forces = arrays["tactile"]                                   # [T, B, 2, N, 3]
  pads = np.concatenate([forces[..., :1] / env.config.tactile.normal_stiffness, forces], -1)
  expert = config["expert"]
  grid = env.tactile_sensors.grid_index(0).tolist()
  for b in range(action.shape[1]):
    steps = int(demo.length[b])
    episode = {
        "observations/qpos": arrays["qpos"][:steps, b],
        "observations/ee_pose": arrays["ee_pose"][:steps, b],
        "observations/gripper_pose": arrays["gripper_pose"][:steps, b],
        "observations/ft": arrays["ft"][:steps, b],
        "observations/tactile": {p: pads[:steps, b, i] for i, p in enumerate(PADS)},
        "action": action[:steps, b],
        "phase": phase[:steps, b].astype(np.int32),
    }
    attrs = {"scene": type(env).__name__, "config": config, "embodiment": EMBODIMENT,
             "seed": int(seed), "episode_index": int(first_index + b),
             "success": bool(demo.success[b]), "fps": float(1.0 / env.config.ctrl_dt),
             "label_mm": np.asarray(demo.label[b], np.float64).tolist(),
             "direction": int(demo.direction[b]), "shape": env.config.scene.peg_shape,
             "motion": expert["motion"], "collision_step": int(demo.collision_step[b]),
             "baseline_step": int(demo.baseline_step[b]), "slipped": bool(demo.slipped[b]),
             "sample_steps": int(expert["sample_steps"]),
             "sensor_range": [float(v) for v in expert["sensor_range"]], "taxel_grid": grid}
    yield episode, attrs
