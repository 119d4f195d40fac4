"""Replaying demonstrations across the embodiment gap (MimicTouch's setting, seed 000).

A demonstrator episode's recorded hand poses (60 Hz, with tracking jitter) are processed
as MimicTouch does (5 Hz alignment, IQR + median-3 outliers, 2 Hz low-pass), retargeted to
the robot hand (the nominal grasp offset of the demonstrator removed), and executed open
loop as 5 Hz delta-pose actions on the robot embodiment, with the same hole placement.
The success it loses is the gap residual RL must win back.
"""

import jax
import jax.numpy as jnp
import numpy as np

from core.trees import scan_batch, tree_where
from mjx_tactile import embodiment as embodiments
from mjx_tactile import envs
from mjx_tactile.datasets import processing
from mjx_tactile.experts import peg_insertion as expert

REPLAY_RATE = 5.0   # Hz, MimicTouch's policy rate


def retarget(poses: np.ndarray, demonstrator: embodiments.Embodiment,
             robot: embodiments.Embodiment) -> np.ndarray:
  """Hand positions [T, 3] of the robot holding its peg where the demonstrator held its."""
  def offset(body):
    ov = body.env_overrides
    return np.array([ov.get("grasp_offset.x", 0.0), 0.0, ov.get("grasp_offset.z", 0.0)])
  # a peg held lower (offset z < 0) puts the hand higher for the same peg pose
  return poses + offset(demonstrator) - offset(robot)


def replay_actions(ee_pose: np.ndarray, fps: float, home: np.ndarray, scale: float,
                   demonstrator: embodiments.Embodiment, robot: embodiments.Embodiment
                   ) -> np.ndarray:
  """[T5, 6] robot actions (5 Hz) from a demonstration's recorded hand poses [T, 7]."""
  times = np.arange(len(ee_pose)) / fps
  _, aligned = processing.align_to_rate(times, ee_pose[:, :3], REPLAY_RATE)
  cleaned = processing.process_poses(aligned, fs=REPLAY_RATE)
  # the 5 Hz grid can stop short of the last frame: end where the demonstration ended
  final = processing.replace_outliers(ee_pose[:, :3])[-1:]
  cleaned = np.concatenate([cleaned, final])
  targets = retarget(cleaned, demonstrator, robot) - home   # hand-joint offsets from home
  deltas = np.diff(np.concatenate([np.zeros((1, 3)), targets]), axis=0)
  actions = np.zeros((len(deltas), 6))
  actions[:, :3] = np.clip(deltas / scale, -1.0, 1.0)
  return actions


def make_replay(env, steps: int):
  """A jitted `(keys [B], actions [B, steps, 6]) -> success [B]`, open loop."""

  def start(key):
    rng_reset, _ = jax.random.split(key)   # the same split as expert.make_run: same hole
    return env.reset(rng_reset), jnp.zeros((), bool)

  def body(carry, action):
    state, done = carry
    nxt = env.step(state, action)
    state = tree_where(done, state, nxt)
    return (state, done | (nxt.done > 0)), None

  def run(keys, actions):
    (final, _), _ = scan_batch(start, body, keys, steps, inputs=actions)
    return final.metrics["success"] > 0

  return jax.jit(run)


def replay_success(episodes: list[tuple[dict, dict]], demonstrator_name: str = "demonstrator",
                   robot_name: str = "robot", extra_steps: int = 10) -> np.ndarray:
  """[E] success of each demonstrator episode replayed open loop on the robot."""
  demonstrator, robot = embodiments.get(demonstrator_name), embodiments.get(robot_name)
  env = envs.make("PegInsertion", **{**robot.env_overrides, "ctrl_dt": 1 / REPLAY_RATE,
                                     "action_scale.position": 0.01})
  home = np.asarray(jax.jit(env.reset)(jax.random.PRNGKey(0)).obs["ee_pose"][:3])
  scale = env.config.action_scale.position
  plans = [replay_actions(arrays["observations/ee_pose"], attrs["fps"], home, scale,
                          demonstrator, robot) for arrays, attrs in episodes]
  steps = max(len(p) for p in plans) + extra_steps
  actions = np.zeros((len(plans), steps, 6))
  for i, p in enumerate(plans):
    actions[i, :len(p)] = p
  keys = jnp.stack([expert.episode_keys(int(a["seed"]), int(a["episode_index"]), 1)[0]
                    for _, a in episodes])
  return np.asarray(make_replay(env, steps)(keys, jnp.asarray(actions)))
