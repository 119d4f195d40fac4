"""Action-chunk samples of bimanual episodes, as ACT trains on them and as LeRobot serves
them (`delta_timestamps` over the action with `action_is_pad`): the observation at step t,
and the actions of steps t .. t + n - 1, those past the episode's end padded and masked.

Observations are kept as the episode files hold them and turned into model inputs by
`tasks.bimanual_act` (the same code serves the rollout): camera depth images uint8
[S, H, W, 1], the four pads' taxel depths [S, 4, N] (m), and the joint state [S, 14].
S counts the steps of all episodes together.
"""

import dataclasses
import os

import numpy as np

from mjx_tactile.datasets import episodes as episode_files
from mjx_tactile.datasets import manifest
from mjx_tactile.experts import bimanual

BIMANUAL_SCENES = ("ZipTieInsertion", "VelcroFastening")


@dataclasses.dataclass(frozen=True)
class ChunkData:
  images: dict[str, np.ndarray]   # camera -> [S, H, W, 1] uint8 depth
  pad_depth: np.ndarray           # [S, 4, N] float32, pads in bimanual.PADS order
  state: np.ndarray               # [S, 14] float32 joint state (observations/qpos)
  action: np.ndarray              # [S, 14] float32
  episode: np.ndarray             # [S] int32 episode of each step
  episode_end: np.ndarray         # [S] int64 index one past the step's episode's last step
  scene: str
  fps: float

  @property
  def num_steps(self) -> int:
    return len(self.action)

  @property
  def num_episodes(self) -> int:
    return int(self.episode.max()) + 1


def demos_command(scene: str, directory: str) -> str:
  return f"python -m mjx_tactile.demos --env {scene} --episodes 50 --out {directory}"


def load(directory: str, cameras: tuple[str, ...], scene: str | None = None,
         episodes: slice = slice(None)) -> ChunkData:
  """The steps of the complete dataset in `directory` (manifest checked first), with the
  images of `cameras`; `scene`: the scene the dataset must record. `episodes`: which
  episode files (in order) to keep, for train/validation splits. Raises naming the file,
  key or camera, and the command that records a dataset with images."""
  if not os.path.isdir(directory):
    raise FileNotFoundError(f"no dataset at {directory}; record one with: "
                            f"{demos_command(scene or BIMANUAL_SCENES[0], directory)}")
  files = manifest.check_dataset(directory)[episodes]
  if not files:
    raise ValueError(f"{directory}: no episode files in {episodes}")
  images = {c: [] for c in cameras}
  pads, state, action, episode, end = [], [], [], [], []
  seen_scene, fps, start = None, None, 0
  for e, path in enumerate(files):
    arrays, attrs = episode_files.read_episode(path)
    seen_scene = seen_scene or str(attrs["scene"])
    fps = fps or float(attrs["fps"])
    if seen_scene not in BIMANUAL_SCENES or (scene and seen_scene != scene):
      want = scene or " or ".join(BIMANUAL_SCENES)
      raise episode_files.EpisodeError(
          f"{path}: a {seen_scene} episode, not {want}; record one with: "
          f"{demos_command(scene or BIMANUAL_SCENES[0], directory + '_' + want.lower())}")
    if str(attrs["scene"]) != seen_scene:
      raise episode_files.EpisodeError(f"{path}: a {attrs['scene']} episode in a "
                                       f"{seen_scene} dataset")
    for camera in cameras:
      key = f"observations/images/{camera}"
      if key not in arrays:
        recorded = sorted(k.rsplit("/", 1)[1] for k in arrays
                          if k.startswith("observations/images/"))
        raise episode_files.EpisodeError(
            f"{path}: no /{key}: " + (f"its cameras are {', '.join(recorded)}" if recorded else
                                      "the dataset was recorded without cameras (--set "
                                      "cameras.enabled=false?); record one with: "
                                      f"{demos_command(seen_scene, directory)} --overwrite"))
      images[camera].append(arrays[key])
    t = len(arrays["action"])
    pads.append(np.stack([arrays[f"observations/tactile/{p}"][..., 0] for p in bimanual.PADS],
                         axis=1))
    state.append(arrays["observations/qpos"])
    action.append(arrays["action"])
    episode.append(np.full(t, e, np.int32))
    start += t
    end.append(np.full(t, start, np.int64))
  return ChunkData(images={c: np.concatenate(v) for c, v in images.items()},
                   pad_depth=np.concatenate(pads).astype(np.float32),
                   state=np.concatenate(state).astype(np.float32),
                   action=np.concatenate(action).astype(np.float32),
                   episode=np.concatenate(episode), episode_end=np.concatenate(end),
                   scene=seen_scene, fps=fps)


def action_chunks(data: ChunkData, indices: np.ndarray,
                  chunk_size: int) -> tuple[np.ndarray, np.ndarray]:
  """(actions [B, n, 14], action_is_pad [B, n] bool) of the steps `indices` [B]: the
  actions of steps t .. t + n - 1 of t's episode; steps past its end are padded with the
  episode's last action (as LeRobot clamps the index) and marked True."""
  offsets = np.asarray(indices)[:, None] + np.arange(chunk_size)[None]          # [B, n]
  last = data.episode_end[indices][:, None] - 1
  is_pad = offsets > last
  return data.action[np.minimum(offsets, last)], is_pad


def statistics(data: ChunkData, min_std: float = 1e-2) -> dict[str, np.ndarray]:
  """Mean and std [14] of the joint state and the action over all steps, the std clipped
  below at `min_std` as ACT's code does (a constant joint is not divided by ~0)."""
  out = {}
  for name, x in (("state", data.state), ("action", data.action)):
    out[f"{name}_mean"] = x.mean(0).astype(np.float32)
    out[f"{name}_std"] = np.maximum(x.std(0), min_std).astype(np.float32)
  return out


def recorded_env(directory: str, scene: str, episode_length: int = 0):
  """The env the dataset in `directory` was recorded in (its first episode's env config),
  with `episode_length` policy steps where given (0: the recorded one)."""
  from mjx_tactile import envs  # noqa: PLC0415 (building an env is the caller's choice)
  _, attrs = episode_files.read_episode(manifest.check_dataset(directory)[0])
  overrides = dict(attrs["config"]["env"])
  if episode_length:
    overrides["episode_length"] = int(episode_length)
  return envs.make(scene, **overrides)
