"""Offline evaluation of retrieval policies, as pure functions: the action errors of
TaMeSo-bot's k = 1 retrieval (seed 001, appendix C.1), history windows ending at every
step, and MimicTouch's closed-loop VINN rollout of an unseen sequence (seed 000,
appendix H) with its normalised action MSE.

Shapes: Q queries, M database rows, W windows, H window length, B sequences, T time,
D features, A = 6 action dims (delta position, then delta Euler angles, env units).
"""

from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from models import retrieval

TAXELS = 9


def action_errors(predicted: jax.Array, truth: jax.Array, position_scale: float,
                  rotation_scale: float) -> tuple[jax.Array, jax.Array]:
  """Per-step L2 distance between actions [Q, 6] in env units, split into the delta
  position error [Q] in mm and the delta rotation error [Q] in degrees. The env moves
  `position_scale` m and `rotation_scale` rad per unit of action."""
  diff = predicted - truth
  position = jnp.linalg.norm(diff[:, :3], axis=-1) * position_scale * 1e3
  rotation = jnp.degrees(jnp.linalg.norm(diff[:, 3:], axis=-1) * rotation_scale)
  return position, rotation


def error_summary(errors: jax.Array) -> dict[str, jax.Array]:
  """RMSE, the std of the errors (seed 001's "RMSE +- std"), p50 and p95 of errors [Q]."""
  return {"rmse": jnp.sqrt(jnp.mean(errors ** 2)), "std": jnp.std(errors),
          "p50": jnp.percentile(errors, 50.0), "p95": jnp.percentile(errors, 95.0)}


def nearest_action(queries: jax.Array, keys: jax.Array, actions: jax.Array) -> jax.Array:
  """[Q, A] the action of each query's nearest key (k = 1, seed 001 appendix C.1)."""
  _, index = retrieval.knn(queries, keys, 1)
  return actions[index[:, 0]]


def reference_predictions(database_targets: np.ndarray, query_windows: dict[str, np.ndarray]
                          ) -> dict[str, np.ndarray]:
  """[Q, A] predictions that use no retrieval, to read the retrieval errors against:
  "mean_action", the database's mean action at every query; "previous_action", the
  query's own action one step before (zero at an episode's first step, as its history
  holds). `query_windows` is `every_step_windows`'s output (actions [Q, H, A], H >= 2)."""
  actions = query_windows["action"]
  if actions.shape[1] < 2:
    raise ValueError(f"the query windows hold H = {actions.shape[1]} step(s); the previous "
                     "action needs H >= 2")
  mean = np.broadcast_to(np.mean(database_targets, axis=0), actions[:, -1].shape)
  return {"mean_action": np.array(mean), "previous_action": actions[:, -2].copy()}


def every_step_windows(episodes: list[dict[str, np.ndarray]], window: int,
                       pad: str) -> dict[str, np.ndarray]:
  """History windows ending at every step t of every episode, in the layout of the masked
  encoder's training windows (`mjx_tactile.datasets.windows`): taxels [W, H, 9, 3],
  action, ft [W, H, 6], arm, gripper [W, H, 7], plus episode [W], step [W] and
  target [W, 6] = action at t.

  Before step 0 the history repeats step 0's observations with zero actions (the robot
  has not moved yet), so every step is a query, whatever H ("for each tactile state in
  the test set", seed 001 appendix C.1), and windows of every H cover the same steps."""
  out = {k: [] for k in ("taxels", "action", "ft", "arm", "gripper", "episode", "step")}
  for e, arrays in enumerate(episodes):
    streams = {"taxels": arrays[f"observations/tactile/{pad}"][..., 1:],
               "action": arrays["action"], "ft": arrays["observations/ft"],
               "arm": arrays["observations/ee_pose"],
               "gripper": arrays["observations/gripper_pose"]}
    t = len(streams["action"])
    for name, stream in streams.items():
      history = np.repeat(stream[:1], window - 1, axis=0)
      if name == "action":
        history = np.zeros_like(history)
      padded = np.concatenate([history, stream])
      index = np.arange(t)[:, None] + np.arange(window)[None]
      out[name].append(padded[index])
    out["episode"].append(np.full(t, e))
    out["step"].append(np.arange(t))
  windows = {k: np.concatenate(v).astype(np.int32 if k in ("episode", "step") else np.float32)
             for k, v in out.items()}
  windows["target"] = windows["action"][:, -1]
  return windows


def naive_features(batch) -> jax.Array:
  """[W, F] TaMeSo-bot's naive baseline: the normalised window (a `TrajectoryWindow`)
  flattened, taxels, F/T, arm and gripper poses of every step and the H - 1 previous
  actions; the current action is what is retrieved, so it is left out."""
  w = batch.action.shape[0]
  return jnp.concatenate([batch.taxels.reshape(w, -1), batch.ft.reshape(w, -1),
                          batch.arm.reshape(w, -1), batch.gripper.reshape(w, -1),
                          batch.action[:, :-1].reshape(w, -1)], axis=1)


# -- MimicTouch closed-loop rollout -----------------------------------------------------

@struct.dataclass
class VinnDatabase:
  """The demonstrations VINN retrieves from: one row per step of the database episodes."""
  tactile: jax.Array   # [M, Dt] BYOL features of the tactile images
  audio: jax.Array     # [M, Da] BYOL-A features of the audio
  pose: jax.Array      # [M, 7] end-effector pose (position, quaternion wxyz)
  action: jax.Array    # [M, 6]


@struct.dataclass
class TestSequence:
  """One unseen sequence (add a leading [B] axis for a batch), padded to T steps."""
  tactile: jax.Array        # [T, Dt] features of the recorded images
  audio: jax.Array          # [T, Da]
  noisy_tactile: jax.Array  # [T, Dt] features of the images with appendix-H noise
  noisy_audio: jax.Array    # [T, Da]
  pose: jax.Array           # [T, 7] recorded pose
  action: jax.Array         # [T, 6] recorded (ground-truth) actions
  valid: jax.Array          # [T] False on padding


@struct.dataclass
class RolloutMode:
  """How queries are formed (seed 000, appendix H; a leading axis makes a batch of modes).
  closed_loop: the pose comes from the generated actions, not the recording ("current
  states"); noisy: appendix-H noise on pose and sensors; scales [3]: the per-input
  normalisation of tactile, audio and pose distances, 0 to leave an input out (Table 2)."""
  closed_loop: jax.Array   # [] bool
  noisy: jax.Array         # [] bool
  scales: jax.Array        # [3]


def quaternion_multiply(a: jax.Array, b: jax.Array) -> jax.Array:
  """[..., 4] Hamilton product a * b of quaternions (w, x, y, z)."""
  aw, ax, ay, az = jnp.moveaxis(a, -1, 0)
  bw, bx, by, bz = jnp.moveaxis(b, -1, 0)
  return jnp.stack([aw * bw - ax * bx - ay * by - az * bz,
                    aw * bx + ax * bw + ay * bz - az * by,
                    aw * by - ax * bz + ay * bw + az * bx,
                    aw * bz + ax * by - ay * bx + az * bw], axis=-1)


def euler_xyz_quaternion(angles: jax.Array) -> jax.Array:
  """[..., 4] quaternion of the x-y-z Euler chain [..., 3] (rad) of the hand's hinges."""
  half = 0.5 * angles
  c, s = jnp.cos(half), jnp.sin(half)
  zero = jnp.zeros_like(half[..., 0])
  qx = jnp.stack([c[..., 0], s[..., 0], zero, zero], -1)
  qy = jnp.stack([c[..., 1], zero, s[..., 1], zero], -1)
  qz = jnp.stack([c[..., 2], zero, zero, s[..., 2]], -1)
  return quaternion_multiply(quaternion_multiply(qx, qy), qz)


def offset_pose(pose: jax.Array, offset: jax.Array) -> jax.Array:
  """[7] the recorded pose moved by `offset` [6] (m, then x-y-z Euler rad), world frame."""
  return jnp.concatenate([pose[:3] + offset[:3],
                          quaternion_multiply(euler_xyz_quaternion(offset[3:]), pose[3:])])


PoseNoise = Callable[[jax.Array, jax.Array], jax.Array]   # (pose [7], rng) -> pose [7]


def no_pose_noise(pose: jax.Array, rng: jax.Array) -> jax.Array:
  del rng
  return pose


def rollout(database: VinnDatabase, sequence: TestSequence, mode: RolloutMode,
            action_scale: jax.Array, rng: jax.Array, k: int = 5,
            pose_noise: PoseNoise = no_pose_noise) -> jax.Array:
  """[T, 6] VINN actions generated along one sequence, a `lax.scan` over time.

  The hand follows its integrated action targets, so generating a_hat instead of the
  recorded a shifts it by action_scale * sum(a_hat - a) from the recorded pose: that is
  the "current state" of the closed loop; the recorded sensors are used as they are
  (seed 000, appendix H). Noise is observation noise: it perturbs the query, not the
  state that the next step integrates from. In noisy modes the pose of step t is
  `pose_noise(pose, fold_in(rng, t))`; the sensors' noise is in `sequence.noisy_*`."""
  tactile = jnp.where(mode.noisy, sequence.noisy_tactile, sequence.tactile)
  audio = jnp.where(mode.noisy, sequence.noisy_audio, sequence.audio)
  keys = [database.tactile, database.audio, database.pose]

  def step(offset, t):
    pose = jnp.where(mode.closed_loop, offset_pose(sequence.pose[t], offset * action_scale),
                     sequence.pose[t])
    pose = jnp.where(mode.noisy, pose_noise(pose, jax.random.fold_in(rng, t)), pose)
    d, i = retrieval.knn_aggregate([tactile[t][None], audio[t][None], pose[None]], keys,
                                   mode.scales, k)
    action = retrieval.vinn_action(d, i, database.action)[0]
    offset = offset + jnp.where(sequence.valid[t], action - sequence.action[t], 0.0)
    return offset, action

  _, actions = jax.lax.scan(step, jnp.zeros(6), jnp.arange(sequence.action.shape[0]))
  return actions


def rollouts(database: VinnDatabase, sequences: TestSequence, modes: RolloutMode,
             action_scale: jax.Array, rng: jax.Array, k: int = 5,
             pose_noise: PoseNoise = no_pose_noise) -> jax.Array:
  """[V, B, T, 6] `rollout` vmapped over B sequences and V modes; sequence b draws its
  noise from fold_in(rng, b) in every mode."""
  seeds = jax.vmap(lambda b: jax.random.fold_in(rng, b))(jnp.arange(sequences.valid.shape[0]))
  one = lambda sequence, mode, seed: rollout(database, sequence, mode, action_scale, seed, k,
                                             pose_noise)
  per_sequence = jax.vmap(one, in_axes=(0, None, 0))
  return jax.vmap(per_sequence, in_axes=(None, 0, None))(sequences, modes, seeds)


def action_normaliser(actions: jax.Array) -> jax.Array:
  """[6] per-dimension divisors: the RMS length of the database's translation vectors
  for the first three, of its rotation vectors for the last three (1 where that is 0),
  so that both have unit scale before the MSE (seed 000, appendix H)."""
  def rms(x):
    r = jnp.sqrt(jnp.mean(jnp.sum(x ** 2, axis=-1)))
    return jnp.where(r > 0, r, 1.0)
  return jnp.concatenate([jnp.full(3, rms(actions[:, :3])), jnp.full(3, rms(actions[:, 3:]))])


def sequence_mse(predicted: jax.Array, truth: jax.Array, valid: jax.Array,
                 normaliser: jax.Array) -> jax.Array:
  """[...] mean over valid steps of |a_hat - a|^2 of normalised actions [..., T, 6]."""
  sq = jnp.sum(((predicted - truth) / normaliser) ** 2, axis=-1)
  return jnp.sum(sq * valid, axis=-1) / jnp.maximum(jnp.sum(valid, axis=-1), 1)
