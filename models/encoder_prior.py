"""TaMeSo-bot's masked trajectory encoder as the tactile input of a retrieval prior.

The encoder trains (or resumes, or is loaded) with `train.masked_encoder` on the
robot-rate demonstration steps, written as episode files by `write_robot_rate_dataset`.
A `WindowEncoder` then embeds the H-step window ending at each memory step and, inside the
env step, the window ending now (the current action token masked, as at query time).

Poses in the windows are relative to the (believed) hole; taxels and F/T are tared.
Shapes: M memory steps, H window, 9 taxels.
"""

import os

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from mjx_tactile.datasets import episodes as episode_files
from mjx_tactile.datasets import retarget
from models import masked_trajectory_encoder as mte

STREAMS = ("taxels", "action", "ft", "arm", "gripper")


def write_robot_rate_dataset(demos: retarget.RobotRateDemos, directory: str, fps: float) -> list[str]:
  """One episode file per demonstration, in the layout `train.masked_encoder` reads."""
  paths = []
  for d, n in enumerate(demos.length):
    tactile = {p: np.concatenate([np.zeros(demos.tactile[d, :n, i, :, :1].shape),
                                  demos.tactile[d, :n, i]], axis=-1)
               for i, p in enumerate(retarget.PADS)}
    episode = {"observations/qpos": np.zeros((n, 1)),
               "observations/ee_pose": np.concatenate([demos.hand_rel[d, :n], demos.hand_quat[d, :n]], -1),
               "observations/gripper_pose": demos.gripper_rel[d, :n],
               "observations/ft": demos.ft[d, :n], "observations/tactile": tactile,
               "action": demos.action[d, :n], "phase": np.zeros(n, np.int32)}
    attrs = {"scene": "PegInsertion", "config": {"note": "robot-rate, retargeted, hole-relative"},
             "embodiment": "demonstrator", "seed": 0, "success": bool(demos.success[d]), "fps": fps}
    path = os.path.join(directory, f"episode_{d:05d}.hdf5")
    episode_files.write_episode(path, episode, attrs)
    paths.append(path)
  return paths


@struct.dataclass
class WindowEncoder:
  params: dict
  mean: dict                 # stream -> [...] normaliser mean
  std: dict
  model: mte.MaskedTrajectoryEncoder = struct.field(pytree_node=False)
  pad: int = struct.field(pytree_node=False, default=0)
  window: int = struct.field(pytree_node=False, default=15)

  def encode(self, windows: dict) -> jax.Array:
    """[B, D] representations of windows (stream -> [B, H, ...], raw units)."""
    norm = {k: (windows[k] - self.mean[k]) / self.std[k] for k in STREAMS}
    batch = mte.TrajectoryWindow(taxels=norm["taxels"], action=norm["action"], ft=norm["ft"],
                                 arm=norm["arm"], gripper=norm["gripper"])
    return mte.represent(self.model, self.params, batch)


def memory_windows(demos: retarget.RobotRateDemos, window: int, pad: int) -> dict:
  """The window ending at every real step of every demonstration: stream -> [M, H, ...].
  Steps before a demonstration's start repeat its first step with a zero action, as the
  env's history does at reset."""
  out = {k: [] for k in STREAMS}
  for d, n in enumerate(demos.length):
    index = np.arange(n)[:, None] - window + 1 + np.arange(window)[None]     # [n, H]
    before = index < 0
    index = np.maximum(index, 0)
    action = demos.action[d][index]
    action[before] = 0.0
    out["taxels"].append(demos.tactile[d, :, pad][index])
    out["action"].append(action)
    out["ft"].append(demos.ft[d][index])
    out["arm"].append(np.concatenate([demos.hand_rel[d], demos.hand_quat[d]], -1)[index])
    out["gripper"].append(demos.gripper_rel[d][index])
  return {k: np.concatenate(v).astype(np.float32) for k, v in out.items()}


def query_window(history: dict, info: dict, window: int, pad: int) -> dict:
  """The window ending now from a TaskContext history (stream -> [1, H, ...]). A history
  frame holds an observation and the action that led to it; a window pairs each
  observation with the action taken after it, so actions shift by one and the current
  one (unknown yet, and masked by the encoder) is zero."""
  h = jax.tree.map(lambda x: x[-window:], history)
  hole = info["hole_estimate"]
  action = jnp.concatenate([h["action"][1:], jnp.zeros((1, 6))], axis=0)
  out = {"taxels": h["tactile"][:, pad] - info["tactile_rest"][pad], "action": action,
         "ft": h["ft"] - info["ft_rest"],
         "arm": jnp.concatenate([h["ee_pose"][:, :3] - hole, h["ee_pose"][:, 3:]], -1),
         "gripper": jnp.concatenate([h["gripper_pose"][:, :3] - hole, h["gripper_pose"][:, 3:]], -1)}
  return jax.tree.map(lambda x: x[None], out)
