"""Episode files in the ALOHA / ACT HDF5 layout, one file per episode.

  /observations/qpos              [T, nq]
  /observations/ee_pose           [T, 7]   hand position and quaternion (w, x, y, z)
  /observations/gripper_pose      [T, 7]
  /observations/ft                [T, 6]   wrist force (N) and torque (N m)
  /observations/tactile/<pad>     [T, N, 4] per taxel: depth (m), F_n, F_t1, F_t2 (N)
  /observations/tactile_image/<pad> [T, H, W] uint8 depth image (grid pads only)
  /observations/audio             [T, frames, 64] log-mel (when recorded)
  /observations/images/<cam>      [T, H, W, 3] uint8 (when recorded)
  /action                         [T, 6]   delta end-effector pose, env units [-1, 1]
  /phase                          [T]      expert phase (0 approach, 1 contact, 2 align, 3 insert)
  attrs: scene, config (JSON), embodiment, seed, success, fps

Writes are atomic (a temporary file, then a rename). Reading checks every key, the stream
lengths and NaNs, and raises `EpisodeError` naming the file and the key; it never drops
or pads an episode.
"""

import json
import os
from typing import Any

import h5py
import numpy as np

from core.files import atomic_path, write_json

REQUIRED = ("observations/qpos", "observations/ee_pose", "observations/gripper_pose",
            "observations/ft", "action", "phase")
REQUIRED_ATTRS = ("scene", "config", "embodiment", "seed", "success", "fps")
TACTILE_CHANNELS = ("depth", "F_n", "F_t1", "F_t2")


class EpisodeError(ValueError):
  """A problem with one episode file; the message names the file and the key."""


def write_episode(path: str, episode: dict[str, Any], attrs: dict[str, Any]) -> None:
  """Write `episode` (keys as in the layout above; `observations/tactile` and
  `observations/tactile_image` map pad name -> array) to `path`, atomically."""
  missing = [k for k in REQUIRED_ATTRS if k not in attrs]
  if missing:
    raise EpisodeError(f"{path}: missing attributes {missing}")
  with atomic_path(path) as tmp, h5py.File(tmp, "w") as f:
    for key, value in episode.items():
      if isinstance(value, dict):
        group = f.require_group(key)
        for sub, array in value.items():
          ds = group.create_dataset(sub, data=np.asarray(array), compression="gzip")
          if key == "observations/tactile":
            ds.attrs["channels"] = list(TACTILE_CHANNELS)
      else:
        f.create_dataset(key, data=np.asarray(value), compression="gzip")
    for key, value in attrs.items():
      f.attrs[key] = json.dumps(value) if isinstance(value, (dict, list)) else value


def _collect(f: h5py.File) -> dict[str, np.ndarray]:
  out = {}
  def visit(name, obj):
    if isinstance(obj, h5py.Dataset):
      out[name] = obj[()]
  f.visititems(visit)
  return out


def episode_problems(path: str) -> list[str]:
  """Every problem of the episode file at `path`, each naming the file and the key."""
  try:
    f = h5py.File(path, "r")
  except (OSError, ValueError) as e:
    return [f"{path}: not a readable HDF5 file ({e})"]
  problems = []
  with f:
    try:
      arrays = _collect(f)
    except (OSError, ValueError, KeyError) as e:
      return [f"{path}: corrupt or truncated data ({e})"]
    for key in REQUIRED:
      if key not in arrays:
        problems.append(f"{path}: missing key /{key}")
    for key in REQUIRED_ATTRS:
      if key not in f.attrs:
        problems.append(f"{path}: missing attribute {key!r}")
    if not any(k.startswith("observations/tactile/") for k in arrays):
      problems.append(f"{path}: missing key /observations/tactile/<pad>")
    lengths = {k: len(v) for k, v in arrays.items()}
    if "action" in lengths:
      t = lengths["action"]
      for key, n in sorted(lengths.items()):
        if n != t:
          problems.append(f"{path}: /{key} has {n} steps but /action has {t}")
    for key, value in sorted(arrays.items()):
      if np.issubdtype(value.dtype, np.floating) and not np.all(np.isfinite(value)):
        bad = int(np.argmax(~np.isfinite(value).reshape(len(value), -1).all(axis=1)))
        problems.append(f"{path}: /{key} holds NaN or inf (first at step {bad})")
  return problems


def read_episode(path: str) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
  """(arrays by key, attrs) of a valid episode file; `EpisodeError` names every problem."""
  problems = episode_problems(path)
  if problems:
    raise EpisodeError("; ".join(problems))
  with h5py.File(path, "r") as f:
    arrays = _collect(f)
    attrs = {}
    for key, value in f.attrs.items():
      if isinstance(value, str) and value[:1] in "[{":
        attrs[key] = json.loads(value)   # written as JSON by write_episode
      else:
        attrs[key] = value.item() if isinstance(value, np.generic) else value
  return arrays, attrs


def episode_files(directory: str) -> list[str]:
  if not os.path.isdir(directory):
    raise EpisodeError(f"{directory}: no such dataset directory")
  return sorted(os.path.join(directory, f) for f in os.listdir(directory)
                if f.endswith(".hdf5"))


def write_index(directory: str, layouts: dict[str, Any]) -> dict[str, Any]:
  """Write `metadata.json` (episodes, lengths, sensor layouts, normalisation statistics of
  every float stream over all steps) for the episodes in `directory`; returns it."""
  files = episode_files(directory)
  if not files:
    raise EpisodeError(f"{directory}: no episode files (*.hdf5)")
  episodes, sums = [], {}
  for path in files:
    arrays, attrs = read_episode(path)
    episodes.append({"file": os.path.basename(path), "length": int(len(arrays["action"])),
                     "success": bool(attrs["success"]), "seed": int(attrs["seed"]),
                     "embodiment": attrs["embodiment"]})
    for key, value in arrays.items():
      if np.issubdtype(value.dtype, np.floating):
        v = value.astype(np.float64)
        s = sums.setdefault(key, [0, 0.0, 0.0])
        s[0] += len(v)
        s[1] = s[1] + v.sum(0)
        s[2] = s[2] + (v * v).sum(0)
  stats = {}
  for key, (n, total, squares) in sums.items():
    mean = total / n
    std = np.sqrt(np.maximum(squares / n - mean * mean, 0.0))
    stats[key] = {"mean": np.asarray(mean).tolist(), "std": np.asarray(std).tolist()}
  index = {"episodes": episodes, "num_episodes": len(episodes),
           "total_steps": int(sum(e["length"] for e in episodes)),
           "layouts": layouts, "stats": stats}
  write_json(os.path.join(directory, "metadata.json"), index)
  return index


def validate_dataset(directory: str) -> list[str]:
  """Every problem of the dataset in `directory` (empty list: valid)."""
  try:
    files = episode_files(directory)
  except EpisodeError as e:
    return [str(e)]
  if not files:
    return [f"{directory}: no episode files (*.hdf5)"]
  problems = [p for path in files for p in episode_problems(path)]
  meta = os.path.join(directory, "metadata.json")
  if not os.path.exists(meta):
    problems.append(f"{meta}: missing dataset index")
  else:
    try:
      with open(meta) as f:
        index = json.load(f)
      listed = {e["file"]: e["length"] for e in index["episodes"]}
    except (ValueError, KeyError) as e:
      return problems + [f"{meta}: unreadable index ({e})"]
    names = {os.path.basename(p) for p in files}
    for name in sorted(set(listed) - names):
      problems.append(f"{meta}: lists {name}, which is missing")
    for name in sorted(names - set(listed)):
      problems.append(f"{meta}: does not list {name}")
  return problems
