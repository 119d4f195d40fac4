"""Scripted bimanual tactile experts for ZipTieInsertion and VelcroFastening (seed 003,
Figs. 7 and 8): Grasp, feel the texture, Align by the strategy that texture calls for,
then Insert or Fasten.

The expert feels which face is which as the seed's operator does, from the pads: after
closing on the strap it compares the texture energy of the two pads of the grasping hand
(`texture_energy`: mean |second difference| of taxel depth inside the contact, which is
blind to the smooth depth field of a flat contact and large on teeth or hooks). Where the
objects stand is given to it (a person sees that; the seed calls those subtasks vision
based), with `position_noise`. A `blind` expert guesses the face with a coin instead; it
should succeed at Align about half the time.

Everything is a pure function of (obs, ExpertState), batched under jit (`make_run`), as the
peg expert (experts/peg_insertion.py).
"""

import enum

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env
from flax import struct
from ml_collections import config_dict

from core.trees import scan_batch, tree_where


class Phase(enum.IntEnum):
  APPROACH = 0   # over the grasp point, fingers open
  DESCEND = 1
  CLOSE = 2      # close and feel
  LIFT = 3
  ROTATE = 4     # the strategy the texture calls for
  PLACE = 5      # zip tie: before the slot; Velcro: over the fixed strip
  FINISH = 6     # zip tie: insert; Velcro: lower, press with the right hand


PHASE_NAMES = tuple(p.name.lower() for p in Phase)


def default_config() -> config_dict.ConfigDict:
  return config_dict.create(
      blind=False,               # guess the face instead of feeling it
      position_noise=0.0005,     # m, std of the expert's estimate of where the strap stands
      approach_height=0.03,      # m above the grasp point
      reach_tolerance=0.0015,    # m, hand within this of its goal ends a move
      close_time=0.5,            # s with the fingers closing before the texture is read
      # s over which the gripper command ramps from open to closed: closed at once, the
      # first pad to arrive drives the light strap into the second and pinches it out
      close_ramp=0.3,
      contact_force=0.05,        # N, taxel normal force that counts as contact
      insert_speed=0.03,         # m/s
      standoff=0.010,            # m, tip before the slot entrance before inserting
      insert_travel=0.035,       # m, from the standoff
      press_depth=0.006,         # m, Velcro: right hand target below the strip's top
      settle_time=0.3,           # s of waiting after a rotation
  )


def validate(cfg: config_dict.ConfigDict) -> None:
  unknown = set(cfg.keys()) - set(default_config().keys())
  if unknown:
    raise ValueError(f"unknown expert field(s) {sorted(unknown)}; "
                     f"known: {sorted(default_config().keys())}")
  for name in ("approach_height", "reach_tolerance", "close_time", "close_ramp", "contact_force",
               "insert_speed", "insert_travel"):
    if not cfg[name] > 0:
      raise ValueError(f"expert.{name} must be > 0, got {cfg[name]}")
  for name in ("position_noise", "standoff", "press_depth", "settle_time"):
    if not cfg[name] >= 0:
      raise ValueError(f"expert.{name} must be >= 0, got {cfg[name]}")


def texture_energy(normal_force: jax.Array, grid: np.ndarray, threshold: float) -> jax.Array:
  """[P] texture energy of pads with taxel normal forces [P, N] on a [H, W] grid.

  The mean absolute second difference of the force along both grid axes, over taxel
  triples all in contact (> threshold). A flat or tilted contact gives ~0 (its depth is
  smooth); teeth or hooks under the pad give a large value.
  """
  img = normal_force[:, jnp.asarray(grid)]               # [P, H, W]
  touch = img > threshold
  total, count = 0.0, 0.0
  for axis in (1, 2):
    n = img.shape[axis]
    a, b, c = (jax.lax.slice_in_dim(img, k, n - 2 + k, axis=axis) for k in range(3))
    ta, tb, tc = (jax.lax.slice_in_dim(touch, k, n - 2 + k, axis=axis) for k in range(3))
    valid = ta & tb & tc
    total = total + jnp.sum(jnp.where(valid, jnp.abs(a - 2 * b + c), 0.0), axis=(1, 2))
    count = count + jnp.sum(valid, axis=(1, 2))
  return total / jnp.maximum(count, 1.0)


@struct.dataclass
class ExpertState:
  phase: jax.Array          # [] int32 Phase
  timer: jax.Array          # [] steps spent in this phase
  face: jax.Array           # [] +1: the textured (teeth / hook) face is on finger a's side
  guess: jax.Array          # [] the blind expert's coin, +-1
  blind: jax.Array          # [] bool: act on the coin, not on the pads
  grasp_estimate: jax.Array  # [3] believed grasp point, m
  goal: jax.Array           # [2, 6] hand joint goals (offsets from home), both arms
  gripper: jax.Array        # [2] gripper commands


def init(state, rng: jax.Array, cfg: config_dict.ConfigDict, blind=None) -> ExpertState:
  k_noise, k_guess = jax.random.split(rng)
  noise = cfg.position_noise * jax.random.normal(k_noise, (3,))
  guess = jnp.where(jax.random.bernoulli(k_guess), 1.0, -1.0)
  return ExpertState(phase=jnp.array(Phase.APPROACH, jnp.int32), timer=jnp.zeros((), jnp.int32),
                     face=jnp.ones(()), guess=guess,
                     blind=jnp.asarray(cfg.blind if blind is None else blind, bool),
                     grasp_estimate=state.info["grasp_point"] + noise,
                     goal=jnp.zeros((2, 6)), gripper=jnp.ones((2,)))


class ZipTieTask:
  """Where the zip-tie expert goes: roll the strap half a turn if its teeth face -y, put
  the tip `standoff` before the slot and push it `insert_travel` along the slot."""

  def __init__(self, env: Env):
    scene = env.config.scene
    self.home = np.asarray(scene.rig.left_home)
    self.head = np.asarray(scene.head_pos)
    self.tcp_to_tip = scene.root_length / 2 - scene.grasp_offset

  def roll(self, face):
    # the teeth must face +y (the pawl side): no turn when they already do
    return jnp.where(face > 0, 0.0, jnp.pi)

  def place(self, cfg, expert):
    x = self.head[0] - self.tcp_to_tip - cfg.standoff
    return jnp.array([x, self.head[1], self.head[2]]) - self.home

  def finish(self, cfg, expert, dt):
    start = self.place(cfg, expert)
    travel = jnp.minimum(expert.timer * cfg.insert_speed * dt, cfg.insert_travel)
    return start + jnp.array([travel, 0.0, 0.0])

  def lift_height(self):
    return self.head[2]

  def right(self, cfg, expert, dt):
    """(right-hand goal [6], gripper): the right arm waits at home, open."""
    return jnp.zeros(6), 1.0


class VelcroTask:
  """Where the Velcro expert goes: roll the strip a quarter turn so that its loop face is
  down (which way depends on the face felt), hold it over strip_a, lower it, and press its
  free end with the right hand."""

  def __init__(self, env: Env):
    scene = env.config.scene
    self.home = np.asarray(scene.rig.left_home)
    self.right_home = np.asarray(scene.rig.right_home)
    self.a_pos = np.asarray(scene.strip_a_pos)
    self.a_top = scene.strip_a_pos[2] + scene.strip_thickness / 2
    self.half_thickness = scene.strip_thickness / 2
    self.grasp_offset = scene.grasp_offset
    self.front = scene.strip_b_length / 2 - 0.012
    self.pad_half_height = scene.rig.pad_half_height
    self.grasp_z = scene.strip_b_start[2]

  def roll(self, face):
    # hook face towards +z, i.e. loop face down: +pi/2 when the hook looks +y
    return face * jnp.pi / 2

  def lift_height(self):
    return self.grasp_z + 0.02

  def place(self, cfg, expert):
    centre = self.a_pos[0] + self.grasp_offset
    return jnp.array([centre, self.a_pos[1], self.a_top + self.half_thickness + 0.01]) - self.home

  def finish(self, cfg, expert, dt):
    down = jnp.minimum(expert.timer * cfg.insert_speed * dt, 0.0103)
    return self.place(cfg, expert) - jnp.array([0.0, 0.0, down])

  def right(self, cfg, expert, dt):
    x = self.a_pos[0] + self.front
    top = self.a_top + 2 * self.half_thickness + self.pad_half_height
    above = jnp.array([x, self.a_pos[1], top + 0.02]) - self.right_home
    press = jnp.array([x, self.a_pos[1], top - cfg.press_depth]) - self.right_home
    pressing = (expert.phase == Phase.FINISH) & (expert.timer > 12)
    moving = expert.phase >= Phase.PLACE
    goal = jnp.where(pressing, press, jnp.where(moving, above, 0.0))
    return jnp.concatenate([goal, jnp.zeros(3)]), jnp.where(moving, -1.0, 1.0)


def act(obs, expert: ExpertState, cfg, task, grid: np.ndarray, k_n: float, dt: float):
  """The next expert state, whose `goal` [2, 6] (hand-joint offsets from home) and
  `gripper` [2] the caller turns into an env action."""
  phase, timer = expert.phase, expert.timer
  home = jnp.asarray(task.home)
  grasp = expert.grasp_estimate - home
  above = grasp + jnp.array([0.0, 0.0, cfg.approach_height])
  lift = jnp.concatenate([grasp[:2], jnp.array([task.lift_height() - home[2]])])
  rot = lambda r: jnp.array([r, 0.0, 0.0])

  energy = texture_energy(obs["tactile"][:2, :, 0], grid, cfg.contact_force)
  felt = jnp.where(energy[0] > energy[1], 1.0, -1.0)
  face_now = jnp.where(expert.blind, expert.guess, felt)
  roll = task.roll(expert.face)
  goals = jnp.stack([
      jnp.concatenate([above, rot(0.0)]),
      jnp.concatenate([grasp, rot(0.0)]),
      jnp.concatenate([grasp, rot(0.0)]),
      jnp.concatenate([lift, rot(0.0)]),
      jnp.concatenate([lift, rot(roll)]),
      jnp.concatenate([task.place(cfg, expert), rot(roll)]),
      jnp.concatenate([task.finish(cfg, expert, dt), rot(roll)]),
  ])
  goal = goals[phase]
  ramp_steps = max(int(round(cfg.close_ramp / dt)), 1)
  closing = 1.0 - 2.0 * jnp.clip((timer + 1) / ramp_steps, 0.0, 1.0)
  grip = jnp.where(phase > Phase.CLOSE, -1.0, jnp.where(phase == Phase.CLOSE, closing, 1.0))

  hand = obs["qpos"][:6]
  reached = jnp.max(jnp.abs(hand[:3] - goal[:3])) < cfg.reach_tolerance
  turned = jnp.abs(hand[3] - goal[3]) < 0.05
  close_steps = int(round(cfg.close_time / dt))
  settle_steps = int(round(cfg.settle_time / dt))
  advance = jnp.select(
      [phase == Phase.APPROACH, phase == Phase.DESCEND, phase == Phase.CLOSE,
       phase == Phase.LIFT, phase == Phase.ROTATE, phase == Phase.PLACE],
      [reached, reached, timer >= close_steps, reached, turned & (timer >= settle_steps),
       reached & (timer >= settle_steps)], False)
  next_phase = jnp.where(advance, phase + 1, phase).astype(jnp.int32)
  face = jnp.where((phase == Phase.CLOSE) & advance, face_now, expert.face)
  right_goal, right_grip = task.right(cfg, expert, dt)
  expert = expert.replace(phase=next_phase, timer=jnp.where(advance, 0, timer + 1),
                          face=face, goal=jnp.stack([goal, right_goal]),
                          gripper=jnp.stack([grip, jnp.asarray(right_grip, jnp.float32)]))
  return expert


@struct.dataclass
class Demonstrations:
  obs: dict             # each [T, B, ...]
  action: jax.Array     # [T, B, 14] env actions in [-1, 1]
  phase: jax.Array      # [T, B] int32 Phase
  valid: jax.Array      # [T, B] bool: step belongs to the episode
  subtasks: jax.Array   # [B, S] bool: each subtask achieved (env.SUBTASKS order)
  success: jax.Array    # [B] bool: the last subtask achieved
  length: jax.Array     # [B] int32
  face: jax.Array       # [B] the face the expert acted on (+1: textured face on finger a)
  flipped: jax.Array    # [B] bool: the episode's draw (teeth / hook away from +y)


def episode_keys(seed: int, first: int, count: int) -> jax.Array:
  base = jax.random.PRNGKey(seed)
  return jax.vmap(lambda i: jax.random.fold_in(base, i))(jnp.arange(first, first + count))


TASKS = {"ZipTieInsertion": ZipTieTask, "VelcroFastening": VelcroTask}
FLIP_KEYS = {"ZipTieInsertion": "teeth_flipped", "VelcroFastening": "hook_flipped"}


def make_run(env: Env, cfg: config_dict.ConfigDict, steps: int, task_name: str,
             hold_time: float = 0.25):
  """A jitted `(keys [B], blind [B] bool = None) -> Demonstrations` running the expert in
  B envs for `steps` steps; `blind` marks the episodes whose expert guesses the face (None:
  `cfg.blind` for all), so that one compiled run serves both. An episode is frozen
  `hold_time` after its last subtask, or at a blow-up."""
  validate(cfg)
  task = TASKS[task_name](env)
  dt = env.config.ctrl_dt
  scale = jnp.array([env.config.action_scale.position] * 3 + [env.config.action_scale.rotation] * 3)
  grid = env.tactile_sensors.grid_index(0)
  k_n = env.config.tactile.normal_stiffness
  hold_steps = round(hold_time / dt)
  flip_key = FLIP_KEYS[task_name]

  def start(episode):
    rng, blind = episode
    rng_reset, rng_expert = jax.random.split(rng)
    state = env.reset(rng_reset)
    return state, init(state, rng_expert, cfg, blind), jnp.zeros((), bool), jnp.zeros((), jnp.int32)

  def body(carry):
    state, expert, finished, since = carry
    next_expert = act(state.obs, expert, cfg, task, grid, k_n, dt)
    delta = next_expert.goal - state.info["target"]
    arm_action = jnp.clip(delta / scale, -1.0, 1.0)
    action = jnp.concatenate([arm_action, next_expert.gripper[:, None]], axis=1).ravel()
    stepped = env.step(state, action)
    record = (state.obs, action, expert.phase, ~finished)
    state = tree_where(finished, state, stepped)
    expert = tree_where(finished, expert, next_expert)
    since = jnp.where(state.info["subtask_done"][-1], since + 1, 0)
    finished = finished | (stepped.metrics["blowup"] > 0) | (since > hold_steps)
    return (state, expert, finished, since), record

  def run(keys, blind=None):
    if blind is None:
      blind = jnp.full(keys.shape[:1], bool(cfg.blind))
    (state, expert, _, _), (obs, action, phase, valid) = scan_batch(
        start, body, (keys, jnp.asarray(blind, bool)), steps)
    done = state.info["subtask_done"]
    return Demonstrations(obs=obs, action=action, phase=phase, valid=valid, subtasks=done,
                          success=done[:, -1], length=jnp.sum(valid, axis=0).astype(jnp.int32),
                          face=expert.face, flipped=state.info[flip_key])

  return jax.jit(run)


PADS = ("left_a", "left_b", "right_a", "right_b")
EMBODIMENT = "floating_grippers"   # what bimanual episodes record as their embodiment


def episodes_from_demonstrations(demo: Demonstrations, env: Env, first_index: int, seed: int,
                                 config: dict):
  """Yield (episode arrays, attrs) per env of a batch, in the ALOHA layout that
  mjx_tactile.datasets.episodes writes (as datasets/recording.py does for the peg):
  `observations/qpos` [T, 14], `observations/images/<camera>` uint8 [T, H, W, 1] depth
  (0 at the camera, 255 at cameras.max_depth), `observations/tactile/<pad>` [T, N, 4]
  (depth, F_n, F_t1, F_t2), `observations/ft` [T, 2, 6], `observations/ee_pose` [T, 2, 7],
  `action` [T, 14], `phase` [T]."""
  from mjx_tactile import cameras  # noqa: PLC0415 (only recording needs image encoding)
  arrays = jax.device_get(demo.obs)
  action, phase = np.asarray(demo.action), np.asarray(demo.phase)
  k_n = env.config.tactile.normal_stiffness
  max_depth = env.config.cameras.max_depth
  images = {n: np.asarray(cameras.depth_to_uint8(jnp.asarray(v), max_depth))[..., None]
            for n, v in arrays.get("images", {}).items()}
  forces = np.asarray(arrays["tactile"])                       # [T, B, 4, N, 3]
  pads = np.concatenate([forces[..., :1] / k_n, forces], axis=-1)
  for b in range(action.shape[1]):
    steps = int(demo.length[b])
    episode = {
        "observations/qpos": arrays["qpos"][:steps, b],
        "observations/ft": arrays["ft"][:steps, b],
        "observations/ee_pose": arrays["ee_pose"][:steps, b],
        "observations/tactile": {p: pads[:steps, b, i] for i, p in enumerate(PADS)},
        "observations/images": {n: v[:steps, b] for n, v in images.items()},
        "action": action[:steps, b],
        "phase": phase[:steps, b].astype(np.int32),
    }
    attrs = {"scene": type(env).__name__, "config": config, "embodiment": EMBODIMENT,
             "seed": int(seed),
             "episode_index": int(first_index + b), "success": bool(demo.success[b]),
             "subtasks": dict(zip(env.SUBTASKS, map(bool, np.asarray(demo.subtasks[b])))),
             "flipped": bool(demo.flipped[b]), "fps": float(1.0 / env.config.ctrl_dt)}
    yield episode, attrs
