"""Episode files in the ALOHA / ACT HDF5 layout, one file per episode.

  /observations/qpos              [T, nq]
  /observations/ee_pose           [T, 7]   hand position and quaternion (w, x, y, z)
  /observations/gripper_pose      [T, 7]   (PegInsertion)
  /observations/ft                [T, 6]   wrist force (N) and torque (N m)
  /observations/tactile/<pad>     [T, N, 4] per taxel: depth (m), F_n, F_t1, F_t2 (N)
  /observations/tactile_image/<pad> [T, H, W] uint8 depth image (grid pads only)
  /observations/audio             [T, frames, 64] log-mel (when recorded)
  /observations/images/<cam>      [T, H, W, C] uint8 (C = 1: depth, 0 at the camera, 255 at
                                           the env's cameras.max_depth)
  /action                         [T, A]   env units [-1, 1] (PegInsertion: A = 6, the delta
                                           end-effector pose; bimanual: A = 14)
  /phase                          [T]      the expert's phase (its PHASE_NAMES)
  attrs: scene, config (JSON), embodiment, seed, success, fps
         (recorded by mjx_tactile.demos also: episode_index, and hole_pos (JSON [3]) and
         tactile_fps for PegInsertion, subtasks (JSON) and flipped for the bimanual envs)

ContourWipe (seed 004) adds the env's observations (depth [T, H, W] m, tactile_depth
[T, h, w] m, proprio [T, 7]) and per-step normal_force, contact_force, contact and progress;
its keys are listed in mjx_tactile/experts/contour_wipe.py.

Two-arm envs (ZipTieInsertion, VelcroFastening) add an arm axis: ee_pose [T, 2, 7] and
ft [T, 2, 6], left arm first; their pads are left_a, left_b, right_a, right_b.

Writes are atomic (a temporary file, then a rename). Reading checks every key, every
attribute, the per-step shapes, the stream lengths and NaNs, and raises `EpisodeError`
naming the file and the key; it never drops or pads an episode. Whether a directory of
episodes is a complete dataset is `mjx_tactile.datasets.manifest`'s question.
"""

import json
import os
from typing import Any

import h5py
import numpy as np

from core.files import atomic_path, write_json

REQUIRED = ("observations/qpos", "observations/ee_pose", "observations/ft", "action", "phase")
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


# Per-step shape of every key the layout fixes; None: a width the env declares; a leading
# `...`: any leading axes (the arm axis of two-arm envs).
LAYOUT = {"observations/qpos": (None,), "observations/ee_pose": (..., 7),
          "observations/gripper_pose": (..., 7), "observations/ft": (..., 6), "action": (None,),
          "phase": ()}


_BIMANUAL = {"observations/qpos": (14,), "observations/ee_pose": (2, 7),
             "observations/ft": (2, 6), "action": (14,)}
# The widths each scene fixes, checked without a manifest; its keys are required of it.
SCENE_LAYOUTS = {
    "PegInsertion": {"observations/ee_pose": (7,), "observations/gripper_pose": (7,),
                     "observations/ft": (6,), "action": (6,)},
    "ZipTieInsertion": _BIMANUAL, "VelcroFastening": _BIMANUAL,
    "ExploratoryInsertion": {"observations/ee_pose": (7,), "observations/gripper_pose": (7,),
                             "observations/ft": (6,), "action": (6,)},
    "ContourWipe": {"observations/qpos": (6,), "observations/ee_pose": (7,),
                    "observations/ft": (6,), "observations/proprio": (7,),
                    "observations/depth": (None, None), "observations/tactile_depth": (None, None),
                    "action": (6,)},
}


def _shape_matches(step: tuple, want: tuple) -> bool:
  if want[:1] == (...,):
    tail = want[1:]
    return len(step) >= len(tail) and _shape_matches(step[len(step) - len(tail):], tail)
  return len(step) == len(want) and all(w is None or w == s for w, s in zip(want, step))


def _collect(f: h5py.File) -> dict[str, np.ndarray]:
  out = {}
  def visit(name, obj):
    if isinstance(obj, h5py.Dataset):
      out[name] = obj[()]
  f.visititems(visit)
  return out


def _why(e: Exception) -> str:
  return f"{type(e).__name__}: {e}"


def _read_arrays(f: h5py.File, path: str) -> tuple[dict[str, np.ndarray], list[str]]:
  """Every readable array of `f`, and one problem per key that cannot be read."""
  names = []
  try:
    f.visititems(lambda name, obj: names.append(name) if isinstance(obj, h5py.Dataset) else None)
  except Exception as e:   # h5py raises RuntimeError, OSError, KeyError... on corrupt files
    return {}, [f"{path}: corrupt or truncated file, its keys cannot be listed ({_why(e)})"]
  arrays, problems = {}, []
  for name in names:
    try:
      arrays[name] = f[name][()]
    except Exception as e:   # as above: zeroed or cut chunks fail in many ways
      problems.append(f"{path}: /{name} is unreadable, corrupt or truncated ({_why(e)})")
  return arrays, problems


def _attr_problem(key: str, value: Any) -> str | None:
  """What is wrong with attribute `key`, or None."""
  number = (int, float, np.integer, np.floating)
  if key == "config":
    try:
      ok = isinstance(value, str) and isinstance(json.loads(value), dict)
    except ValueError:
      ok = False
    return None if ok else f"must be a JSON object, got {str(value)[:40]!r}"
  if key == "hole_pos":
    try:
      hole = np.asarray(json.loads(value) if isinstance(value, str) else value, float)
      ok = hole.shape == (3,) and bool(np.all(np.isfinite(hole)))
    except (ValueError, TypeError):
      ok = False
    return None if ok else f"must be 3 finite numbers (m), got {str(value)[:40]!r}"
  if key == "success":
    return None if isinstance(value, (bool, np.bool_)) else f"must be a bool, got {value!r}"
  if key in ("fps", "tactile_fps"):
    ok = isinstance(value, number) and not isinstance(value, (bool, np.bool_)) and value > 0
    return None if ok else f"must be a number > 0, got {value!r}"
  if key in ("seed", "episode_index"):
    ok = isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))
    return None if ok and value >= 0 else f"must be an integer >= 0, got {value!r}"
  if key in ("scene", "embodiment"):
    return None if isinstance(value, str) and value else f"must be a name, got {value!r}"
  return None


def _shape_problems(path: str, arrays: dict[str, np.ndarray],
                    shapes: dict[str, list[int]] | None, unreadable: list[str],
                    scene: str | None) -> list[str]:
  """Per-step shapes against the layout (the scene's where it is known), and against the
  env's declared `shapes`; keys already reported in `unreadable` are not reported missing."""
  problems = []
  layout = LAYOUT | SCENE_LAYOUTS.get(scene, {})
  for key, value in sorted(arrays.items()):
    step = tuple(value.shape[1:])
    want = layout.get(key)
    if key.startswith("observations/tactile/"):
      want = (None, len(TACTILE_CHANNELS))
    if shapes and key in shapes:
      want = tuple(shapes[key])
    if value.ndim == 0 or (want is not None and not _shape_matches(step, want)):
      expected = "[T" + "".join(
          f", {'...' if w is ... else '*' if w is None else w}" for w in (want or ())) + "]"
      problems.append(f"{path}: /{key} has shape {list(value.shape)}, expected {expected}")
  for key in sorted(set(shapes or ()) - set(arrays)):
    if key not in REQUIRED and not any(p.startswith(f"{path}: /{key} ") for p in unreadable):
      problems.append(f"{path}: missing key /{key} (the dataset's env declares it)")
  return problems


def episode_problems(path: str, shapes: dict[str, list[int]] | None = None,
                     required_attrs: tuple[str, ...] = REQUIRED_ATTRS,
                     length: int | None = None) -> list[str]:
  """Every problem of the episode file at `path`, each naming the file and the key; never
  raises. `shapes`: declared per-step shapes by key; `length`: the steps its index says."""
  try:
    f = h5py.File(path, "r")
  except Exception as e:   # h5py raises OSError, RuntimeError, ValueError... on corrupt files
    return [f"{path}: not a readable HDF5 file ({_why(e)})"]
  with f:
    arrays, problems = _read_arrays(f, path)
    if problems and not arrays:
      return problems
    try:
      scene = f.attrs.get("scene")
    except Exception:   # reported below, with the other attributes
      scene = None
    scene = scene if isinstance(scene, str) else None
    for key in REQUIRED + tuple(k for k in SCENE_LAYOUTS.get(scene, {}) if k not in REQUIRED):
      if key not in arrays and not any(p.startswith(f"{path}: /{key} ") for p in problems):
        problems.append(f"{path}: missing key /{key}")
    for key in required_attrs:
      try:
        present = key in f.attrs
        value = f.attrs[key] if present else None
      except Exception as e:   # as above
        problems.append(f"{path}: attribute {key!r} is unreadable ({_why(e)})")
        continue
      why = _attr_problem(key, value) if present else "missing"
      if why:
        problems.append(f"{path}: attribute {key!r} {why}" if present
                        else f"{path}: missing attribute {key!r}")
  if not any(k.startswith("observations/tactile/") for k in arrays):
    problems.append(f"{path}: missing key /observations/tactile/<pad>")
  problems += _shape_problems(path, arrays, shapes, problems, scene)
  lengths = {k: len(v) for k, v in arrays.items() if v.ndim}
  if "action" in lengths:
    t = lengths["action"]
    for key, n in sorted(lengths.items()):
      if n != t:
        problems.append(f"{path}: /{key} has {n} steps but /action has {t}")
    if length is not None and t != length:
      problems.append(f"{path}: /action has {t} steps but the manifest says {length}")
  for key, value in sorted(arrays.items()):
    if np.issubdtype(value.dtype, np.floating) and value.ndim and not np.all(np.isfinite(value)):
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
