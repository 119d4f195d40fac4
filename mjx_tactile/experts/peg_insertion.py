"""A tactile-guided scripted expert for PegInsertion, the way a blindfolded human inserts a
peg (MimicTouch, seed 000, appendix G): move over the base, descend to contact, search
with a spiral while pressing lightly, and insert once the peg drops.

It senses only the wrist F/T, the tactile pads and its own hand pose. Its one piece of
privileged knowledge is the hole position with a few millimetres of noise, as a human
knows roughly where the hole is. Everything is a pure function of (obs, ExpertState), so
the expert runs batched under jit (`run`).
"""

import enum
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
from brax.envs.base import Env, State
from flax import struct
from ml_collections import config_dict

from core.trees import scan_batch, tree_where


class Phase(enum.IntEnum):
  APPROACH = 0
  CONTACT = 1    # contact / fit: descend until the peg touches
  ALIGN = 2      # spiral search, pressing lightly
  INSERT = 3


PHASE_NAMES = tuple(p.name.lower() for p in Phase)


def default_config() -> config_dict.ConfigDict:
  return config_dict.create(
      hole_noise=0.002,          # m, std of the expert's hole-position estimate (per axis)
      hole_noise_max=0.004,      # m, clip of that error
      approach_tolerance=0.0008,  # m, xy error below which the descent starts
      descend_speed=0.03,        # m/s towards the surface
      fast_descent=0.006,        # m below home at descend_speed; then contact_speed (the
      contact_speed=0.01,        # m/s  surface is ~10 mm below, known roughly, as to a person)
      contact_force=1.0,         # N, F/T deviation that means contact
      contact_tactile=0.3,       # N, taxel normal-force change that means contact
      press_depth=0.0015,        # m, hand target below the contact height while searching
      drop_depth=0.0010,         # m, hand below the contact height: the peg fell in
      spiral_pitch=0.0009,       # m, radial growth per turn (< the 1 mm clearance)
      spiral_speed=0.02,         # m/s along the spiral
      spiral_max_radius=0.006,   # m, restart from the centre beyond this
      insert_speed=0.03,         # m/s
      hold_time=0.25,            # s of pushing recorded after the insertion succeeds
  )


_POSITIVE = ("descend_speed", "contact_speed", "contact_force", "contact_tactile",
             "spiral_pitch", "spiral_speed", "spiral_max_radius", "insert_speed",
             "approach_tolerance")
_NON_NEGATIVE = ("hole_noise", "hole_noise_max", "fast_descent", "press_depth", "drop_depth",
                 "hold_time")


def validate(cfg: config_dict.ConfigDict) -> None:
  """Raise ValueError naming the field for any expert setting that would stall or misfire
  it (a zero speed stalls the descent silently; a spiral pitch above 2 mm steps over a
  1 mm clearance)."""
  unknown = set(cfg.keys()) - set(default_config().keys())
  if unknown:
    raise ValueError(f"unknown expert field(s) {sorted(unknown)}; "
                     f"known: {sorted(default_config().keys())}")
  for name in _POSITIVE:
    if not cfg[name] > 0:
      raise ValueError(f"expert.{name} must be > 0, got {cfg[name]}")
  for name in _NON_NEGATIVE:
    if not cfg[name] >= 0:
      raise ValueError(f"expert.{name} must be >= 0, got {cfg[name]}")
  if cfg.spiral_pitch > 0.002:
    raise ValueError(f"expert.spiral_pitch must be <= 0.002 m (the widest clearance), "
                     f"got {cfg.spiral_pitch}")
  if cfg.spiral_max_radius < cfg.spiral_pitch:
    raise ValueError(f"expert.spiral_max_radius ({cfg.spiral_max_radius} m) must be >= "
                     f"spiral_pitch ({cfg.spiral_pitch} m), or the spiral never turns")


@struct.dataclass
class ExpertState:
  phase: jax.Array          # [] int32 Phase
  hole_estimate: jax.Array  # [2] believed hole xy, m
  contact_z: jax.Array      # [] hand height at first contact, m
  spiral_angle: jax.Array   # [] rad
  ft_rest: jax.Array        # [6] F/T before any contact (tare)
  tactile_rest: jax.Array   # [pads, N] taxel normal forces before any contact
  target: jax.Array         # [3] hand position the expert is driving to, m


def init(state: State, rng: jax.Array, cfg: config_dict.ConfigDict) -> ExpertState:
  """Expert state at an env's reset: a noisy belief of where the hole is."""
  error = jnp.clip(cfg.hole_noise * jax.random.normal(rng, (2,)),
                   -cfg.hole_noise_max, cfg.hole_noise_max)
  obs = state.obs
  return ExpertState(
      phase=jnp.array(Phase.APPROACH, jnp.int32),
      hole_estimate=state.info["hole_pos"][:2] + error,
      contact_z=obs["ee_pose"][2], spiral_angle=jnp.zeros(()),
      ft_rest=obs["ft"], tactile_rest=obs["tactile"][..., 0],
      target=obs["ee_pose"][:3])


def _in_contact(obs, expert: ExpertState, cfg) -> jax.Array:
  force = jnp.sqrt(jnp.sum((obs["ft"][:3] - expert.ft_rest[:3]) ** 2) + 1e-20)
  tactile = jnp.max(jnp.abs(obs["tactile"][..., 0] - expert.tactile_rest))
  return (force > cfg.contact_force) | (tactile > cfg.contact_tactile)


def act(obs, expert: ExpertState, cfg: config_dict.ConfigDict, home: jax.Array,
        dt: float) -> tuple[jax.Array, ExpertState]:
  """Hand position target [3] (m, world) and the next expert state, for a step of `dt` s.

  `home` [3] is the hand's home position; the caller turns targets into env actions.
  """
  descend, insert = cfg.descend_speed * dt, cfg.insert_speed * dt
  spiral_step = cfg.spiral_speed * dt
  ee = obs["ee_pose"][:3]
  phase = expert.phase
  xy_error = expert.hole_estimate - expert.target[:2]
  xy_step = jnp.clip(xy_error, -descend, descend)

  # APPROACH: over the believed hole at the home height.
  over_hole = jnp.max(jnp.abs(expert.hole_estimate - ee[:2])) < cfg.approach_tolerance
  approach_target = jnp.concatenate([expert.target[:2] + xy_step, home[2:3]])

  # CONTACT: straight down until touch, slowing where the surface is expected (a 3 mm
  # step into a stiff surface is a 10 N impact).
  contact = _in_contact(obs, expert, cfg)
  near_surface = expert.target[2] < home[2] - cfg.fast_descent
  down = jnp.where(near_surface, cfg.contact_speed * dt, descend)
  contact_target = jnp.concatenate([expert.target[:2], expert.target[2:3] - down])

  # ALIGN: an Archimedean spiral about the belief, pressed press_depth below contact.
  angle = expert.spiral_angle
  radius = cfg.spiral_pitch * angle / (2 * jnp.pi)
  d_angle = spiral_step / jnp.maximum(radius, spiral_step)
  next_angle = jnp.where(radius > cfg.spiral_max_radius, 0.0, angle + d_angle)
  next_radius = cfg.spiral_pitch * next_angle / (2 * jnp.pi)
  spiral_xy = (expert.hole_estimate
               + next_radius * jnp.stack([jnp.cos(next_angle), jnp.sin(next_angle)]))
  align_target = jnp.concatenate([spiral_xy, expert.contact_z[None] - cfg.press_depth])
  dropped = ee[2] < expert.contact_z - cfg.drop_depth - 1e-4

  # INSERT: straight down from where the peg fell in.
  insert_target = jnp.concatenate([expert.target[:2], expert.target[2:3] - insert])

  targets = jnp.stack([approach_target, contact_target, align_target, insert_target])
  next_phase = jnp.select(
      [(phase == Phase.APPROACH) & over_hole,
       (phase == Phase.CONTACT) & contact,
       (phase == Phase.ALIGN) & dropped],
      [Phase.CONTACT, Phase.ALIGN, Phase.INSERT], phase).astype(jnp.int32)
  target = targets[phase]
  expert = expert.replace(
      phase=next_phase, target=target,
      contact_z=jnp.where((phase == Phase.CONTACT) & contact, ee[2], expert.contact_z),
      spiral_angle=jnp.where(phase == Phase.ALIGN, next_angle, expert.spiral_angle))
  return target, expert


class Controller(NamedTuple):
  """A demonstrator of PegInsertion: `validate(cfg)`, `init(state, rng, cfg) -> its state`,
  `act(obs, its state, cfg, home, dt) -> (hand target [3], its state)`."""
  validate: Callable
  init: Callable
  act: Callable


SCRIPTED = Controller(validate, init, act)


@struct.dataclass
class Demonstrations:
  obs: dict             # each [T, B, ...]
  action: jax.Array     # [T, B, 6] env actions in [-1, 1]
  phase: jax.Array      # [T, B] int32 Phase
  valid: jax.Array      # [T, B] bool: step belongs to the episode
  success: jax.Array    # [B] bool
  length: jax.Array     # [B] int32 steps: to success plus hold_time (T if no success)
  hole_pos: jax.Array   # [B, 3]


def episode_keys(seed: int, first: int, count: int) -> jax.Array:
  """[count] keys of episodes first..first+count-1: each episode's key depends only on
  (seed, its index), so a dataset is the same however it is cut into batches."""
  base = jax.random.PRNGKey(seed)
  return jax.vmap(lambda i: jax.random.fold_in(base, i))(jnp.arange(first, first + count))


def make_run(env: Env, cfg: config_dict.ConfigDict, steps: int,
             controller: Controller | None = None):
  """A jitted `keys [B] -> Demonstrations` running the expert in B envs for `steps` steps.
  An episode is frozen `hold_time` after it succeeds, or at a blow-up; `valid` marks its steps.

  `controller`: another demonstrator of the task (experts/teleoperation), whose state has
  a `phase`; default this expert.
  """
  ctrl = controller or SCRIPTED
  ctrl.validate(cfg)
  scale = jnp.array([env.config.action_scale.position] * 3)

  hold_steps = round(cfg.hold_time / env.config.ctrl_dt)

  def start(rng):
    rng_reset, rng_expert = jax.random.split(rng)
    state = env.reset(rng_reset)
    expert = ctrl.init(state, rng_expert, cfg)
    home = state.obs["ee_pose"][:3]
    return (state, expert, jnp.zeros((), bool), jnp.zeros((), bool), jnp.zeros((), jnp.int32),
            home)

  def body(carry):
    state, expert, finished, succeeded, since_success, home = carry
    target, next_expert = ctrl.act(state.obs, expert, cfg, home, env.config.ctrl_dt)
    # env targets are hand-joint offsets from home; they move at most action_scale a step
    delta = (target - home) - state.info["target"][:3]
    action = jnp.concatenate([jnp.clip(delta / scale, -1.0, 1.0), jnp.zeros(3)])
    stepped = env.step(state, action)
    record = ({**state.obs, "qpos": state.pipeline_state.qpos}, action, expert.phase, ~finished)
    state = tree_where(finished, state, stepped)
    expert = tree_where(finished, expert, next_expert)
    # after success the expert keeps pushing for hold_time, as a person stops only once
    # the peg is felt home; a blow-up ends the episode at once
    succeeded = succeeded | (~finished & (stepped.metrics["success"] > 0))
    since_success = jnp.where(succeeded, since_success + 1, 0)
    finished = finished | (stepped.metrics["blowup"] > 0) | (since_success > hold_steps)
    return (state, expert, finished, succeeded, since_success, home), record

  def run(keys):
    final, (obs, action, phase, valid) = scan_batch(start, body, keys, steps)
    state, _, _, success, _, _ = final
    return Demonstrations(obs=obs, action=action, phase=phase, valid=valid, success=success,
                          length=jnp.sum(valid, axis=0).astype(jnp.int32),
                          hole_pos=state.info["hole_pos"])

  return jax.jit(run)
