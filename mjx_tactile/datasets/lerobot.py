"""Export a dataset of episode files to the LeRobot v3.0 layout, without PyTorch.

  out/data/chunk-000/file-000.parquet          one row per frame, all episodes
  out/meta/info.json                           codebase_version v3.0, fps, features
  out/meta/stats.json                          per-feature mean, std, min, max
  out/meta/tasks.parquet                       task_index, task
  out/meta/episodes/chunk-000/file-000.parquet one row per episode

Vector features are fixed-size lists of float32; tactile pads are flattened [N * 4].
"""

import json
import os

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from core.files import atomic_path, write_json
from mjx_tactile.datasets import episodes as episode_files

TASK = "insert the peg into the hole"

# LeRobot feature name -> episode key
FEATURES = {
    "observation.state": "observations/ee_pose",
    "observation.gripper_pose": "observations/gripper_pose",
    "observation.ft": "observations/ft",
    "observation.qpos": "observations/qpos",
    "action": "action",
}


def _features_of(arrays: dict) -> dict[str, str]:
  features = dict(FEATURES)
  for key in sorted(arrays):
    if key.startswith("observations/tactile/"):
      features[f"observation.tactile.{key.rsplit('/', 1)[1]}"] = key
  return features


def _write_parquet(table: pa.Table, path: str) -> None:
  with atomic_path(path) as tmp:
    pq.write_table(table, tmp)


def export(dataset_dir: str, out: str) -> dict:
  """Write the LeRobot v3.0 export of `dataset_dir` into `out`; returns info.json."""
  files = episode_files.episode_files(dataset_dir)
  if not files:
    raise episode_files.EpisodeError(f"{dataset_dir}: no episode files (*.hdf5)")
  columns: dict[str, list] = {}
  episode_rows = []
  fps = None
  features = None
  start = 0
  for episode_index, path in enumerate(files):
    arrays, attrs = episode_files.read_episode(path)
    fps = fps or float(attrs["fps"])
    if float(attrs["fps"]) != fps:
      raise episode_files.EpisodeError(f"{path}: fps {attrs['fps']} differs from {fps}")
    features = features or _features_of(arrays)
    t = len(arrays["action"])
    for name, key in features.items():
      if key not in arrays:
        raise episode_files.EpisodeError(f"{path}: missing key /{key}")
      columns.setdefault(name, []).append(arrays[key].reshape(t, -1).astype(np.float32))
    columns.setdefault("timestamp", []).append((np.arange(t) / fps).astype(np.float32))
    columns.setdefault("frame_index", []).append(np.arange(t, dtype=np.int64))
    columns.setdefault("episode_index", []).append(np.full(t, episode_index, np.int64))
    columns.setdefault("task_index", []).append(np.zeros(t, np.int64))
    columns.setdefault("phase", []).append(arrays["phase"].astype(np.int64))
    columns.setdefault("next.success", []).append(
        (np.arange(t) == t - 1) & bool(attrs["success"]))
    episode_rows.append({"episode_index": episode_index, "length": t, "tasks": [TASK],
                         "data/chunk_index": 0, "data/file_index": 0,
                         "dataset_from_index": start, "dataset_to_index": start + t,
                         "success": bool(attrs["success"]),
                         "source_file": os.path.basename(path)})
    start += t
  total = start
  table = {}
  info_features = {}
  stats = {}
  for name, chunks in columns.items():
    values = np.concatenate(chunks)
    if values.ndim == 2:
      width = values.shape[1]
      flat = pa.array(values.reshape(-1), pa.float32())
      table[name] = pa.FixedSizeListArray.from_arrays(flat, width)
      info_features[name] = {"dtype": "float32", "shape": [width], "names": None}
    else:
      table[name] = pa.array(values)
      info_features[name] = {"dtype": str(values.dtype), "shape": [1], "names": None}
    as_float = values.astype(np.float64).reshape(total, -1)
    stats[name] = {"mean": as_float.mean(0).tolist(), "std": as_float.std(0).tolist(),
                   "min": as_float.min(0).tolist(), "max": as_float.max(0).tolist(),
                   "count": [total]}
  table["index"] = pa.array(np.arange(total, dtype=np.int64))
  info_features["index"] = {"dtype": "int64", "shape": [1], "names": None}
  _write_parquet(pa.table(table), os.path.join(out, "data/chunk-000/file-000.parquet"))
  _write_parquet(pa.Table.from_pylist(episode_rows),
                 os.path.join(out, "meta/episodes/chunk-000/file-000.parquet"))
  _write_parquet(pa.table({"task_index": [0], "task": [TASK]}), os.path.join(out, "meta/tasks.parquet"))
  info = {
      "codebase_version": "v3.0", "robot_type": "mjx_tactile_floating_hand", "fps": fps,
      "total_episodes": len(files), "total_frames": total, "total_tasks": 1,
      "chunks_size": 1000, "data_files_size_in_mb": 100,
      "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
      "video_path": None, "splits": {"train": f"0:{len(files)}"}, "features": info_features,
  }
  for name, content in (("info.json", info), ("stats.json", stats)):
    write_json(os.path.join(out, "meta", name), content, indent=2)
  return info
