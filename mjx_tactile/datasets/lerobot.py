"""Export a dataset of episode files to the LeRobot v3.0 layout that lerobot 0.4.4 reads,
trains on (`lerobot-train`) and edits (`aggregate_datasets`, `delete_episodes`), and import
a LeRobot v3.0 dataset back into episode files, without PyTorch.

  python -m mjx_tactile.datasets.lerobot export DIR OUT [--video/--no-video]
  python -m mjx_tactile.datasets.lerobot import LEROBOT_DIR OUT [--overwrite]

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

Episode attributes (every one the episode file has: scene, config, embodiment, seed, success,
fps and, from mjx_tactile.demos, episode_index, hole_pos, tactile_fps) go to meta/episodes'
JSON string column ATTRS_COLUMN; /observations/audio, when recorded, to observation.audio.

Import (`import_dataset`): our own export (robot_type in ROBOT_TYPES) maps back to the keys it
came from by the tables the export uses (VECTORS, TACTILE_SOURCE, AUDIO_SOURCE,
IMAGE_SOURCES, and info.json's ENVIRONMENT_STATE_SOURCE) and gets its episode attributes back
from ATTRS_COLUMN, so that retarget.load_robot_rate reads it as it reads the original; a
dataset recorded elsewhere maps to the closest layout (FOREIGN, FOREIGN_IMAGES), keeps other
numeric features under EXTRA and fills the keys the layout requires with listed placeholders.
`import_dataset`'s docstring has the rest.
"""

import argparse
import io
import json
import os
import sys
import warnings

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from core.files import atomic_path, write_json
from mjx_tactile.datasets import episodes as episode_files
from mjx_tactile.datasets import manifest

TASK = "insert the peg into the hole"
ROBOT_TYPE = "mjx_tactile_floating_hand"
# the task and robot_type of each scene's export (PegInsertion: TASK, ROBOT_TYPE)
SCENE_TASKS = {"PegInsertion": TASK,
               "ZipTieInsertion": "turn the zip tie's teeth to the pawl and insert it",
               "VelcroFastening": "press the hook strip onto the loop strip",
               "ExploratoryInsertion": "press and tilt the object on the hole's edge",
               "ContourWipe": "wipe along the body part's surface keeping contact"}
ROBOT_TYPES = {"PegInsertion": ROBOT_TYPE, "ZipTieInsertion": "mjx_tactile_bimanual_grippers",
               "VelcroFastening": "mjx_tactile_bimanual_grippers",
               "ExploratoryInsertion": ROBOT_TYPE, "ContourWipe": ROBOT_TYPE}
ARMS = ("left", "right")   # the arm axis of two-arm episodes (ee_pose [T, 2, 7], ft [T, 2, 6])
# info.json key: per-step shapes of the vectors flattened by the export, restored on import
VECTOR_SHAPES = "mjx_tactile/vector_shapes"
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
TACTILE_SOURCE = ("observations/tactile/", "observation.tactile.")   # pads, [N, 4] -> [N * 4]
AUDIO_SOURCE = ("observations/audio", "observation.audio")   # when recorded: [F, 64] -> [F * 64]
AUDIO_MELS = 64   # mel bins of /observations/audio (episodes.py, audio.py)
IMAGE_SOURCES = {"observations/images/": "observation.images.",
                 "observations/tactile_image/": "observation.images.tactile_"}
# info.json key naming the episode key exported as observation.environment_state
ENVIRONMENT_STATE_SOURCE = "environment_state_source"
# meta/episodes column: the episode file's attributes (scene, config, embodiment, seed, success,
# fps, episode_index, hole_pos, tactile_fps, ...) as one JSON object, which import_dataset
# restores. A string column: aggregate_datasets carries every episodes column along (pandas
# read, index columns updated, concatenated); delete_episodes and other dataset_tools edits
# rebuild the rows from LeRobot's own columns and drop it (and `success`, `source_file`).
ATTRS_COLUMN = "mjx_tactile/attrs"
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
    if key != environment_state and key in arrays:
      if names and arrays[key].ndim == 3:   # one row of entries per arm
        names = [f"{arm}_{n}" for arm in ARMS[:arrays[key].shape[1]] for n in names]
      features[name] = (key, names)
  for key in sorted(arrays):
    if key.startswith(TACTILE_SOURCE[0]) and key != environment_state:
      features[TACTILE_SOURCE[1] + key[len(TACTILE_SOURCE[0]):]] = (key, None)
  if AUDIO_SOURCE[0] in arrays and AUDIO_SOURCE[0] != environment_state:
    features[AUDIO_SOURCE[1]] = (AUDIO_SOURCE[0], None)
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

def _attrs_json(attrs: dict, path: str) -> str:
  """The episode's attributes as read_episode returns them (config and hole_pos decoded) as
  one JSON object, in their order, so that write_episode writes them back as they were."""
  def plain(value):
    if isinstance(value, np.ndarray):
      return value.tolist()
    if isinstance(value, np.generic):
      return value.item()
    if isinstance(value, bytes):
      return value.decode()
    raise TypeError(f"{path}: attribute value {value!r} ({type(value).__name__}) is not JSON")
  return json.dumps(attrs, default=plain, allow_nan=False)


def export(dataset_dir: str, out: str, video: bool | None = None,
           environment_state: str | None = None, task: str | None = None) -> dict:
  """Write the LeRobot v3.0 export of the complete dataset in `dataset_dir` into `out`;
  returns info.json. `video`: images of MIN_VIDEO_SIDE px and more as mp4 (True), every
  image as PNG (False), or mp4 when PyAV can encode it and PNG otherwise, with a warning
  that says why (None). `environment_state`:
  an episode key (e.g. "observations/tactile/left") exported as
  `observation.environment_state`. `task`: the task string (default: the scene's,
  SCENE_TASKS)."""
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
  fps = vectors = images = vector_shapes = None
  start = 0
  for episode_index, path in enumerate(files):
    arrays, attrs = episode_files.read_episode(path)
    if fps is None:
      fps = float(attrs["fps"])
      scene = str(attrs["scene"])
      task = task or SCENE_TASKS.get(scene, TASK)
      if not fps.is_integer():
        raise episode_files.EpisodeError(f"{path}: fps {fps} is not an integer, as LeRobot "
                                         "datasets (and their videos) need")
      if environment_state is not None and environment_state not in arrays:
        raise episode_files.EpisodeError(
            f"{path}: no key /{environment_state} for environment_state; it has "
            + ", ".join(f"/{k}" for k in sorted(arrays)))
      vectors, images = _vector_names(arrays, environment_state), _image_names(arrays)
      vector_shapes = {key: list(arrays[key].shape[1:]) for key, _ in vectors.values()
                       if arrays[key].ndim == 3 and not key.startswith(TACTILE_SOURCE[0])}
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
    row |= {"success": bool(attrs["success"]), "source_file": os.path.basename(path),
            ATTRS_COLUMN: _attrs_json(attrs, path)}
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
      "codebase_version": "v3.0", "robot_type": ROBOT_TYPES.get(scene, ROBOT_TYPE),
      "total_episodes": len(files),
      "total_frames": start, "total_tasks": 1, "chunks_size": CHUNKS_SIZE,
      "data_files_size_in_mb": DATA_FILES_SIZE_IN_MB,
      "video_files_size_in_mb": VIDEO_FILES_SIZE_IN_MB, "fps": int(fps),
      "splits": {"train": f"0:{len(files)}"}, "data_path": DATA_PATH,
      "video_path": VIDEO_PATH if writers else None, "features": features,
  }
  if environment_state is not None:   # so that import_dataset restores it to its own key
    info[ENVIRONMENT_STATE_SOURCE] = environment_state
  if vector_shapes:
    info[VECTOR_SHAPES] = vector_shapes
  for name, content in (("info.json", info), ("stats.json", stats)):
    write_json(os.path.join(out, "meta", name), content, indent=2)
  return info


# ---------------------------------------------------------------- import

IMPORT_EMBODIMENT = "lerobot-import"
IMPORT_ATTRS = episode_files.REQUIRED_ATTRS + ("episode_index", "task", "success_known",
                                               "placeholders")
EXTRA = "observations/extra/"
# per-frame bookkeeping columns the episode layout does not keep (its order and fps restate them)
STRUCTURAL = ("timestamp", "frame_index", "episode_index", "index", "task_index")
# a dataset recorded elsewhere: its state is the robot's joint state
FOREIGN = {"observation.state": "observations/qpos", "action": "action"}
FOREIGN_IMAGES = ("observation.images.", "observations/images/")
TACTILE_IMAGES = "observations/tactile_image/"
PLACEHOLDER_PAD = "observations/tactile/none"   # [T, 0, 4]: no taxels
UNKNOWN_PHASE = -1
VIDEO_TOLERANCE_S = 1e-4   # LeRobotDataset's tolerance_s default
CONVERT_V21 = "python -m lerobot.datasets.v30.convert_dataset_v21_to_v30 (lerobot 0.4.4)"


class LeRobotFormatError(ValueError):
  """A LeRobot dataset directory this importer cannot read; the message names the file and
  the field."""


def _read_info(root: str) -> dict:
  path = os.path.join(root, "meta", "info.json")
  if not os.path.isfile(path):
    raise LeRobotFormatError(f"{path}: missing, so {root} is not a LeRobot dataset directory")
  info, problem = manifest.read_object(path)
  if problem:
    raise LeRobotFormatError(problem)
  version = info.get("codebase_version")
  if version != "v3.0":
    raise LeRobotFormatError(
        f"{path}: codebase_version is {version!r}; this importer reads v3.0 only (convert a "
        f"v2.1 dataset with {CONVERT_V21})")
  for key, kind in (("features", dict), ("fps", (int, float)), ("data_path", str)):
    if not isinstance(info.get(key), kind) or isinstance(info.get(key), bool):
      raise LeRobotFormatError(f"{path}: field {key!r} missing or not a {kind}, got "
                               f"{info.get(key)!r}")
  if info["fps"] <= 0:
    raise LeRobotFormatError(f"{path}: field 'fps' must be > 0, got {info['fps']}")
  for name, feature in info["features"].items():
    if not (isinstance(feature, dict) and isinstance(feature.get("dtype"), str)
            and isinstance(feature.get("shape"), list)):
      raise LeRobotFormatError(f"{path}: features[{name!r}] must have a dtype and a shape, got "
                               f"{json.dumps(feature)[:80]}")
  return info


def _parquet_files(root: str, relative: str) -> list[str]:
  directory = os.path.join(root, relative)
  files = sorted(os.path.join(directory, chunk, name)
                 for chunk in (os.listdir(directory) if os.path.isdir(directory) else [])
                 if chunk.startswith("chunk-") and os.path.isdir(os.path.join(directory, chunk))
                 for name in os.listdir(os.path.join(directory, chunk))
                 if name.startswith("file-") and name.endswith(".parquet"))
  if not files:
    raise LeRobotFormatError(f"{directory}: no chunk-*/file-*.parquet files")
  return files


def _read_episode_rows(root: str, info: dict) -> list[dict]:
  """meta/episodes rows (without their stats columns), sorted by episode_index; they must
  number 0..E-1 and say where each episode's frames are."""
  rows = []
  for path in _parquet_files(root, "meta/episodes"):
    schema = pq.read_schema(path)
    table = pq.read_table(path, columns=[c for c in schema.names if not c.startswith("stats/")])
    for column in ("episode_index", "length", "dataset_from_index", "dataset_to_index",
                   "data/chunk_index", "data/file_index"):
      if column not in table.column_names:
        raise LeRobotFormatError(f"{path}: no column {column!r} (a v3.0 episodes file has it)")
    rows += [dict(r, _file=path) for r in table.to_pylist()]
  rows.sort(key=lambda r: r["episode_index"])
  if not rows:
    raise LeRobotFormatError(f"{os.path.join(root, 'meta/episodes')}: lists no episodes")
  indices = [r["episode_index"] for r in rows]
  if indices != list(range(len(rows))):
    missing = sorted(set(range(max(indices) + 1)) - set(indices))
    repeated = sorted({i for i in indices if indices.count(i) > 1})
    raise LeRobotFormatError(
        f"{os.path.join(root, 'meta/episodes')}: episode indices must be 0..{len(rows) - 1} "
        f"without gaps; " + (f"missing {missing[:10]}" if missing else f"repeated {repeated[:10]}"))
  path = os.path.join(root, "meta", "info.json")
  frames = sum(r["length"] for r in rows)
  for field, listed, what in (("total_episodes", len(rows), "episodes"),
                              ("total_frames", frames, "frames")):
    if info.get(field) is not None and info[field] != listed:
      raise LeRobotFormatError(f"{path}: {field} is {info[field]} but meta/episodes lists "
                               f"{listed} {what}")
  for r in rows:
    if r["length"] != r["dataset_to_index"] - r["dataset_from_index"] or r["length"] < 1:
      raise LeRobotFormatError(
          f"{r['_file']}: episode {r['episode_index']}: length {r['length']} but frames "
          f"{r['dataset_from_index']}..{r['dataset_to_index']}")
  return rows


def _read_tasks(root: str) -> dict[int, str]:
  """task_index -> task. LeRobot writes a pandas frame indexed by the task string (the index
  column named "task", or pandas' default "__index_level_0__")."""
  path = os.path.join(root, "meta", "tasks.parquet")
  if not os.path.isfile(path):
    raise LeRobotFormatError(f"{path}: missing (every v3.0 dataset has its tasks there)")
  table = pq.read_table(path)
  pandas = json.loads((table.schema.metadata or {}).get(b"pandas", b"{}"))
  names = ["task"] + [c for c in pandas.get("index_columns", []) if isinstance(c, str)]
  column = next((c for c in names if c in table.column_names), None)
  if column is None or "task_index" not in table.column_names:
    raise LeRobotFormatError(f"{path}: needs a task_index column and the task strings (column "
                             f"or index 'task'); it has {table.column_names}")
  return dict(zip(table["task_index"].to_pylist(), table[column].to_pylist()))


def _ours(info: dict) -> bool:
  return info.get("robot_type") in ROBOT_TYPES.values()


def _feature_keys(info: dict) -> dict[str, str]:
  """LeRobot feature -> episode key, for every feature the import keeps. Our own export is
  inverted with the export's tables; a dataset from elsewhere maps its state, action and
  images (FOREIGN, FOREIGN_IMAGES), and every other numeric feature to EXTRA + its name."""
  keys = {}
  ours = _ours(info)
  inverse = dict(FOREIGN)
  if ours:
    inverse = {name: key for name, (key, _) in VECTORS.items()}
    inverse[AUDIO_SOURCE[1]] = AUDIO_SOURCE[0]
  if ours and ENVIRONMENT_STATE_SOURCE in info:
    inverse[ENVIRONMENT_STATE] = info[ENVIRONMENT_STATE_SOURCE]
  images = ([(to, key) for key, to in IMAGE_SOURCES.items()] if ours else [FOREIGN_IMAGES])
  images.sort(key=lambda pair: -len(pair[0]))   # observation.images.tactile_ before .images.
  for name, feature in info["features"].items():
    if name in STRUCTURAL or (ours and name == "next.success"):
      continue
    if feature["dtype"] in ("image", "video"):
      prefix = next((p for p in images if name.startswith(p[0])), None)
      keys[name] = prefix[1] + name[len(prefix[0]):] if prefix else EXTRA + name
    elif name in inverse:
      keys[name] = inverse[name]
    elif ours and name.startswith(TACTILE_SOURCE[1]):
      keys[name] = TACTILE_SOURCE[0] + name[len(TACTILE_SOURCE[1]):]
    elif ours and name == "phase":
      keys[name] = "phase"
    elif _numeric(feature["dtype"]):
      keys[name] = EXTRA + name
  return keys


def _numeric(dtype: str) -> bool:
  try:
    return np.dtype(dtype).kind in "biuf"
  except TypeError:
    return False


def _values(column: pa.ChunkedArray, shape: list[int], where: str) -> np.ndarray:
  """A list-of-lists column -> [T, *shape] (shape [1]: [T])."""
  array = column.combine_chunks()
  if array.null_count:
    raise LeRobotFormatError(f"{where}: {array.null_count} null values")
  n = len(array)
  while pa.types.is_list(array.type) or pa.types.is_large_list(array.type) or (
      pa.types.is_fixed_size_list(array.type)):
    array = array.flatten()
  values = array.to_numpy(zero_copy_only=False)
  try:
    return values.reshape([n] if shape == [1] else [n] + list(shape))
  except ValueError:
    raise LeRobotFormatError(f"{where}: {values.size} values in {n} frames do not fit the "
                             f"feature's shape {shape}") from None


def _image_frames(column: pa.ChunkedArray, root: str, where: str) -> np.ndarray:
  """PNG (or other PIL-readable) image cells {bytes, path} -> [T, H, W, 3] uint8."""
  from PIL import Image
  frames = []
  for cell in column.to_pylist():
    if cell is None or (cell.get("bytes") is None and cell.get("path") is None):
      raise LeRobotFormatError(f"{where}: an empty image cell")
    source = (io.BytesIO(cell["bytes"]) if cell.get("bytes") is not None
              else os.path.join(root, cell["path"]))
    with Image.open(source) as image:
      frames.append(np.asarray(image.convert("RGB")))
  return np.stack(frames)


def _video_frames(path: str, timestamps: np.ndarray, where: str) -> np.ndarray:
  """The frames of the mp4 at `path` shown at `timestamps` [T] (s, ascending): [T, H, W, 3]
  uint8, each the decoded frame within VIDEO_TOLERANCE_S, as LeRobot's decoder picks it."""
  import av
  decoded_t, decoded = [], []
  with av.open(path) as container:
    stream = container.streams.video[0]
    container.seek(int(timestamps[0] / stream.time_base), stream=stream, backward=True,
                   any_frame=False)
    for frame in container.decode(stream):
      t = float(frame.pts * frame.time_base)
      if t > timestamps[-1] + VIDEO_TOLERANCE_S:
        break
      if t >= timestamps[0] - VIDEO_TOLERANCE_S:
        decoded_t.append(t)
        decoded.append(frame.to_ndarray(format="rgb24"))
  if not decoded:
    raise LeRobotFormatError(f"{where}: {path} has no frames at {timestamps[0]:.4f} s to "
                             f"{timestamps[-1]:.4f} s")
  decoded_t = np.asarray(decoded_t)
  nearest = np.abs(decoded_t[None] - timestamps[:, None]).argmin(axis=1)
  off = np.abs(decoded_t[nearest] - timestamps)
  if off.max() > VIDEO_TOLERANCE_S:
    i = int(off.argmax())
    raise LeRobotFormatError(f"{where}: {path} has no frame at {timestamps[i]:.4f} s (nearest "
                             f"{decoded_t[nearest[i]]:.4f} s, tolerance {VIDEO_TOLERANCE_S} s)")
  return np.stack([decoded[i] for i in nearest])


def _pyav_installed() -> bool:
  try:
    import av  # noqa: F401
  except ImportError:
    return False
  return True


def _prepare_out(out: str, overwrite: bool) -> None:
  """Refuse a non-empty `out` unless `overwrite`; then remove its dataset files, manifest
  first (so that a half-replaced dataset is incomplete, never a mix that passes)."""
  if os.path.exists(out) and not os.path.isdir(out):
    raise LeRobotFormatError(f"{out}: exists and is not a directory")
  entries = [] if not os.path.isdir(out) else sorted(
      e for e in os.listdir(out) if not e.endswith(manifest.TEMPORARY_SUFFIX))
  if entries and not overwrite:
    raise LeRobotFormatError(f"{out}: not empty ({len(entries)} entries); pass --overwrite "
                             "(overwrite=True) to replace the dataset in it")
  ours = {manifest.MANIFEST, manifest.INDEX, manifest.PLAN, "summary.json", "summary.png"}
  foreign = [e for e in entries if e not in ours and not e.endswith(".hdf5")]
  if foreign:
    raise LeRobotFormatError(f"{out}: holds {foreign[:5]}, which are not a dataset's files; "
                             "choose another output directory")
  for name in sorted(entries, key=lambda e: e != manifest.MANIFEST) + [
      os.path.basename(p) for p in manifest.temporary_files(out)]:
    os.remove(os.path.join(out, name))
  os.makedirs(out, exist_ok=True)


def import_dataset(lerobot_dir: str, out_dir: str, *, overwrite: bool = False) -> dict:
  """Read the LeRobot v3.0 dataset in `lerobot_dir` into episode files in `out_dir` (the
  episode layout, metadata.json and, last, manifest.json); returns the summary (also
  written to summary.json): which feature went to which key, what was kept under
  /observations/extra, which required keys are placeholders, and whether success is known.

  Our own export (robot_type in ROBOT_TYPES) maps back to its original keys by the export's
  tables. A dataset from elsewhere: observation.state -> /observations/qpos, action ->
  /action, observation.images.<cam> -> /observations/images/<cam> [T, H, W, 3] uint8, every
  other numeric feature -> /observations/extra/<feature name> (string features are dropped,
  and listed). Keys the episode layout requires and the dataset lacks are placeholders,
  listed in the `placeholders` attribute: zeros of the layout's width (/observations/qpos
  [T, 0]), /phase -1 and a pad /observations/tactile/none with no taxels [T, 0, 4].
  Attributes: those of our export's episode file, restored from meta/episodes' ATTRS_COLUMN
  (so retarget.load_robot_rate reads the import as it reads the original), plus `task`,
  `success_known` True and `placeholders`; where that column is absent (a dataset from
  elsewhere, or an export lerobot's delete_episodes rewrote): fps from info.json, `task`
  (the episode's first task), episode_index, success from meta/episodes' `success` column
  or any `next.success` frame, else False with `success_known` False, embodiment
  IMPORT_EMBODIMENT, scene the robot_type, seed 0 (LeRobot records none). The manifest
  requires IMPORT_ATTRS and every attribute all episodes have (hole_pos and tactile_fps for
  a dataset of mjx_tactile.demos), and declares every key's per-frame shape, so an action
  of another width than 6 validates; episodes.read_episode, which checks the fixed layout,
  refuses it. Bad input raises LeRobotFormatError naming the file and field, before
  `out_dir` is touched."""
  info = _read_info(lerobot_dir)
  rows = _read_episode_rows(lerobot_dir, info)
  tasks = _read_tasks(lerobot_dir)
  features = info["features"]
  keys = _feature_keys(info)
  dropped = sorted(n for n in features if n not in keys and n not in STRUCTURAL
                   and not (_ours(info) and n == "next.success"))
  videos = [n for n in keys if features[n]["dtype"] == "video"]
  if videos and not _pyav_installed():
    raise LeRobotFormatError(
        f"{lerobot_dir}: feature {videos[0]!r} is an mp4 video feature and decoding it needs "
        "PyAV, which is not installed: pip install 'mjx-tactile[video]' (or pip install av)")
  data_files = {}
  for r in rows:
    path = os.path.join(lerobot_dir, info["data_path"].format(
        chunk_index=r["data/chunk_index"], file_index=r["data/file_index"]))
    if not os.path.isfile(path):
      raise LeRobotFormatError(f"{path}: missing data file (meta/episodes places episode "
                               f"{r['episode_index']}'s frames in it)")
    data_files[r["episode_index"]] = path
    if _ours(info):
      _recorded_attrs(r)   # a bad attributes cell is refused before OUT is touched
    for name in videos:
      if not isinstance(info.get("video_path"), str) or f"videos/{name}/chunk_index" not in r:
        raise LeRobotFormatError(f"{r['_file']}: video feature {name!r} needs info.json's "
                                 f"video_path and columns videos/{name}/*")
      video = os.path.join(lerobot_dir, info["video_path"].format(
          video_key=name, chunk_index=r[f"videos/{name}/chunk_index"],
          file_index=r[f"videos/{name}/file_index"]))
      if not os.path.isfile(video):
        raise LeRobotFormatError(f"{video}: missing video file of feature {name!r} (episode "
                                 f"{r['episode_index']})")
  _prepare_out(out_dir, overwrite)
  command = (f"python -m mjx_tactile.datasets.lerobot import {lerobot_dir} {out_dir} "
             "--overwrite")
  manifest.write_plan(out_dir, {"remedy": f"re-import it with: {command}",
                                "source": os.path.abspath(lerobot_dir)})
  files, shapes, placeholders, success_known, attr_keys = [], None, set(), [], []
  table, table_path = None, None
  for r in rows:
    e = r["episode_index"]
    if data_files[e] != table_path:
      table_path, table = data_files[e], pq.read_table(data_files[e])
    episode, attrs, missing = _import_episode(lerobot_dir, info, keys, tasks, r, table,
                                              table_path)
    placeholders |= set(missing)
    success_known.append(attrs["success_known"])
    attr_keys.append(list(attrs))
    step_shapes = {k: list(np.shape(v)[1:]) for k, v in _flat(episode).items()}
    if shapes is None:
      shapes = step_shapes
    elif step_shapes != shapes:
      raise LeRobotFormatError(f"{table_path}: episode {e}'s per-frame shapes {step_shapes} "
                               f"differ from episode 0's {shapes}")
    path = os.path.join(out_dir, f"episode_{e:05d}.hdf5")
    episode_files.write_episode(path, episode, attrs)
    files.append(path)
  layouts = {k[len(TACTILE_SOURCE[0]):]: {"taxels": shape[0]} for k, shape in shapes.items()
             if k.startswith(TACTILE_SOURCE[0]) and k != PLACEHOLDER_PAD}
  episode_files.write_index(out_dir, layouts)
  summary = {
      "source": os.path.abspath(lerobot_dir), "out": os.path.abspath(out_dir),
      "origin": "mjx_tactile export" if _ours(info) else "foreign",
      "robot_type": info.get("robot_type"), "fps": info["fps"], "episodes": len(rows),
      "frames": int(sum(r["length"] for r in rows)),
      "mapped": {n: "/" + k for n, k in keys.items() if not k.startswith(EXTRA)},
      "extra": {n: "/" + k for n, k in keys.items() if k.startswith(EXTRA)},
      "dropped": dropped, "placeholders": ["/" + k for k in sorted(placeholders)],
      "success_known": all(success_known),
      "attributes_restored": sum(map(_has_attrs, rows)) if _ours(info) else 0,
  }
  write_json(os.path.join(out_dir, "summary.json"), summary, indent=2)
  # every attribute all episodes have is required, as mjx_tactile.demos requires hole_pos...
  common = [k for k in attr_keys[0] if all(k in keys_ for keys_ in attr_keys)]
  required = IMPORT_ATTRS + tuple(k for k in common if k not in IMPORT_ATTRS)
  manifest.write_manifest(out_dir, files, shapes, required, command)
  return summary


def _flat(episode: dict) -> dict[str, np.ndarray]:
  out = {}
  for key, value in episode.items():
    if isinstance(value, dict):
      out |= {f"{key}/{sub}": v for sub, v in value.items()}
    else:
      out[key] = value
  return out


def _import_episode(root: str, info: dict, keys: dict[str, str], tasks: dict[int, str],
                    row: dict, table: pa.Table, table_path: str) -> tuple[dict, dict, list]:
  """(arrays by key, attrs, placeholder keys) of one episode."""
  e, features = row["episode_index"], info["features"]
  frames = table.filter(pc.equal(table["episode_index"], e))
  if "frame_index" in frames.column_names:
    frames = frames.sort_by("frame_index")
  t = frames.num_rows
  if t != row["length"]:
    raise LeRobotFormatError(f"{table_path}: episode {e} has {t} frames, {row['_file']} says "
                             f"{row['length']}")
  fps = float(info["fps"])
  timestamps = (np.asarray(frames["timestamp"].to_numpy(), np.float64)
                if "timestamp" in frames.column_names else np.arange(t) / fps)
  arrays = {}
  for name, key in keys.items():
    where = f"{table_path}: episode {e}: feature {name!r}"
    feature = features[name]
    if feature["dtype"] == "video":
      video = os.path.join(root, info["video_path"].format(
          video_key=name, chunk_index=row[f"videos/{name}/chunk_index"],
          file_index=row[f"videos/{name}/file_index"]))
      values = _video_frames(video, row[f"videos/{name}/from_timestamp"] + timestamps, where)
    elif name not in frames.column_names:
      raise LeRobotFormatError(f"{where}: info.json declares it but the data file has no "
                               "such column")
    elif feature["dtype"] == "image":
      values = _image_frames(frames[name], root, where)
    else:
      values = _values(frames[name], feature["shape"], where)
    if key.startswith(TACTILE_IMAGES):   # exported as one channel repeated: [T, H, W]
      values = np.round(values.astype(np.float32).mean(-1)).astype(np.uint8)
    elif key.startswith(TACTILE_SOURCE[0]):
      values = values.reshape(t, -1, len(episode_files.TACTILE_CHANNELS))
    elif key == AUDIO_SOURCE[0] and _ours(info):
      values = values.reshape(t, -1, AUDIO_MELS)
    elif key == "phase":
      values = values.astype(np.int32)
    elif _ours(info) and key in info.get(VECTOR_SHAPES, {}):
      values = values.reshape(t, *info[VECTOR_SHAPES][key])
    arrays[key] = values
  placeholders = []
  for key in episode_files.REQUIRED:
    if key not in arrays:
      width = [w for w in episode_files.LAYOUT[key] if w is not ...]
      arrays[key] = (np.full(t, UNKNOWN_PHASE, np.int32) if key == "phase" else
                     np.zeros((t, *(0 if w is None else w for w in width)), np.float32))
      placeholders.append(key)
  if not any(k.startswith(TACTILE_SOURCE[0]) for k in arrays):
    arrays[PLACEHOLDER_PAD] = np.zeros((t, 0, len(episode_files.TACTILE_CHANNELS)), np.float32)
    placeholders.append(PLACEHOLDER_PAD)
  episode = {}
  for key, value in arrays.items():   # pads and images as the writer's {name: array} groups
    group = next((g for g in (TACTILE_SOURCE[0], *IMAGE_SOURCES) if key.startswith(g)), None)
    if group:
      episode.setdefault(group.rstrip("/"), {})[key[len(group):]] = value
    else:
      episode[key] = value
  names = row.get("tasks") or [tasks.get(i) for i in
                               dict.fromkeys(frames["task_index"].to_pylist())]
  if not names or names[0] is None:
    raise LeRobotFormatError(f"{table_path}: episode {e}: its task index is not in "
                             f"{os.path.join(root, 'meta/tasks.parquet')}")
  success = row.get("success")
  if success is None and "next.success" in features and "next.success" in frames.column_names:
    success = bool(np.any(frames["next.success"].to_numpy(zero_copy_only=False)))
  imported = {"task": str(names[0]), "success_known": success is not None,
              "placeholders": placeholders}
  recorded = _recorded_attrs(row) if _ours(info) else None
  if recorded is not None:   # our export: the episode file's own attributes
    return episode, {"episode_index": int(e), **recorded, **imported,
                     "success_known": True}, placeholders
  attrs = {"scene": info.get("robot_type") or "lerobot", "embodiment": IMPORT_EMBODIMENT,
           "seed": 0, "success": bool(success), "fps": fps, "episode_index": int(e),
           **imported,
           "config": {"source": os.path.abspath(root), "codebase_version": "v3.0",
                      "robot_type": info.get("robot_type"), "tasks": list(names),
                      "features": {n: k for n, k in keys.items()}}}
  return episode, attrs, placeholders


def _has_attrs(row: dict) -> bool:
  """Whether the row has an ATTRS_COLUMN cell (pandas, which aggregate_datasets writes
  with, can leave NaN where a concatenated source had no such column)."""
  text = row.get(ATTRS_COLUMN)
  return text is not None and not (isinstance(text, float) and np.isnan(text))


def _recorded_attrs(row: dict) -> dict | None:
  """The attributes our export stored in the episode's ATTRS_COLUMN, or None where the row
  has none (an export from before the column, or one edited by lerobot's delete_episodes)."""
  if not _has_attrs(row):
    return None
  text = row[ATTRS_COLUMN]
  where = f"{row['_file']}: episode {row['episode_index']}: column {ATTRS_COLUMN!r}"
  try:
    attrs = json.loads(text)
  except (TypeError, ValueError) as e:
    raise LeRobotFormatError(f"{where}: not a JSON object ({e})") from None
  if not isinstance(attrs, dict):
    raise LeRobotFormatError(f"{where}: not a JSON object, got {str(text)[:40]!r}")
  problems = [f"{k!r} {why}" for k in episode_files.REQUIRED_ATTRS + ("hole_pos", "tactile_fps")
              if k in attrs and (why := episode_files._attr_problem(
                  k, json.dumps(attrs[k]) if k == "config" else attrs[k]))]
  missing = [k for k in episode_files.REQUIRED_ATTRS if k not in attrs]
  if problems or missing:
    raise LeRobotFormatError(f"{where}: " + "; ".join(
        problems + ([f"missing {missing}"] if missing else [])))
  return attrs


# ---------------------------------------------------------------- command line

def main(argv=None) -> int:
  parser = argparse.ArgumentParser(prog="python -m mjx_tactile.datasets.lerobot",
                                   description=__doc__.split("\n\n")[0])
  commands = parser.add_subparsers(dest="command", required=True)
  export_parser = commands.add_parser("export", help="episode files -> LeRobot v3.0")
  export_parser.add_argument("src", help="complete dataset directory (episode files)")
  export_parser.add_argument("out", help="LeRobot dataset directory to write")
  export_parser.add_argument("--video", action=argparse.BooleanOptionalAction, default=None,
                             help="images as mp4 (--video) or PNG (--no-video); default: mp4 "
                                  "when PyAV can encode it")
  export_parser.add_argument("--environment-state", metavar="KEY",
                             help="episode key exported as observation.environment_state, "
                                  "e.g. observations/tactile/left")
  import_parser = commands.add_parser("import", help="LeRobot v3.0 -> episode files")
  import_parser.add_argument("src", help="LeRobot v3.0 dataset directory")
  import_parser.add_argument("out", help="dataset directory to write (empty, or --overwrite)")
  import_parser.add_argument("--overwrite", action="store_true",
                             help="replace the dataset in OUT")
  args = parser.parse_args(argv)
  try:
    if args.command == "export":
      info = export(args.src, args.out, video=args.video,
                    environment_state=args.environment_state)
      print(f"LeRobot v3.0 export of {info['total_episodes']} episodes written to {args.out}")
    else:
      print(json.dumps(import_dataset(args.src, args.out, overwrite=args.overwrite), indent=2))
  except (ValueError, OSError, RuntimeError) as e:
    print(f"error: {e}", file=sys.stderr)
    return 1
  return 0


if __name__ == "__main__":
  sys.exit(main())
