"""Trajectory windows of episodes, in the streams of the masked trajectory encoder:
sliding windows of episode files (its training data) and the window ending at every step
of robot-rate demonstrations (a retrieval memory's keys).

Streams: taxels [W, H, 9, 3] (one pad's forces), action [W, H, 6], ft [W, H, 6],
arm [W, H, 7], gripper [W, H, 7]. W windows, H window length. Arm and gripper positions
are relative to the episode's hole, the frame seed 001's robot records in (its hole is
fixed; the sim's moves, and the hand starts at the origin).
"""

import numpy as np

from mjx_tactile.datasets import episodes as episode_files
from mjx_tactile.datasets import manifest, retarget

STREAMS = ("taxels", "action", "ft", "arm", "gripper")


def hole_relative(arrays: dict, attrs: dict) -> dict:
  """`arrays` with observations/ee_pose and gripper_pose [T, 7] positions made relative to
  the hole: a recorded PegInsertion episode holds its hole position in attrs["hole_pos"],
  which is subtracted; a file without it (the robot-rate memories of
  `retarget.write_robot_rate_dataset`) is hole-relative already and returned as is."""
  if "hole_pos" not in attrs:
    return arrays
  hole = np.asarray(attrs["hole_pos"], np.float32)
  out = dict(arrays)
  for key in ("observations/ee_pose", "observations/gripper_pose"):
    if key in arrays:
      pose = np.array(arrays[key], np.float32)
      pose[:, :3] -= hole
      out[key] = pose
  return out


def load_windows(files: list[str], window: int, pad: str) -> dict[str, np.ndarray]:
  """Every length-`window` slice of every episode: taxels [W, H, 9, 3] (the pad's forces),
  action [W, H, 6], ft [W, H, 6], arm [W, H, 7], gripper [W, H, 7], episode [W]. The
  files' datasets are checked against their manifests first."""
  manifest.check_files(files)
  out = {k: [] for k in ("taxels", "action", "ft", "arm", "gripper", "episode")}
  for e, path in enumerate(files):
    arrays, attrs = episode_files.read_episode(path)
    arrays = hole_relative(arrays, attrs)
    if "observations/gripper_pose" not in arrays:
      raise episode_files.EpisodeError(
          f"{path}: a {attrs['scene']} episode has no /observations/gripper_pose; trajectory "
          "windows are cut from PegInsertion datasets")
    key = f"observations/tactile/{pad}"
    if key not in arrays:
      raise episode_files.EpisodeError(f"{path}: missing key /{key}")
    tactile = arrays[key][..., 1:]          # F_n, F_t1, F_t2
    if tactile.shape[1] != 9:
      raise ValueError(f"{path}: pad {pad!r} has {tactile.shape[1]} taxels; the masked "
                       "trajectory encoder needs the 3x3 (papillarray) layout")
    t = len(arrays["action"])
    for s in range(0, t - window + 1):
      sl = slice(s, s + window)
      out["taxels"].append(tactile[sl])
      out["action"].append(arrays["action"][sl])
      out["ft"].append(arrays["observations/ft"][sl])
      out["arm"].append(arrays["observations/ee_pose"][sl])
      out["gripper"].append(arrays["observations/gripper_pose"][sl])
      out["episode"].append(e)
  if not out["episode"]:
    raise ValueError(f"no episode is at least {window} steps long")
  return {k: np.asarray(v, np.int32 if k == "episode" else np.float32) for k, v in out.items()}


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
