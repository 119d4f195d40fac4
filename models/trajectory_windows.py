"""Sliding windows of episodes for the masked trajectory encoder (`TrajectoryWindow`)."""

import numpy as np

from mjx_tactile.datasets import episodes as episode_files
from models.masked_trajectory_encoder import TrajectoryWindow


def load_windows(files: list[str], window: int, pad: str) -> dict[str, np.ndarray]:
  """Every length-`window` slice of every episode: taxels [W, H, 9, 3] (the pad's forces),
  action [W, H, 6], ft [W, H, 6], arm [W, H, 7], gripper [W, H, 7], episode [W]."""
  out = {k: [] for k in ("taxels", "action", "ft", "arm", "gripper", "episode")}
  for e, path in enumerate(files):
    arrays, _ = episode_files.read_episode(path)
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


def normaliser(windows: dict[str, np.ndarray]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
  """Per-stream mean and std (over windows, time and taxels), std floored at 1e-6."""
  stats = {}
  for k, v in windows.items():
    if k == "episode":
      continue
    axes = tuple(range(v.ndim - 1))
    stats[k] = (v.mean(axes), np.maximum(v.std(axes), 1e-6))
  return stats


def as_batch(windows: dict, index: np.ndarray, stats: dict) -> TrajectoryWindow:
  norm = lambda k: (windows[k][index] - stats[k][0]) / stats[k][1]
  return TrajectoryWindow(taxels=norm("taxels"), action=norm("action"), ft=norm("ft"),
                          arm=norm("arm"), gripper=norm("gripper"))
