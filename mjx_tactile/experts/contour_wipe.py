"""Seed 004's demonstrations for ContourWipe, scripted: a batched contour follower.

The seed's tutors guide the robot from a start pose down onto the body part and along its
surface within a 10 N bound (seed 004 III-C.3). This expert does the same with privileged
geometry (the part's capsules, from the episode's pose; the learned policy sees none of
it): APPROACH descends along the surface normal at the start point until the pad touches,
then WIPE moves a reference point along the part's axis at `wipe_speed` and puts the tool
on the surface below it, its pad facing the surface normal under the pad (averaged over
`normal_samples` points along it) and its x along the axis. The normal force is
regulated by a proportional law along the normal (seed 004 III-C.2: the position target
sets the pressure): the hand's target sits `force_target / kp + force_gain (force_target -
F)` below the surface, with F MuJoCo's pad-part contact force (the seed's F/T reading).
Actions are the env's, [6] in [-1, 1] in its `action_frame`: the delta from the current pose
to that target (`ContourWipe.delta_action`).

Everything is a pure function of (env state, ExpertState), batched under jit (`make_run`,
a `core.trees.scan_batch` of the episodes), as experts/bimanual.py.

Episode files (`episodes_from_demonstrations`, datasets/episodes.py's layout):
  /observations/depth              [T, H, W] float32 tool-camera z-depth, m (the env's `depth`)
  /observations/tactile_depth      [T, h, w] float32 taxel depth minus the first frame's, m
                                            (the env's `tactile`)
  /observations/proprio            [T, 7]   the env's `proprio` (pose relative to the start)
  /observations/images/depth       [T, H, W, 1] uint8 depth, 0 at the camera, 255 at max_depth
  /observations/tactile_image/pad  [T, h, w] uint8 tactile difference, 255 at IMAGE_MAX_DEPTH
  /observations/tactile/pad        [T, N, 4] per taxel: depth (m), F_n, F_t1, F_t2 (N)
  /observations/qpos               [T, 6]   hand joints (slides from home m, hinges rad)
  /observations/ee_pose            [T, 7]   tool centre point, world (pos, quat w x y z)
  /observations/ft                 [T, 6]   wrist force (N) and torque (N m), not tared
  /action                          [T, 6]   env actions in [-1, 1]: the expert's command
                                            (executed with expert.action_noise added)
  /phase                           [T]      PHASE_NAMES index
  /normal_force, /contact_force    [T]      N: the pad's summed tactile F_n; MuJoCo's
  /contact                         [T]      bool, the pad touches the part
  /progress                        [T]      in [0, 1] along the wipe
  attrs: scene, config, embodiment, seed, success (outcome == completed), fps,
         episode_index, part, pose, outcome (OUTCOMES name)
"""

import enum

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env
from flax import struct
from ml_collections import config_dict

from core.trees import scan_batch, tree_where
from mjx_tactile import cameras
from mjx_tactile.envs import contour_wipe as wipe_env


class Phase(enum.IntEnum):
  APPROACH = 0   # down the surface normal at the start point, until the pad touches
  WIPE = 1       # along the part's axis, on its surface, force-regulated


PHASE_NAMES = tuple(p.name.lower() for p in Phase)
EMBODIMENT = "floating_hand"    # what ContourWipe episodes record as their embodiment
PADS = ("pad",)
IMAGE_MAX_DEPTH = 5e-4          # m of taxel depth change at which a tactile pixel saturates


def default_config() -> config_dict.ConfigDict:
  return config_dict.create(
      approach_speed=0.05,      # m/s down the normal before contact
      wipe_speed=0.03,          # m/s of the reference point along the axis
      max_lead=0.02,            # m the reference may run ahead of the tool
      force_target=5.0,         # N, at or below the seed's 10 N bound
      force_gain=5e-4,          # m/N, the proportional law on the force error
      normal_samples=3,         # surface normals averaged across the pad (along the axis)
      # DART (Laskey et al. 2017): the env executes the command plus N(0, action_noise^2)
      # per action dimension while the clean command is recorded, so the demonstrations
      # show the corrections a learned policy needs when it drifts; 0: noiseless
      action_noise=0.0,
  )


def validate(cfg: config_dict.ConfigDict) -> None:
  unknown = set(cfg.keys()) - set(default_config().keys())
  if unknown:
    raise ValueError(f"unknown expert field(s) {sorted(unknown)}; "
                     f"known: {sorted(default_config().keys())}")
  for name in ("approach_speed", "wipe_speed", "max_lead"):
    if not cfg[name] > 0:
      raise ValueError(f"expert.{name} must be > 0, got {cfg[name]}")
  if not 0 < cfg.force_target <= 10.0:
    raise ValueError(f"expert.force_target must be in (0, 10] N (seed 004's safe bound), got "
                     f"{cfg.force_target}")
  if not 0 <= cfg.force_gain <= 5e-3:
    raise ValueError(f"expert.force_gain must be in [0, 0.005] m/N, got {cfg.force_gain}")
  if not 0.0 <= cfg.action_noise <= 0.5:
    raise ValueError(f"expert.action_noise must be in [0, 0.5] (action units), got "
                     f"{cfg.action_noise}")
  if not (isinstance(cfg.normal_samples, int) and cfg.normal_samples >= 1):
    raise ValueError(f"expert.normal_samples must be an integer >= 1, got {cfg.normal_samples}")


@struct.dataclass
class ExpertState:
  phase: jax.Array       # [] int32 Phase
  reference: jax.Array   # [] m along the wipe from its start


def init() -> ExpertState:
  return ExpertState(phase=jnp.array(Phase.APPROACH, jnp.int32), reference=jnp.zeros(()))


def act(env, state, expert: ExpertState, cfg) -> tuple[ExpertState, jax.Array]:
  """(next expert state, env action [6]) for one env `state`."""
  ecfg = env.config
  dt = ecfg.ctrl_dt
  info, data = state.info, state.pipeline_state
  capsules = env.world_capsules(info["segment_pos"], info["segment_rot"])
  tool = data.xpos[env.hand_body]
  along = (tool - info["wipe_start"]) @ info["wipe_axis"]
  touching = info["contact"]
  phase = jnp.where((expert.phase == Phase.APPROACH) & touching, Phase.WIPE,
                    expert.phase).astype(jnp.int32)
  wiping = phase == Phase.WIPE
  reference = jnp.where(wiping, jnp.minimum(expert.reference + cfg.wipe_speed * dt,
                                            along + cfg.max_lead), 0.0)
  reference = jnp.minimum(reference, info["wipe_length"])
  surface, normal, _ = env.surface_below(capsules, env.wipe_line(info, reference))
  # the pad faces the surface under itself, not under the reference ahead of it
  half = ecfg.scene.pad_half_width
  offsets = (jnp.linspace(-half, half, cfg.normal_samples) if cfg.normal_samples > 1
             else jnp.zeros((1,)))
  _, normals, _ = jax.vmap(
      lambda o: env.surface_below(capsules, env.wipe_line(info, along + o)))(offsets)
  pad_normal = jnp.sum(normals, 0)
  pad_normal = pad_normal / jnp.linalg.norm(pad_normal)
  kp = ecfg.scene.hand_kp_translation
  press = cfg.force_target / kp + cfg.force_gain * (cfg.force_target - info["contact_force"])
  descend = jnp.maximum((tool - surface) @ normal - cfg.approach_speed * dt, -press)
  goal = surface + normal * jnp.where(wiping, -press, descend)
  rot_goal = wipe_env.frame_from_normal(pad_normal, info["wipe_axis"])
  action = env.delta_action(data, goal, rot_goal)
  return expert.replace(phase=phase, reference=reference), jnp.clip(action, -1.0, 1.0)


@struct.dataclass
class Demonstrations:
  obs: dict                 # depth [T, B, H, W], tactile [T, B, h, w], proprio [T, B, 7]
  action: jax.Array         # [T, B, 6] env actions in [-1, 1]
  phase: jax.Array          # [T, B] int32 Phase
  valid: jax.Array          # [T, B] bool: the step belongs to the episode
  normal_force: jax.Array   # [T, B] N, the pad's summed tactile F_n
  contact_force: jax.Array  # [T, B] N, MuJoCo's pad-part normal force
  contact: jax.Array        # [T, B] bool
  progress: jax.Array       # [T, B]
  taxels: jax.Array         # [T, B, N, 4] depth (m), F_n, F_t1, F_t2 (N)
  qpos: jax.Array           # [T, B, 6]
  ee_pose: jax.Array        # [T, B, 7]
  ft: jax.Array             # [T, B, 6]
  length: jax.Array         # [B] int32
  outcome: jax.Array        # [B] int32 OUTCOMES index
  success: jax.Array        # [B] bool: completed
  pose: jax.Array           # [B] int32 POSES index


def episode_keys(seed: int, first: int, count: int) -> jax.Array:
  """[count] keys of episodes first..first+count-1, each a function of (seed, index)."""
  base = jax.random.PRNGKey(seed)
  return jax.vmap(lambda i: jax.random.fold_in(base, i))(jnp.arange(first, first + count))


def make_run(env: Env, cfg: config_dict.ConfigDict, steps: int):
  """A jitted `keys [B] -> Demonstrations` running the expert in B envs for `steps` steps;
  an episode ends at the env's done (completed or a blow-up)."""
  validate(cfg)

  def start(rng):
    return (env.reset(rng), init(), jnp.zeros((), bool), jax.random.fold_in(rng, 1),
            jnp.zeros((), jnp.int32))

  def body(carry):
    state, expert, finished, noise_key, t = carry
    expert_next, action = act(env, state, expert, cfg)
    noise = cfg.action_noise * jax.random.normal(jax.random.fold_in(noise_key, t), (6,))
    stepped = env.step(state, jnp.clip(action + noise, -1.0, 1.0))
    data = state.pipeline_state
    taxels = env.taxel_forces(data)
    record = (state.obs, action, expert.phase, ~finished, state.info["normal_force"],
              state.info["contact_force"], state.info["contact"], state.info["progress"],
              jnp.concatenate([env.taxel_depth(data)[:, None], taxels], -1),
              data.qpos[:6], jnp.concatenate([data.xpos[env.hand_body],
                                              data.xquat[env.hand_body]]), state.info["ft"])
    finished_next = finished | (stepped.done > 0)
    state = tree_where(finished, state, stepped)
    expert = tree_where(finished, expert, expert_next)
    return (state, expert, finished_next, noise_key, t + 1), record

  def run(keys):
    (state, *_), records = scan_batch(start, body, keys, steps)
    (obs, action, phase, valid, normal_force, contact_force, contact, progress, taxels, qpos,
     ee_pose, ft) = records
    # the step whose action completed the episode is the last one recorded
    length = jnp.sum(valid, axis=0).astype(jnp.int32)
    outcome = state.info["outcome"]
    return Demonstrations(obs=obs, action=action, phase=phase, valid=valid,
                          normal_force=normal_force, contact_force=contact_force,
                          contact=contact, progress=progress, taxels=taxels, qpos=qpos,
                          ee_pose=ee_pose, ft=ft, length=length, outcome=outcome,
                          success=outcome == wipe_env.COMPLETED, pose=state.info["pose"])

  return jax.jit(run)


def declared_shapes(env: Env) -> dict[str, list[int]]:
  """The per-step shape of every episode key `episodes_from_demonstrations` writes."""
  h, w = env.observation_size["tactile"]
  height, width = env.observation_size["depth"]
  n = env.tactile_sensors.num_taxels[0]
  return {"observations/qpos": [6], "observations/ee_pose": [7], "observations/ft": [6],
          "observations/proprio": [7], "observations/depth": [height, width],
          "observations/tactile_depth": [h, w],
          "observations/images/depth": [height, width, 1],
          "observations/tactile_image/pad": [h, w], "observations/tactile/pad": [n, 4],
          "action": [6], "phase": [], "normal_force": [], "contact_force": [], "contact": [],
          "progress": []}


def episodes_from_demonstrations(demo: Demonstrations, env: Env, first_index: int, seed: int,
                                 config: dict):
  """Yield (episode arrays, attrs) per env of a batch, with the keys of this module's
  docstring."""
  obs = {k: np.asarray(v) for k, v in demo.obs.items()}
  max_depth = env.config.camera.max_depth
  images = np.asarray(cameras.depth_to_uint8(jnp.asarray(obs["depth"]), max_depth))[..., None]
  tactile_images = np.round(np.clip(obs["tactile"] / IMAGE_MAX_DEPTH, 0.0, 1.0) * 255.0)
  tactile_images = tactile_images.astype(np.uint8)
  arrays = {k: np.asarray(getattr(demo, k)) for k in (
      "action", "phase", "normal_force", "contact_force", "contact", "progress", "taxels",
      "qpos", "ee_pose", "ft")}
  part = env.config.scene.part
  for b in range(arrays["action"].shape[1]):
    steps = int(demo.length[b])
    cut = lambda x: x[:steps, b]
    episode = {
        "observations/depth": cut(obs["depth"]).astype(np.float32),
        "observations/tactile_depth": cut(obs["tactile"]).astype(np.float32),
        "observations/proprio": cut(obs["proprio"]),
        "observations/images": {"depth": cut(images)},
        "observations/tactile_image": {"pad": cut(tactile_images)},
        "observations/tactile": {"pad": cut(arrays["taxels"])},
        "observations/qpos": cut(arrays["qpos"]),
        "observations/ee_pose": cut(arrays["ee_pose"]),
        "observations/ft": cut(arrays["ft"]),
        "action": cut(arrays["action"]),
        "phase": cut(arrays["phase"]).astype(np.int32),
        "normal_force": cut(arrays["normal_force"]),
        "contact_force": cut(arrays["contact_force"]),
        "contact": cut(arrays["contact"]),
        "progress": cut(arrays["progress"]),
    }
    outcome = int(demo.outcome[b])
    attrs = {"scene": type(env).__name__, "config": config, "embodiment": EMBODIMENT,
             "seed": int(seed), "episode_index": int(first_index + b),
             "success": outcome == wipe_env.COMPLETED, "fps": float(1.0 / env.config.ctrl_dt),
             "part": part, "pose": wipe_env.POSES[int(demo.pose[b])],
             "outcome": wipe_env.OUTCOMES[outcome]}
    yield episode, attrs
