"""Normalised batches of trajectory windows for the masked trajectory encoder
(`TrajectoryWindow`); the windows themselves come from `mjx_tactile.datasets.windows`."""

import numpy as np

from models.masked_trajectory_encoder import TrajectoryWindow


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
