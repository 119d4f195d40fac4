"""Observation-history samples of ContourWipe episodes, as VTTB trains on them (seed 004,
III-C): the last T frames before step t at a stride s, and the action each frame leads to.

Seed 004 makes five subsets of every demonstration, frames o, o + 5, o + 10, ... for
o = 0..4, "to encourage larger robot movement per time step": a policy step is then s
recorded steps, and its action is what the s recorded actions commanded together, their
sum (each is a delta from the pose the previous one reached). Every recorded step is the
last frame of one sample, so the samples of the s subsets together are every step once.

Arrays are kept as the files hold them (metres; tasks.vttb scales them into model
inputs): S counts the steps of all episodes together.
"""

import dataclasses

import numpy as np

from mjx_tactile.datasets import episodes as episode_files
from mjx_tactile.datasets import manifest

SCENE = "ContourWipe"
KEYS = {"depth": "observations/depth", "tactile": "observations/tactile_depth",
        "proprio": "observations/proprio", "action": "action"}


@dataclasses.dataclass(frozen=True)
class HistoryData:
  depth: np.ndarray           # [S, H, W] float32 tool-camera z-depth, m
  tactile: np.ndarray         # [S, h, w] float32 taxel depth minus the first frame's, m
  proprio: np.ndarray         # [S, 7] float32 pose relative to the episode's start
  action: np.ndarray          # [S, 6] float32 env actions in [-1, 1]
  episode_start: np.ndarray   # [S] int64 index of the step's episode's first step
  episode_end: np.ndarray     # [S] int64 index one past its last step
  part: tuple[str, ...]       # per episode
  fps: float

  @property
  def num_steps(self) -> int:
    return len(self.action)

  @property
  def num_episodes(self) -> int:
    return len(self.part)


def demos_command(directory: str) -> str:
  """The command that records one part's demonstrations under `directory` (seed 004: 144
  over the four seen parts, 36 each; run it once per part)."""
  return (f"python -m mjx_tactile.demos --env {SCENE} --episodes 36 --set "
          f"scene.part=upper_arm --out {directory}/upper_arm")


def load(directory: str, episodes: slice = slice(None)) -> HistoryData:
  """The steps of the ContourWipe dataset in `directory`, or of every dataset in its
  subdirectories (one recording per body part: `--set scene.part=...`), each manifest
  checked first; `episodes`: which episode files (in order) of each recording to keep, so
  a train/validation split holds every part. Raises naming the file or key, and the
  command that records such a dataset."""
  paths = []
  for recording in manifest.dataset_directories(directory, demos_command(directory)):
    paths += manifest.check_dataset(recording)[episodes]
  if not paths:
    raise ValueError(f"{directory}: no episode files in {episodes} (record some with: "
                     f"{demos_command(directory)})")
  columns = {name: [] for name in KEYS}
  starts, ends, parts, fps, start = [], [], [], None, 0
  for path in paths:
    arrays, attrs = episode_files.read_episode(path)
    if str(attrs["scene"]) != SCENE:
      raise episode_files.EpisodeError(
          f"{path}: a {attrs['scene']} episode, not {SCENE}; record one with: "
          f"{demos_command(directory + '_contour_wipe')}")
    for name, key in KEYS.items():
      if key not in arrays:
        raise episode_files.EpisodeError(f"{path}: no /{key}; record the dataset again with: "
                                         f"{demos_command(directory)} --overwrite")
      columns[name].append(arrays[key])
    t = len(arrays["action"])
    starts.append(np.full(t, start, np.int64))
    start += t
    ends.append(np.full(t, start, np.int64))
    parts.append(str(attrs["part"]))
    fps = fps or float(attrs["fps"])
  return HistoryData(**{name: np.concatenate(v).astype(np.float32)
                        for name, v in columns.items()},
                     episode_start=np.concatenate(starts), episode_end=np.concatenate(ends),
                     part=tuple(parts), fps=fps)


def recorded_env_config(directory: str) -> dict:
  """The env config (a dict) the first episode of `directory`'s dataset was recorded with."""
  first = manifest.dataset_directories(directory, demos_command(directory))
  if not first:
    raise FileNotFoundError(f"{directory}: no episode files in it or its subdirectories; "
                            f"record some with: {demos_command(directory)}")
  _, attrs = episode_files.read_episode(manifest.check_dataset(first[0])[0])
  return dict(attrs["config"]["env"])


def history_indices(data: HistoryData, indices: np.ndarray, history: int,
                    stride: int) -> tuple[np.ndarray, np.ndarray]:
  """(frames [B, T], step_is_pad [B, T]) of the samples ending at steps `indices` [B]:
  steps t - (T - 1 - j) s for j = 0..T-1; those before t's episode start are padded with
  its first step and marked True."""
  offsets = (np.arange(history) - (history - 1)) * stride                       # [T]
  frames = np.asarray(indices)[:, None] + offsets[None]
  first = data.episode_start[indices][:, None]
  return np.maximum(frames, first), frames < first


def strided_actions(data: HistoryData, frames: np.ndarray, stride: int) -> np.ndarray:
  """[..., 6] the sum of the recorded actions of steps f .. f + s - 1 of each frame's
  episode (fewer at its end): what one policy step of s recorded steps commanded."""
  frames = np.asarray(frames)
  end = data.episode_end[frames]
  total = np.zeros(frames.shape + data.action.shape[1:], np.float32)
  for k in range(stride):
    step = frames + k
    inside = step < end
    total += np.where(inside[..., None], data.action[np.minimum(step, end - 1)], 0.0)
  return total
