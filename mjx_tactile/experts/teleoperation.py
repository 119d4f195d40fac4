"""A simulated teleoperator for PegInsertion: the scripted expert's strategy
(experts/peg_insertion: approach, contact, search, insert) performed the way people
perform it, so that no two demonstrations repeat their actions (issue 57; seed 001
records 300 human demonstrations, seed 000 teleoperated ones).

Each episode draws an operator style: a speed factor on every motion, how much of the
remaining error the hand corrects per step (a lag that people then correct), a detour on
the approach (people do not start over the hole), a spiral or a wiggle search, pauses,
and a hand tremor (a low-pass random walk). The strategy's own thresholds (contact,
drop) are the scripted expert's, so the demonstrations succeed about as often.
"""

import jax
import jax.numpy as jnp
from brax.envs.base import Env, State
from flax import struct
from ml_collections import config_dict

from mjx_tactile.experts import peg_insertion as scripted

PHASE_NAMES = scripted.PHASE_NAMES
episode_keys = scripted.episode_keys
Demonstrations = scripted.Demonstrations
_SPEEDS = ("descend_speed", "contact_speed", "spiral_speed", "insert_speed")
_RANGES = ("speed_range", "tracking_gain", "approach_detour", "pause_steps",
           "wiggle_frequency")


def default_config() -> config_dict.ConfigDict:
  cfg = scripted.default_config()
  cfg.update(
      speed_range=(0.6, 1.4),        # per-episode factor on every speed of the strategy
      tracking_gain=(0.5, 0.95),     # fraction of the hand's error corrected per step
      approach_detour=(0.002, 0.008),  # m: first to a waypoint this far, any direction
      wiggle_probability=0.5,        # operators who wiggle rather than spiral
      wiggle_frequency=(1.2, 2.2),   # ratio of the wiggle's y to x frequency
      pause_probability=0.02,        # per step, that a pause starts
      pause_steps=(2, 8),            # a pause's length, steps
      tremor_std=0.0002,             # m, steady-state std of the tremor per axis
      tremor_smoothing=0.8,          # AR(1) coefficient of the tremor per step
  )
  return cfg


def validate(cfg: config_dict.ConfigDict) -> None:
  """ValueError naming the field for a style setting that would stall or misfire it; the
  strategy's own fields are checked as the scripted expert checks them."""
  unknown = set(cfg.keys()) - set(default_config().keys())
  if unknown:
    raise ValueError(f"unknown teleoperation field(s) {sorted(unknown)}; "
                     f"known: {sorted(default_config().keys())}")
  scripted.validate(config_dict.ConfigDict(
      {k: cfg[k] for k in scripted.default_config().keys()}))
  for name in _RANGES:
    lo, hi = cfg[name]
    if not 0 <= lo <= hi:
      raise ValueError(f"expert.{name} must be (low, high) with 0 <= low <= high, "
                       f"got {tuple(cfg[name])}")
  if not 0 < cfg.speed_range[0]:
    raise ValueError(f"expert.speed_range must be above 0, got {tuple(cfg.speed_range)}")
  if not (0 < cfg.tracking_gain[0] and cfg.tracking_gain[1] <= 1):
    raise ValueError(f"expert.tracking_gain must be in (0, 1], got {tuple(cfg.tracking_gain)}")
  for name in ("wiggle_probability", "pause_probability"):
    if not 0 <= cfg[name] <= 1:
      raise ValueError(f"expert.{name} must be in [0, 1], got {cfg[name]}")
  if not 0 <= cfg.tremor_smoothing < 1:
    raise ValueError(f"expert.tremor_smoothing must be in [0, 1), got {cfg.tremor_smoothing}")
  if not 0 <= cfg.tremor_std <= 0.001:
    raise ValueError(f"expert.tremor_std must be in [0, 0.001] m (the clearance is 0.5-1 mm), "
                     f"got {cfg.tremor_std}")


@struct.dataclass
class Style:
  """One operator's way of doing the task, drawn per episode."""
  speed: jax.Array        # [] factor on every speed
  gain: jax.Array         # [] fraction of the error corrected per step
  detour: jax.Array       # [2] m, the approach's waypoint from home
  wiggle: jax.Array       # [] bool: wiggle search instead of the spiral
  wiggle_ratio: jax.Array  # [] y/x frequency ratio of the wiggle
  wiggle_phase: jax.Array  # [] rad


@struct.dataclass
class TeleopState:
  strategy: scripted.ExpertState
  style: Style
  command: jax.Array      # [3] m, where the operator's hand is being driven
  tremor: jax.Array       # [3] m
  detoured: jax.Array     # [] bool: the waypoint was reached
  pause_left: jax.Array   # [] int32 steps
  rng: jax.Array

  @property
  def phase(self) -> jax.Array:
    return self.strategy.phase


def _uniform(rng, low_high):
  return jax.random.uniform(rng, (), minval=low_high[0], maxval=low_high[1])


def init(state: State, rng: jax.Array, cfg: config_dict.ConfigDict) -> TeleopState:
  """The operator at an env's reset: a style, and the scripted strategy's belief."""
  keys = jax.random.split(rng, 8)
  angle = jax.random.uniform(keys[0], (), maxval=2 * jnp.pi)
  detour = _uniform(keys[1], cfg.approach_detour) * jnp.stack([jnp.cos(angle), jnp.sin(angle)])
  style = Style(speed=_uniform(keys[2], cfg.speed_range), gain=_uniform(keys[3], cfg.tracking_gain),
                detour=detour, wiggle=jax.random.bernoulli(keys[4], cfg.wiggle_probability),
                wiggle_ratio=_uniform(keys[5], cfg.wiggle_frequency),
                wiggle_phase=jax.random.uniform(keys[6], (), maxval=2 * jnp.pi))
  strategy = scripted.init(state, keys[7], _strategy_config(cfg, style.speed))
  return TeleopState(strategy=strategy, style=style, command=state.obs["ee_pose"][:3],
                     tremor=jnp.zeros(3), detoured=jnp.zeros((), bool),
                     pause_left=jnp.zeros((), jnp.int32), rng=jax.random.fold_in(rng, 1))


def _strategy_config(cfg, speed):
  """The scripted strategy's settings, its speeds scaled by the operator's (traced)."""
  fields = {k: cfg[k] for k in scripted.default_config().keys()}
  fields.update({k: fields[k] * speed for k in _SPEEDS})
  return _Fields(fields)


class _Fields:
  """Attribute access to a dict of (possibly traced) values: what scripted.act reads."""

  def __init__(self, fields: dict):
    self.__dict__.update(fields)


def _wiggle(strategy: scripted.ExpertState, style: Style, cfg) -> jax.Array:
  """[2] a Lissajous wiggle about the belief whose amplitude grows as the spiral's radius
  would, driven by the strategy's search clock (its spiral angle)."""
  t = strategy.spiral_angle
  amplitude = jnp.minimum(cfg.spiral_pitch * t / (2 * jnp.pi), cfg.spiral_max_radius)
  return strategy.hole_estimate + amplitude * jnp.stack(
      [jnp.sin(t), jnp.sin(style.wiggle_ratio * t + style.wiggle_phase)])


def act(obs, teleop: TeleopState, cfg: config_dict.ConfigDict, home: jax.Array,
        dt: float) -> tuple[jax.Array, TeleopState]:
  """Hand position target [3] (m, world) and the next state, for a step of `dt` s."""
  style = teleop.style
  strategy_cfg = _strategy_config(cfg, style.speed)
  target, strategy = scripted.act(obs, teleop.strategy, strategy_cfg, home, dt)
  searching = teleop.strategy.phase == scripted.Phase.ALIGN
  target = jnp.where(searching & style.wiggle,
                     jnp.concatenate([_wiggle(strategy, style, cfg), target[2:]]), target)

  # the approach first goes to a waypoint off to one side, at the home height
  waypoint = jnp.concatenate([home[:2] + style.detour, home[2:]])
  ee = obs["ee_pose"][:3]
  reached = jnp.max(jnp.abs(ee[:2] - waypoint[:2])) < cfg.approach_tolerance * 2
  detoured = teleop.detoured | reached
  step = cfg.descend_speed * style.speed * dt
  to_waypoint = teleop.command + jnp.clip(waypoint - teleop.command, -step, step)
  in_detour = ~detoured & (teleop.strategy.phase == scripted.Phase.APPROACH)
  target = jnp.where(in_detour, to_waypoint, target)
  # the strategy waits at the waypoint: its own target does not advance meanwhile
  strategy = jax.tree.map(lambda new, old: jnp.where(in_detour, old, new), strategy,
                          teleop.strategy)

  rng, k_pause, k_len, k_tremor = jax.random.split(teleop.rng, 4)
  starts = jax.random.bernoulli(k_pause, cfg.pause_probability) & (teleop.pause_left == 0)
  length = jax.random.randint(k_len, (), cfg.pause_steps[0], cfg.pause_steps[1] + 1)
  pause_left = jnp.where(starts, length, jnp.maximum(teleop.pause_left - 1, 0))
  pausing = pause_left > 0
  strategy = jax.tree.map(lambda new, old: jnp.where(pausing, old, new), strategy,
                          teleop.strategy)

  a = cfg.tremor_smoothing
  tremor = a * teleop.tremor + jnp.sqrt(1 - a * a) * cfg.tremor_std * jax.random.normal(
      k_tremor, (3,))
  command = jnp.where(pausing, teleop.command,
                      teleop.command + style.gain * (target - teleop.command))
  return command + tremor, teleop.replace(strategy=strategy, command=command, tremor=tremor,
                                          detoured=detoured, pause_left=pause_left, rng=rng)


CONTROLLER = scripted.Controller(validate, init, act)


def make_run(env: Env, cfg: config_dict.ConfigDict, steps: int):
  """A jitted `keys [B] -> Demonstrations` of B teleoperated episodes of `steps` steps."""
  return scripted.make_run(env, cfg, steps, controller=CONTROLLER)
