"""Export a dataset of episode files to the LeRobot v3.0 layout that lerobot 0.4.4 reads,
trains on (`lerobot-train`) and edits (`aggregate_datasets`, `delete_episodes`), without
PyTorch.

  out/data/chunk-000/file-000.parquet            one row per frame, all episodes
  out/videos/<image key>/chunk-000/file-000.mp4  all episodes' frames, when encoded as video
  out/meta/info.json                             codebase_version v3.0, fps, features
  out/meta/stats.json                            per feature: min max mean std count q01..q99
  out/meta/tasks.parquet                         pandas frame indexed by task, column task_index
  out/meta/episodes/chunk-000/file-000.parquet   one row per episode: indices, stats/<f>/<s>

Features. `observation.state` is the hand pose; vectors are fixed-size lists of float32,
tactile pads flattened [N * 4]; `environment_state=KEY` exports that episode key as
`observation.environment_state` instead (state-only policies need it). Camera images
`/observations/images/<cam>` and tactile images `/observations/tactile_image/<pad>` become
`observation.images.<cam>` and `observation.images.tactile_<pad>`, [H, W, 3] uint8 (one
channel repeated to three: LeRobot decodes every image as RGB and its stats are (3, 1, 1)).
They are PNG in the parquet (dtype "image"), or AV1 mp4 as LeRobot encodes them (dtype
"video": libsvtav1, yuv420p, g=2, crf=30, preset 12) when PyAV is installed and both sides
are at least MIN_VIDEO_SIDE: the SVT-AV1 of PyAV 15 (lerobot 0.4.4's pin) dies of SIGFPE on
frames under 25 px wide, and LeRobot's delete_episodes re-encodes videos with it.

Stats follow lerobot.datasets.compute_stats: per episode (images: per channel over the
frames LeRobot samples, scaled to [0, 1]), quantiles from a 5000-bin histogram, and the
dataset's stats are the episodes' aggregated by count (quantiles as count-weighted means).
"""

import io
import json
import os
import warnings

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from core.files import atomic_path, write_json
from mjx_tactile.datasets import episodes as episode_files
from mjx_tactile.datasets import manifest

TASK = "insert the peg into the hole"
ROBOT_TYPE = "mjx_tactile_floating_hand"
ENVIRONMENT_STATE = "observation.environment_state"

# LeRobot feature name -> (episode key, names of the vector's entries)
VECTORS = {
    "observation.state": ("observations/ee_pose", ["x", "y", "z", "qw", "qx", "qy", "qz"]),
    "observation.gripper_pose": ("observations/gripper_pose",
                                 ["x", "y", "z", "qw", "qx", "qy", "qz"]),
    "observation.ft": ("observations/ft", ["fx", "fy", "fz", "tx", "ty", "tz"]),
    "observation.qpos": ("observations/qpos", None),
    "action": ("action", None),
}
IMAGE_SOURCES = {"observations/images/": "observation.images.",
                 "observations/tactile_image/": "observation.images.tactile_"}
IMAGE_NAMES = ["height", "width", "channels"]

# lerobot/datasets/compute_stats.py and utils.py (0.4.4)
QUANTILES = {"q01": 0.01, "q10": 0.10, "q50": 0.50, "q90": 0.90, "q99": 0.99}
QUANTILE_BINS = 5000
CHUNKS_SIZE, DATA_FILES_SIZE_IN_MB, VIDEO_FILES_SIZE_IN_MB = 1000, 100, 200
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-000/file-000.parquet"
# lerobot/datasets/video_utils.py: encode_video_frames' defaults
VIDEO_CODEC, PIX_FMT = "libsvtav1", "yuv420p"
VIDEO_OPTIONS = {"g": "2", "crf": "30", "preset": "12"}
PNG_COMPRESS_LEVEL = 6   # LeRobot's for image (not video) features
MIN_VIDEO_SIDE = 32   # px; smaller images (most tactile pads) stay PNG


# ---------------------------------------------------------------- statistics

def _histogram_quantiles(x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> dict:
  """LeRobot's RunningQuantileStats quantiles of `x` [N, D]: a QUANTILE_BINS histogram per
  column on [min - 1e-10, max + 1e-10], the first bin whose cumulative count reaches q * N,
  linearly interpolated inside it (the lower edge when it is the first bin)."""
  out = {key: np.empty(x.shape[1]) for key in QUANTILES}
  for d in range(x.shape[1]):
    edges = np.linspace(lo[d] - 1e-10, hi[d] + 1e-10, QUANTILE_BINS + 1)
    cumulative = np.cumsum(np.histogram(x[:, d], bins=edges)[0])
    for key, q in QUANTILES.items():
      target = q * len(x)
      i = int(np.searchsorted(cumulative, target))
      if i == 0 or i >= len(cumulative):
        out[key][d] = edges[0] if i == 0 else edges[-1]
        continue
      before, inside = cumulative[i - 1], cumulative[i] - cumulative[i - 1]
      out[key][d] = edges[i] if inside == 0 else (
          edges[i] + (target - before) / inside * (edges[i + 1] - edges[i]))
  return out


def feature_stats(x: np.ndarray, count: int | None = None) -> dict[str, np.ndarray]:
  """min, max, mean, std, count and quantiles of `x` [N, D] over N, as LeRobot's
  get_feature_stats computes them (fewer than 2 rows: every quantile is the mean)."""
  x = x.astype(np.float64)
  stats = {"min": x.min(0), "max": x.max(0), "mean": x.mean(0),
           "std": np.sqrt(np.maximum((x * x).mean(0) - x.mean(0) ** 2, 0.0)),
           "count": np.array([len(x) if count is None else count])}
  if len(x) < 2:
    stats["std"] = x.std(0)
    return stats | {key: stats["mean"].copy() for key in QUANTILES}
  return stats | _histogram_quantiles(x, stats["min"], stats["max"])


def sampled_frames(length: int) -> np.ndarray:
  """The frame indices LeRobot's sample_indices reads for image stats: all of a short
  episode, about length ** 0.75 (100 to 10,000) evenly spaced frames of a long one."""
  n = length if length < 100 else max(100, min(int(length ** 0.75), 10_000))
  return np.round(np.linspace(0, length - 1, n)).astype(int)


def image_stats(frames: np.ndarray) -> dict[str, np.ndarray]:
  """Per-channel stats of `frames` [T, H, W, 3] uint8 in [0, 1], as LeRobot computes an
  image feature's: over the sampled frames, strided when a side reaches 300 px."""
  sample = frames[sampled_frames(len(frames))]
  h, w = sample.shape[1:3]
  if max(h, w) >= 300:
    step = int(w / 150) if w > h else int(h / 150)
    sample = sample[:, ::step, ::step]
  stats = feature_stats(sample.reshape(-1, 3), count=len(sample))
  return {k: v if k == "count" else v / 255.0 for k, v in stats.items()}


def aggregate_stats(stats: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
  """One feature's stats over episodes, as LeRobot's aggregate_feature_stats: means and
  quantiles weighted by count, variance by the parallel algorithm."""
  counts = np.array([s["count"][0] for s in stats], np.float64)[:, None]
  total = counts.sum()
  means = np.stack([s["mean"] for s in stats])
  mean = (means * counts).sum(0) / total
  variance = ((np.stack([s["std"] for s in stats]) ** 2 + (means - mean) ** 2) * counts).sum(0)
  out = {"min": np.stack([s["min"] for s in stats]).min(0),
         "max": np.stack([s["max"] for s in stats]).max(0), "mean": mean,
         "std": np.sqrt(variance / total), "count": np.array([int(total)])}
  for key in QUANTILES:
    out[key] = (np.stack([s[key] for s in stats]) * counts).sum(0) / total
  return out


def _stats_json(stats: dict[str, np.ndarray], image: bool) -> dict:
  """JSON lists; image stats (3,) -> (3, 1, 1) as LeRobot stores them."""
  return {k: (v.reshape(3, 1, 1) if image and k != "count" else v).tolist()
          for k, v in stats.items()}


# ---------------------------------------------------------------- features and images

def _vector_names(arrays: dict, environment_state: str | None) -> dict[str, tuple]:
  """LeRobot vector feature -> (episode key, entry names)."""
  features = {}
  for name, (key, names) in VECTORS.items():
    if key != environment_state:
      features[name] = (key, names)
  for key in sorted(arrays):
    if key.startswith("observations/tactile/") and key != environment_state:
      features[f"observation.tactile.{key.rsplit('/', 1)[1]}"] = (key, None)
  if environment_state is not None:
    features[ENVIRONMENT_STATE] = (environment_state, None)
  return features


def _image_names(arrays: dict) -> dict[str, str]:
  """LeRobot image feature -> episode key."""
  return {prefix_to + key[len(prefix):]: key for key in sorted(arrays)
          for prefix, prefix_to in IMAGE_SOURCES.items() if key.startswith(prefix)}


def as_rgb(frames: np.ndarray, where: str) -> np.ndarray:
  """[T, H, W], [T, H, W, 1] or [T, H, W, 3] uint8 -> [T, H, W, 3]."""
  if frames.dtype != np.uint8:
    raise episode_files.EpisodeError(f"{where}: images must be uint8, got {frames.dtype}")
  if frames.ndim == 3:
    frames = frames[..., None]
  if frames.ndim != 4 or frames.shape[-1] not in (1, 3):
    raise episode_files.EpisodeError(
        f"{where}: images must be [T, H, W], [T, H, W, 1] or [T, H, W, 3], got "
        f"{list(frames.shape)}")
  return np.repeat(frames, 3, axis=-1) if frames.shape[-1] == 1 else frames


def png(frame: np.ndarray) -> bytes:
  from PIL import Image  # Pillow comes with matplotlib
  buffer = io.BytesIO()
  Image.fromarray(frame).save(buffer, format="PNG", compress_level=PNG_COMPRESS_LEVEL)
  return buffer.getvalue()


def video_codec_problem() -> str | None:
  """Why mp4 video features cannot be written here, or None."""
  try:
    import av
  except ImportError:
    return "PyAV is not installed (pip install 'mjx-tactile[video]')"
  try:
    av.codec.Codec(VIDEO_CODEC, "w")
  except Exception as e:   # av raises UnknownCodecError, a ValueError, or others by version
    return f"this PyAV's FFmpeg has no {VIDEO_CODEC} encoder ({type(e).__name__}: {e})"
  return None


class _VideoWriter:
  """One mp4 stream of every episode's frames of one image feature, LeRobot's encoding."""

  def __init__(self, path: str, fps: int, height: int, width: int):
    import av
    os.environ.setdefault("SVT_LOG", "1")   # SVT-AV1 prints its banner per stream otherwise
    os.makedirs(os.path.dirname(path), exist_ok=True)
    self.path, self.frames, self._open = path, 0, True
    self._container = av.open(path + ".tmp.mp4", "w")
    self._stream = self._container.add_stream(VIDEO_CODEC, fps, options=dict(VIDEO_OPTIONS))
    self._stream.pix_fmt, self._stream.height, self._stream.width = PIX_FMT, height, width

  def write(self, frames: np.ndarray) -> None:
    import av
    for frame in frames:
      for packet in self._stream.encode(av.VideoFrame.from_ndarray(frame, format="rgb24")):
        self._container.mux(packet)
    self.frames += len(frames)

  def close(self) -> dict:
    """Flushes and moves the file in place; returns info.json's `info` of the feature."""
    for packet in self._stream.encode():
      self._container.mux(packet)
    self._container.close()
    self._open = False
    os.replace(self.path + ".tmp.mp4", self.path)
    return {"video.height": self._stream.height, "video.width": self._stream.width,
            "video.codec": self._stream.codec_context.codec.canonical_name,
            "video.pix_fmt": PIX_FMT, "video.is_depth_map": False,
            "video.fps": int(self._stream.codec_context.framerate), "video.channels": 3,
            "has_audio": False}

  def abort(self) -> None:
    if self._open:
      self._container.close()
      self._open = False
    if os.path.exists(self.path + ".tmp.mp4"):
      os.remove(self.path + ".tmp.mp4")


# ---------------------------------------------------------------- parquet

def _write_parquet(table: pa.Table, path: str) -> None:
  with atomic_path(path) as tmp:
    pq.write_table(table, tmp)


def _hf_feature(feature: dict) -> dict:
  """The `datasets` 4 Features entry LeRobot's get_hf_features_from_features makes."""
  if feature["dtype"] == "image":
    return {"_type": "Image"}
  value = {"dtype": feature["dtype"], "_type": "Value"}
  if feature["shape"] == [1]:
    return value
  return {"feature": value, "length": feature["shape"][0], "_type": "List"}


def _data_table(columns: dict[str, pa.Array], features: dict) -> pa.Table:
  """The frames, with the `huggingface` schema metadata `datasets` writes, so that
  `datasets.Dataset.from_parquet` (aggregate_datasets) reads image columns as images."""
  table = pa.table(columns)
  hf = {name: _hf_feature(features[name]) for name in columns}
  return table.replace_schema_metadata(
      {"huggingface": json.dumps({"info": {"features": hf}})})


def _tasks_table(tasks: list[str]) -> pa.Table:
  """tasks.parquet as pandas writes LeRobot's `DataFrame({"task_index": ...}, index=tasks)`;
  its index is named "task" so that the file reads as a plain table too."""
  table = pa.table({"task_index": pa.array(range(len(tasks)), pa.int64()),
                    "task": pa.array(tasks, pa.string())})
  pandas = {
      "index_columns": ["task"],
      "column_indexes": [{"name": None, "field_name": None, "pandas_type": "unicode",
                          "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
      "columns": [{"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
                   "numpy_type": "int64", "metadata": None},
                  {"name": "task", "field_name": "task", "pandas_type": "unicode",
                   "numpy_type": "object", "metadata": None}],
      "creator": {"library": "pyarrow", "version": pa.__version__}, "pandas_version": "2.2.3"}
  return table.replace_schema_metadata({"pandas": json.dumps(pandas)})


def _column(values: np.ndarray) -> pa.Array:
  if values.ndim == 2:
    return pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1)), values.shape[1])
  return pa.array(values)


# ---------------------------------------------------------------- export

def export(dataset_dir: str, out: str, video: bool | None = None,
           environment_state: str | None = None, task: str = TASK) -> dict:
  """Write the LeRobot v3.0 export of the complete dataset in `dataset_dir` into `out`;
  returns info.json. `video`: images of MIN_VIDEO_SIDE px and more as mp4 (True), every
  image as PNG (False), or mp4 when PyAV can encode it and PNG otherwise, with a warning
  that says why (None). `environment_state`:
  an episode key (e.g. "observations/tactile/left") exported as
  `observation.environment_state`."""
  files = manifest.check_dataset(dataset_dir)
  if video is None or video:
    problem = video_codec_problem()
    if problem and video:
      raise RuntimeError(f"cannot write mp4 video features: {problem}; or export with "
                         "video=False for PNG image features")
    if problem:
      warnings.warn(f"LeRobot export: images written as PNG image features, not mp4 video: "
                    f"{problem}", stacklevel=2)
    video = problem is None
  writers: dict[str, _VideoWriter] = {}
  try:
    info = _export(files, out, video, environment_state, task, writers)
  except BaseException:
    for writer in writers.values():
      writer.abort()
    raise
  return info


def _export(files: list[str], out: str, video: bool, environment_state: str | None, task: str,
            writers: dict) -> dict:
  columns: dict[str, list] = {}
  episode_stats: dict[str, list] = {}
  episode_rows, shapes = [], {}
  fps = vectors = images = None
  start = 0
  for episode_index, path in enumerate(files):
    arrays, attrs = episode_files.read_episode(path)
    if fps is None:
      fps = float(attrs["fps"])
      if not fps.is_integer():
        raise episode_files.EpisodeError(f"{path}: fps {fps} is not an integer, as LeRobot "
                                         "datasets (and their videos) need")
      if environment_state is not None and environment_state not in arrays:
        raise episode_files.EpisodeError(
            f"{path}: no key /{environment_state} for environment_state; it has "
            + ", ".join(f"/{k}" for k in sorted(arrays)))
      vectors, images = _vector_names(arrays, environment_state), _image_names(arrays)
    if float(attrs["fps"]) != fps:
      raise episode_files.EpisodeError(f"{path}: fps {attrs['fps']} differs from {fps}")
    missing = [k for k, _ in vectors.values() if k not in arrays]
    if missing or _image_names(arrays) != images:
      raise episode_files.EpisodeError(
          f"{path}: its keys differ from those of {files[0]}: "
          + (f"no {', '.join('/' + k for k in missing)}" if missing else
             f"images {sorted(_image_names(arrays).values())}, not {sorted(images.values())}"))
    t = len(arrays["action"])
    frame = {name: arrays[key].reshape(t, -1).astype(np.float32)
             for name, (key, _) in vectors.items()}
    frame |= {"timestamp": (np.arange(t) / fps).astype(np.float32),
              "frame_index": np.arange(t, dtype=np.int64),
              "episode_index": np.full(t, episode_index, np.int64),
              "index": np.arange(start, start + t, dtype=np.int64),
              "task_index": np.zeros(t, np.int64),
              "phase": arrays["phase"].astype(np.int64),
              "next.success": (np.arange(t) == t - 1) & bool(attrs["success"])}
    row = {"episode_index": episode_index, "tasks": [task], "length": t,
           "data/chunk_index": 0, "data/file_index": 0,
           "dataset_from_index": start, "dataset_to_index": start + t}
    for name, key in images.items():
      rgb = as_rgb(arrays[key], f"{path}: /{key}")
      shape = shapes.setdefault(name, list(rgb.shape[1:]))
      if list(rgb.shape[1:]) != shape:
        raise episode_files.EpisodeError(f"{path}: /{key} is {list(rgb.shape[1:3])} pixels, "
                                         f"{files[0]}'s are {shape[:2]}")
      if video and min(shape[:2]) >= MIN_VIDEO_SIDE:
        if name not in writers:
          writers[name] = _VideoWriter(
              os.path.join(out, VIDEO_PATH.format(video_key=name, chunk_index=0, file_index=0)),
              int(fps), *shape[:2])
        writers[name].write(rgb)
        row |= {f"videos/{name}/chunk_index": 0, f"videos/{name}/file_index": 0,
                f"videos/{name}/from_timestamp": start / fps,
                f"videos/{name}/to_timestamp": (start + t) / fps}
      else:
        columns.setdefault(name, []).extend({"bytes": png(f), "path": None} for f in rgb)
      episode_stats.setdefault(name, []).append(image_stats(rgb))
    for name, values in frame.items():
      columns.setdefault(name, []).append(values)
      episode_stats.setdefault(name, []).append(feature_stats(values.reshape(t, -1)))
    row |= {"success": bool(attrs["success"]), "source_file": os.path.basename(path)}
    episode_rows.append(row)
    start += t
  features = {name: {"dtype": "video" if name in writers else "image", "shape": shapes[name],
                     "names": IMAGE_NAMES} for name in images}
  for name, writer in writers.items():
    features[name]["info"] = writer.close()
  table = {}
  for name, chunks in columns.items():
    if name in images:
      table[name] = pa.array(chunks, pa.struct([("bytes", pa.binary()), ("path", pa.string())]))
      continue
    values = np.concatenate(chunks)
    table[name] = _column(values)
    features[name] = {"dtype": "bool" if values.dtype == bool else str(values.dtype),
                      "shape": [values.shape[1]] if values.ndim == 2 else [1],
                      "names": vectors[name][1] if name in vectors else None}
  _write_parquet(_data_table(table, features),
                 os.path.join(out, DATA_PATH.format(chunk_index=0, file_index=0)))
  stats = {}
  for name, per_episode in episode_stats.items():
    image = name in images
    for row, s in zip(episode_rows, per_episode):
      row |= {f"stats/{name}/{k}": v for k, v in _stats_json(s, image).items()}
    stats[name] = _stats_json(aggregate_stats(per_episode), image)
  for row in episode_rows:
    row |= {"meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0}
  _write_parquet(pa.Table.from_pylist(episode_rows), os.path.join(out, EPISODES_PATH))
  _write_parquet(_tasks_table([task]), os.path.join(out, "meta/tasks.parquet"))
  info = {
      "codebase_version": "v3.0", "robot_type": ROBOT_TYPE, "total_episodes": len(files),
      "total_frames": start, "total_tasks": 1, "chunks_size": CHUNKS_SIZE,
      "data_files_size_in_mb": DATA_FILES_SIZE_IN_MB,
      "video_files_size_in_mb": VIDEO_FILES_SIZE_IN_MB, "fps": int(fps),
      "splits": {"train": f"0:{len(files)}"}, "data_path": DATA_PATH,
      "video_path": VIDEO_PATH if writers else None, "features": features,
  }
  for name, content in (("info.json", info), ("stats.json", stats)):
    write_json(os.path.join(out, "meta", name), content, indent=2)
  return info
