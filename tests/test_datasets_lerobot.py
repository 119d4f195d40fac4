"""The LeRobot v3.0 export against what lerobot 0.4.4 reads, without torch or lerobot.

The schema below is written down from lerobot 0.4.4's source: LeRobotDatasetMetadata.
load_metadata and LeRobotDataset.__getitem__ (lerobot_dataset.py), load_info, load_tasks,
load_episodes and get_hf_features_from_features (utils.py), compute_episode_stats and
aggregate_stats (compute_stats.py), aggregate_datasets (aggregate.py) and delete_episodes
(dataset_tools.py). Where lerobot is installed, the last test trains its ACT for 2 steps.
"""

import io
import json
import os
import shutil
import subprocess

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from PIL import Image

from mjx_tactile.datasets import episodes as ep
from mjx_tactile.datasets import lerobot, manifest

ATTRS = {"scene": "PegInsertion", "config": {"env": "PegInsertion"}, "embodiment": "robot",
         "seed": 3, "success": True, "fps": 20.0}
LENGTHS = (7, 12)
STATS = ("min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99")
# lerobot.datasets.utils.DEFAULT_FEATURES
DEFAULT_FEATURES = {"timestamp": "float32", "frame_index": "int64", "episode_index": "int64",
                    "index": "int64", "task_index": "int64"}
INFO_KEYS = ("codebase_version", "robot_type", "total_episodes", "total_frames", "total_tasks",
             "chunks_size", "data_files_size_in_mb", "video_files_size_in_mb", "fps", "splits",
             "data_path", "video_path", "features")
EPISODE_COLUMNS = {"episode_index": pa.int64(), "tasks": pa.list_(pa.string()),
                   "length": pa.int64(), "data/chunk_index": pa.int64(),
                   "data/file_index": pa.int64(), "dataset_from_index": pa.int64(),
                   "dataset_to_index": pa.int64(), "meta/episodes/chunk_index": pa.int64(),
                   "meta/episodes/file_index": pa.int64()}
VIDEO_COLUMNS = {"chunk_index": pa.int64(), "file_index": pa.int64(),
                 "from_timestamp": pa.float64(), "to_timestamp": pa.float64()}
IMAGE_TYPE = pa.struct([("bytes", pa.binary()), ("path", pa.string())])   # datasets.Image
CAMERA, PAD = "observation.images.top", "observation.images.tactile_left"


def _camera(t: int, phase: int) -> np.ndarray:
  """Smooth colour gradients that move frame to frame: [t, 32, 48, 3] uint8."""
  y, x = np.mgrid[0:32, 0:48]
  frames = [np.stack([20 + x + 2 * y + 6 * i + 20 * c + phase for c in range(3)], -1)
            for i in range(t)]
  return np.asarray(frames, np.uint8)


def _episode(t: int, rng: np.random.Generator, index: int) -> dict:
  return {
      "observations/qpos": rng.normal(size=(t, 12)),
      "observations/ee_pose": rng.normal(size=(t, 7)),
      "observations/gripper_pose": rng.normal(size=(t, 7)),
      "observations/ft": rng.normal(size=(t, 6)),
      "observations/tactile": {"left": rng.normal(size=(t, 9, 4)),
                               "right": rng.normal(size=(t, 9, 4))},
      "observations/tactile_image": {"left": rng.integers(0, 256, (t, 6, 8), dtype=np.uint8)},
      "observations/images": {"top": _camera(t, 10 * index)},
      "action": rng.uniform(-1, 1, (t, 6)),
      "phase": rng.integers(0, 4, t).astype(np.int32),
  }


def _dataset(directory, seed: int = 0) -> list[dict]:
  rng = np.random.default_rng(seed)
  episodes = [_episode(t, rng, i) for i, t in enumerate(LENGTHS)]
  for i, e in enumerate(episodes):
    ep.write_episode(os.path.join(directory, f"episode_{i:05d}.hdf5"), e,
                     dict(ATTRS, success=bool(i)))
  manifest.write_manifest(str(directory))
  return episodes


@pytest.fixture(scope="module")
def png_export(tmp_path_factory):
  root = tmp_path_factory.mktemp("png")
  episodes = _dataset(root / "src")
  info = lerobot.export(str(root / "src"), str(root / "out"), video=False)
  return episodes, info, root / "out"


def _read(out, relative) -> pa.Table:
  return pq.read_table(os.path.join(out, relative))


def _stats_json(out) -> dict:
  with open(os.path.join(out, "meta/stats.json")) as f:
    return json.load(f)


def _expected_value(episode: dict, name: str) -> np.ndarray:
  key = {"observation.state": "observations/ee_pose", "action": "action",
         "observation.ft": "observations/ft", "observation.qpos": "observations/qpos",
         "observation.gripper_pose": "observations/gripper_pose"}.get(name)
  if name.startswith("observation.tactile."):
    pad = episode["observations/tactile"][name.rsplit(".", 1)[1]]
    return pad.reshape(len(pad), -1)
  return episode[key]


def _rgb(episode: dict, name: str) -> np.ndarray:
  if name == CAMERA:
    return episode["observations/images"]["top"]
  return np.repeat(episode["observations/tactile_image"]["left"][..., None], 3, -1)


def test_files_and_columns_lerobot_reads(png_export):
  _, info, out = png_export
  assert all(k in info for k in INFO_KEYS) and info["codebase_version"] == "v3.0"
  assert info["fps"] == 20 and isinstance(info["fps"], int)
  assert info["total_frames"] == sum(LENGTHS) and info["total_episodes"] == len(LENGTHS)
  assert info["video_path"] is None and info["splits"] == {"train": "0:2"}
  features = info["features"]
  for name, dtype in DEFAULT_FEATURES.items():
    assert features[name] == {"dtype": dtype, "shape": [1], "names": None}
  # ACT needs observation.state and an image (or observation.environment_state)
  assert features["observation.state"]["shape"] == [7] and features["action"]["shape"] == [6]
  for name, shape in ((CAMERA, [32, 48, 3]), (PAD, [6, 8, 3])):
    assert features[name] == {"dtype": "image", "shape": shape, "names": lerobot.IMAGE_NAMES}
  assert all("/" not in name for name in features)   # _validate_feature_names

  data = _read(out, info["data_path"].format(chunk_index=0, file_index=0))
  assert set(data.column_names) == set(features)   # delete_episodes writes exactly these
  for name, feature in features.items():
    column = data.schema.field(name).type
    if feature["dtype"] == "image":
      assert column == IMAGE_TYPE, name
    elif feature["shape"] == [1]:
      assert column == pa.from_numpy_dtype(np.dtype(feature["dtype"])), name
    else:
      assert column == pa.list_(pa.float32(), feature["shape"][0]), name
  hf = json.loads(data.schema.metadata[b"huggingface"])["info"]["features"]
  assert hf[CAMERA] == {"_type": "Image"} and hf["timestamp"]["_type"] == "Value"
  assert hf["observation.state"] == {"feature": {"dtype": "float32", "_type": "Value"},
                                     "length": 7, "_type": "List"}

  episodes = _read(out, lerobot.EPISODES_PATH)
  for name, kind in EPISODE_COLUMNS.items():
    assert episodes.schema.field(name).type == kind, name
  for name, feature in features.items():
    for stat in STATS:
      kind = episodes.schema.field(f"stats/{name}/{stat}").type
      depth = 3 if feature["dtype"] == "image" and stat != "count" else 1
      for _ in range(depth):
        assert pa.types.is_list(kind), (name, stat)
        kind = kind.value_type
      assert kind == (pa.int64() if stat == "count" else pa.float64()), (name, stat)
  rows = episodes.to_pylist()
  assert [(r["dataset_from_index"], r["dataset_to_index"]) for r in rows] == [(0, 7), (7, 19)]
  assert [r["length"] for r in rows] == list(LENGTHS) and rows[1]["tasks"] == [lerobot.TASK]
  assert all(r["meta/episodes/chunk_index"] == r["meta/episodes/file_index"] == 0 for r in rows)
  assert episodes.schema.field(lerobot.ATTRS_COLUMN).type == pa.string()
  assert [json.loads(r[lerobot.ATTRS_COLUMN]) for r in rows] == [
      dict(ATTRS, success=bool(i)) for i in range(len(LENGTHS))]

  stats = _stats_json(out)
  assert set(stats) == set(features)
  for name, feature in features.items():
    assert set(stats[name]) == set(STATS)
    assert np.shape(stats[name]["count"]) == (1,)
    want = (3, 1, 1) if feature["dtype"] == "image" else tuple(feature["shape"])
    assert all(np.shape(stats[name][s]) == want for s in STATS if s != "count"), name


def test_values_equal_the_episode_files(png_export):
  episodes, _, out = png_export
  data = _read(out, lerobot.DATA_PATH.format(chunk_index=0, file_index=0)).to_pydict()
  assert data["episode_index"] == [0] * 7 + [1] * 12 and data["index"] == list(range(19))
  assert data["frame_index"][7:10] == [0, 1, 2] and data["task_index"] == [0] * 19
  np.testing.assert_allclose(data["timestamp"][7:9], [0.0, 1 / 20], rtol=1e-6)
  assert data["next.success"][-1] and not data["next.success"][6]   # episode 0 failed
  for name in ("observation.state", "observation.gripper_pose", "observation.ft",
               "observation.qpos", "action", "observation.tactile.left",
               "observation.tactile.right"):
    got = np.array(data[name])
    want = np.concatenate([_expected_value(e, name) for e in episodes]).astype(np.float32)
    np.testing.assert_array_equal(got, want, err_msg=name)
  np.testing.assert_array_equal(data["phase"], np.concatenate([e["phase"] for e in episodes]))
  for name in (CAMERA, PAD):   # PNG: the very pixels
    decoded = np.stack([np.asarray(Image.open(io.BytesIO(c["bytes"])).convert("RGB"))
                        for c in data[name]])
    np.testing.assert_array_equal(decoded, np.concatenate([_rgb(e, name) for e in episodes]))


def _numpy_stats(x: np.ndarray) -> dict:
  """Plain NumPy stats of x [N, D]; the quantiles exact (inverted CDF: LeRobot's histogram
  lands in the bin of the ceil(q N)-th smallest value)."""
  out = {"min": x.min(0), "max": x.max(0), "mean": x.mean(0), "std": x.std(0),
         "count": np.array([len(x)])}
  for key, q in lerobot.QUANTILES.items():
    out[key] = np.quantile(x, q, axis=0, method="inverted_cdf")
  return out


def _aggregate(per_episode: list[dict]) -> dict:
  n = np.array([s["count"][0] for s in per_episode], float)[:, None]
  mean = sum(s["mean"] * k for s, k in zip(per_episode, n)) / n.sum()
  var = sum((s["std"] ** 2 + (s["mean"] - mean) ** 2) * k for s, k in zip(per_episode, n)) / n.sum()
  out = {"mean": mean, "std": np.sqrt(var), "count": [int(n.sum())],
         "min": np.min([s["min"] for s in per_episode], 0),
         "max": np.max([s["max"] for s in per_episode], 0)}
  for key in lerobot.QUANTILES:
    out[key] = sum(s[key] * k for s, k in zip(per_episode, n)) / n.sum()
  return out


def _check(got: dict, per_episode: list[dict], bin_width: np.ndarray, name: str) -> None:
  want = _aggregate(per_episode)
  assert got["count"] == want["count"], name
  for key in ("min", "max", "mean", "std"):
    np.testing.assert_allclose(np.ravel(got[key]), want[key], rtol=1e-5, atol=1e-7,
                               err_msg=f"{name} {key}")
  for key in lerobot.QUANTILES:
    assert np.all(np.abs(np.ravel(got[key]) - want[key]) <= bin_width + 1e-9), (name, key)


def test_stats_equal_numpy_with_quantiles(png_export):
  episodes, info, out = png_export
  stats = _stats_json(out)
  rows = _read(out, lerobot.EPISODES_PATH).to_pylist()
  for name in ("observation.state", "action", "observation.tactile.left", "observation.ft"):
    xs = [_expected_value(e, name).astype(np.float32).astype(np.float64) for e in episodes]
    per_episode = [_numpy_stats(x) for x in xs]
    width = max((x.max(0) - x.min(0)).max() for x in xs) / lerobot.QUANTILE_BINS
    _check(stats[name], per_episode, width, name)
    for row, x in zip(rows, per_episode):   # the per-episode columns
      np.testing.assert_allclose(row[f"stats/{name}/mean"], x["mean"], rtol=1e-5, atol=1e-7)
      assert row[f"stats/{name}/count"] == [x["count"][0]]
  frame_index = [_numpy_stats(np.arange(t, dtype=float)[:, None]) for t in LENGTHS]
  _check(stats["frame_index"], frame_index, max(LENGTHS) / lerobot.QUANTILE_BINS, "frame_index")
  for name in (CAMERA, PAD):   # per channel over the sampled frames (all, when T < 100), / 255
    per_episode = [_numpy_stats(_rgb(e, name).reshape(-1, 3) / 255.0) for e in episodes]
    for s, t in zip(per_episode, LENGTHS):
      s["count"] = np.array([t])
    _check(stats[name], per_episode, 1.0 / lerobot.QUANTILE_BINS, name)


def test_sampled_frames_as_lerobot():
  assert list(lerobot.sampled_frames(5)) == [0, 1, 2, 3, 4]
  assert len(lerobot.sampled_frames(1000)) == 177 and len(lerobot.sampled_frames(5000)) == 594
  assert lerobot.sampled_frames(1000)[[0, -1]].tolist() == [0, 999]


def test_short_episode_stats_have_quantiles_at_the_mean():
  s = lerobot.feature_stats(np.array([[2.0, -1.0]]))
  assert all(np.array_equal(s[q], [2.0, -1.0]) for q in lerobot.QUANTILES)
  assert s["count"].tolist() == [1] and np.array_equal(s["std"], [0.0, 0.0])


def test_tasks_parquet_round_trips_as_a_task_indexed_frame(png_export):
  _, _, out = png_export
  table = _read(out, "meta/tasks.parquet")
  assert table.to_pydict() == {"task_index": [0], "task": [lerobot.TASK]}
  pandas = json.loads(table.schema.metadata[b"pandas"])
  assert pandas["index_columns"] == ["task"]   # pd.read_parquet: indexed by the task string
  assert [c["name"] for c in pandas["columns"]] == table.column_names


def test_environment_state_option(tmp_path):
  episodes = _dataset(tmp_path / "src")
  info = lerobot.export(str(tmp_path / "src"), str(tmp_path / "out"), video=False,
                        environment_state="observations/tactile/left")
  assert info["features"][lerobot.ENVIRONMENT_STATE]["shape"] == [36]
  assert "observation.tactile.left" not in info["features"]
  data = _read(tmp_path / "out", lerobot.DATA_PATH.format(chunk_index=0, file_index=0))
  np.testing.assert_array_equal(
      np.array(data[lerobot.ENVIRONMENT_STATE].to_pylist()),
      np.concatenate([e["observations/tactile"]["left"].reshape(len(e["action"]), -1)
                      for e in episodes]).astype(np.float32))
  with pytest.raises(ep.EpisodeError, match="no key /observations/nope for environment_state"):
    lerobot.export(str(tmp_path / "src"), str(tmp_path / "out2"), video=False,
                   environment_state="observations/nope")


def test_incomplete_dataset_is_refused(tmp_path):
  _dataset(tmp_path / "src")
  os.remove(tmp_path / "src" / manifest.MANIFEST)
  with pytest.raises(manifest.DatasetError, match="not a complete dataset"):
    lerobot.export(str(tmp_path / "src"), str(tmp_path / "out"), video=False)


def test_without_a_codec_images_are_png_and_the_warning_says_why(tmp_path, monkeypatch):
  _dataset(tmp_path / "src")
  monkeypatch.setattr(lerobot, "video_codec_problem", lambda: "PyAV is not installed (test)")
  with pytest.warns(UserWarning, match="PNG image features, not mp4 video: PyAV is not"):
    info = lerobot.export(str(tmp_path / "src"), str(tmp_path / "out"))
  assert info["features"][CAMERA]["dtype"] == "image"
  with pytest.raises(RuntimeError, match="cannot write mp4 video features: PyAV"):
    lerobot.export(str(tmp_path / "src"), str(tmp_path / "out2"), video=True)


@pytest.mark.skipif(lerobot.video_codec_problem() is not None,
                    reason=f"mp4 export not testable here: {lerobot.video_codec_problem()}")
def test_video_features_decode_to_the_frames(tmp_path):
  import av
  episodes = _dataset(tmp_path / "src")
  info = lerobot.export(str(tmp_path / "src"), str(tmp_path / "out"), video=True)
  out = tmp_path / "out"
  assert info["video_path"] == lerobot.VIDEO_PATH
  # the 6 x 8 pad is under MIN_VIDEO_SIDE: it stays a PNG image feature beside the video
  assert info["features"][PAD]["dtype"] == "image"
  data = _read(out, lerobot.DATA_PATH.format(chunk_index=0, file_index=0))
  assert CAMERA not in data.column_names and data.schema.field(PAD).type == IMAGE_TYPE
  assert set(data.column_names) == {n for n, f in info["features"].items() if f["dtype"] != "video"}
  episodes_table = _read(out, lerobot.EPISODES_PATH)
  rows = episodes_table.to_pylist()
  feature = info["features"][CAMERA]
  assert feature["dtype"] == "video" and feature["shape"] == [32, 48, 3]
  assert feature["info"] == {"video.height": 32, "video.width": 48, "video.codec": "av1",
                             "video.pix_fmt": "yuv420p", "video.is_depth_map": False,
                             "video.fps": 20, "video.channels": 3, "has_audio": False}
  for column, kind in VIDEO_COLUMNS.items():
    assert episodes_table.schema.field(f"videos/{CAMERA}/{column}").type == kind
  assert [(r[f"videos/{CAMERA}/from_timestamp"], r[f"videos/{CAMERA}/to_timestamp"])
          for r in rows] == [(0.0, 7 / 20), (7 / 20, 19 / 20)]
  assert not any(name.startswith(f"videos/{PAD}/") for name in episodes_table.column_names)
  path = out / info["video_path"].format(video_key=CAMERA, chunk_index=0, file_index=0)
  with av.open(str(path)) as container:
    frames = [(float(f.pts * f.time_base), f.to_ndarray(format="rgb24"))
              for f in container.decode(video=0)]
  np.testing.assert_allclose([t for t, _ in frames], np.arange(19) / 20, atol=1e-4)
  decoded = np.stack([f for _, f in frames]).astype(float)
  original = np.concatenate([_rgb(e, CAMERA) for e in episodes]).astype(float)
  # AV1 at crf 30 in yuv420p is lossy: a few levels on these smooth frames; each decoded
  # frame must still be nearest to its own original
  assert np.abs(decoded - original).mean() < 4
  distance = np.abs(decoded[:, None] - original[None]).mean(axis=(2, 3, 4))
  np.testing.assert_array_equal(distance.argmin(axis=1), np.arange(19))


def _lerobot_missing() -> str | None:
  if shutil.which("lerobot-train") is None:
    return "lerobot is not installed (its lerobot-train is not on PATH)"
  return None


@pytest.mark.skipif(_lerobot_missing() is not None, reason=str(_lerobot_missing()))
def test_lerobot_trains_act_on_the_export(tmp_path):
  _dataset(tmp_path / "src")
  lerobot.export(str(tmp_path / "src"), str(tmp_path / "out"))
  command = ["lerobot-train", "--policy.type=act", "--policy.device=cpu",
             "--policy.push_to_hub=false", "--policy.pretrained_backbone_weights=null",
             "--dataset.repo_id=local/mjx_tactile", f"--dataset.root={tmp_path / 'out'}",
             "--dataset.video_backend=pyav", "--steps=2", "--batch_size=2", "--num_workers=0",
             "--save_checkpoint=false", "--wandb.enable=false", f"--output_dir={tmp_path / 'run'}"]
  result = subprocess.run(command, capture_output=True, text=True, timeout=600,
                          env=dict(os.environ, HF_HUB_OFFLINE="1", HF_DATASETS_OFFLINE="1"))
  assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]


# ---------------------------------------------------------------- import

def _assert_round_trip(imported: str, episodes: list[dict], images_exact: bool = True) -> None:
  """The imported episode files hold the original arrays: floats within 1e-6 (the export
  stores float32), PNG images exactly, mp4 images within the mp4 test's tolerance."""
  files = manifest.check_dataset(imported)
  assert len(files) == len(episodes)
  for i, (path, original) in enumerate(zip(files, episodes)):
    arrays, attrs = ep.read_episode(path)
    for key in ("observations/qpos", "observations/ee_pose", "observations/gripper_pose",
                "observations/ft", "action"):
      np.testing.assert_allclose(arrays[key], original[key], rtol=1e-6, atol=1e-6, err_msg=key)
    for pad, values in original["observations/tactile"].items():
      np.testing.assert_allclose(arrays[f"observations/tactile/{pad}"], values, rtol=1e-6,
                                 atol=1e-6, err_msg=pad)
    np.testing.assert_array_equal(arrays["phase"], original["phase"])
    assert arrays["phase"].dtype == np.int32
    np.testing.assert_array_equal(arrays["observations/tactile_image/left"],
                                  original["observations/tactile_image"]["left"])
    camera = arrays["observations/images/top"]
    assert camera.shape == original["observations/images"]["top"].shape
    if images_exact:
      np.testing.assert_array_equal(camera, original["observations/images"]["top"])
    else:
      assert np.abs(camera.astype(float) - original["observations/images"]["top"]).mean() < 4
    assert not any(k.startswith(lerobot.EXTRA) for k in arrays)
    assert attrs["fps"] == 20.0 and attrs["episode_index"] == i and attrs["task"] == lerobot.TASK
    assert attrs["success"] is bool(i) and attrs["success_known"] and attrs["placeholders"] == []
    # the episode file's own attributes, restored from meta/episodes' ATTRS_COLUMN
    assert {k: attrs[k] for k in ATTRS} == dict(ATTRS, success=bool(i))


def _validates(directory: str, capsys) -> None:
  from mjx_tactile import demos
  assert manifest.validate_dataset(directory) == []
  assert demos.main(["--validate", directory]) == 0
  assert f"{directory}: valid" in capsys.readouterr().out


def test_import_of_our_png_export_is_the_original(png_export, tmp_path, capsys):
  episodes, _, out = png_export
  summary = lerobot.import_dataset(str(out), str(tmp_path / "back"))
  _assert_round_trip(str(tmp_path / "back"), episodes)
  assert summary["origin"] == "mjx_tactile export" and summary["episodes"] == 2
  assert summary["mapped"]["observation.state"] == "/observations/ee_pose"
  assert summary["mapped"][PAD] == "/observations/tactile_image/left"
  assert summary["extra"] == {} and summary["placeholders"] == [] and summary["dropped"] == []
  _validates(str(tmp_path / "back"), capsys)


def test_import_restores_the_environment_state_key(tmp_path):
  episodes = _dataset(tmp_path / "src")
  lerobot.export(str(tmp_path / "src"), str(tmp_path / "out"), video=False,
                 environment_state="observations/tactile/left")
  lerobot.import_dataset(str(tmp_path / "out"), str(tmp_path / "back"))
  _assert_round_trip(str(tmp_path / "back"), episodes)


@pytest.mark.skipif(lerobot.video_codec_problem() is not None,
                    reason=f"mp4 export not testable here: {lerobot.video_codec_problem()}")
def test_import_of_our_mp4_export_is_the_original_within_the_codec(tmp_path, capsys):
  episodes = _dataset(tmp_path / "src")
  info = lerobot.export(str(tmp_path / "src"), str(tmp_path / "out"), video=True)
  assert info["features"][CAMERA]["dtype"] == "video"
  lerobot.import_dataset(str(tmp_path / "out"), str(tmp_path / "back"))
  _assert_round_trip(str(tmp_path / "back"), episodes, images_exact=False)
  _validates(str(tmp_path / "back"), capsys)


# A dataset recorded elsewhere, as lerobot 0.4.4 writes one: two episodes in two data files,
# an unnamed pandas task index, no success column in meta/episodes.
FOREIGN_LENGTHS = (3, 4)
FOREIGN_TASKS = ["pick the cube", "place the cube"]


def _png_cell(frame: np.ndarray) -> dict:
  buffer = io.BytesIO()
  Image.fromarray(frame).save(buffer, format="PNG")
  return {"bytes": buffer.getvalue(), "path": None}


def _foreign_dataset(root, version: str = "v3.0") -> dict:
  """Writes the dataset; returns its frames by feature, per episode."""
  rng = np.random.default_rng(1)
  vector = lambda shape: {"dtype": "float32", "shape": shape, "names": None}
  features = {"observation.state": vector([5]), "action": vector([6]),
              "observation.environment_state": vector([3]), "next.reward": vector([1]),
              "next.success": {"dtype": "bool", "shape": [1], "names": None},
              "language": {"dtype": "string", "shape": [1], "names": None},
              "observation.images.wrist": {"dtype": "image", "shape": [8, 10, 3],
                                           "names": ["height", "width", "channels"]},
              **{name: {"dtype": dtype, "shape": [1], "names": None}
                 for name, dtype in DEFAULT_FEATURES.items()}}
  frames, start, rows = [], 0, []
  for e, t in enumerate(FOREIGN_LENGTHS):
    episode = {"observation.state": rng.normal(size=(t, 5)).astype(np.float32),
               "action": rng.normal(size=(t, 6)).astype(np.float32),
               "observation.environment_state": rng.normal(size=(t, 3)).astype(np.float32),
               "next.reward": rng.normal(size=t).astype(np.float32),
               "next.success": np.arange(t) == t - 1 if e == 1 else np.zeros(t, bool),
               "observation.images.wrist": rng.integers(0, 256, (t, 8, 10, 3), dtype=np.uint8)}
    frames.append(episode)
    table = {name: lerobot._column(values) for name, values in episode.items()
             if name != "observation.images.wrist"}
    table["observation.images.wrist"] = pa.array(
        [_png_cell(f) for f in episode["observation.images.wrist"]], IMAGE_TYPE)
    table |= {"language": pa.array(["go"] * t),
              "timestamp": pa.array(np.arange(t) / 30.0, pa.float32()),
              "frame_index": pa.array(np.arange(t)), "episode_index": pa.array(np.full(t, e)),
              "index": pa.array(np.arange(start, start + t)), "task_index": pa.array(np.full(t, e))}
    path = root / lerobot.DATA_PATH.format(chunk_index=0, file_index=e)
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.table(table), path)
    rows.append({"episode_index": e, "tasks": [FOREIGN_TASKS[e]], "length": t,
                 "data/chunk_index": 0, "data/file_index": e, "dataset_from_index": start,
                 "dataset_to_index": start + t, "meta/episodes/chunk_index": 0,
                 "meta/episodes/file_index": 0, "stats/action/mean": [0.0] * 6})
    start += t
  (root / "meta/episodes/chunk-000").mkdir(parents=True)
  pq.write_table(pa.Table.from_pylist(rows), root / lerobot.EPISODES_PATH)
  tasks = pa.table({"task_index": pa.array([0, 1]), "__index_level_0__": FOREIGN_TASKS})
  pandas = {"index_columns": ["__index_level_0__"], "columns": []}
  pq.write_table(tasks.replace_schema_metadata({"pandas": json.dumps(pandas)}),
                 root / "meta/tasks.parquet")
  info = {"codebase_version": version, "robot_type": "so100_follower", "total_episodes": 2,
          "total_frames": start, "total_tasks": 2, "chunks_size": 1000, "fps": 30,
          "splits": {"train": "0:2"}, "data_path": lerobot.DATA_PATH, "video_path": None,
          "features": features}
  (root / "meta/info.json").write_text(json.dumps(info))
  return frames


def test_foreign_dataset_imports_to_the_documented_keys(tmp_path, capsys):
  frames = _foreign_dataset(tmp_path / "foreign")
  summary = lerobot.import_dataset(str(tmp_path / "foreign"), str(tmp_path / "back"))
  assert summary["origin"] == "foreign" and summary["frames"] == sum(FOREIGN_LENGTHS)
  assert summary["mapped"] == {"observation.state": "/observations/qpos", "action": "/action",
                               "observation.images.wrist": "/observations/images/wrist"}
  assert summary["extra"] == {n: f"/observations/extra/{n}" for n in
                              ("observation.environment_state", "next.reward", "next.success")}
  assert summary["dropped"] == ["language"]
  assert summary["placeholders"] == ["/observations/ee_pose", "/observations/ft",
                                     "/observations/tactile/none",
                                     "/phase"]
  assert summary["success_known"]   # from next.success
  files = manifest.check_dataset(str(tmp_path / "back"))
  for e, (path, original) in enumerate(zip(files, frames)):
    arrays, attrs = ep.read_episode(path)
    t = FOREIGN_LENGTHS[e]
    np.testing.assert_array_equal(arrays["observations/qpos"], original["observation.state"])
    np.testing.assert_array_equal(arrays["action"], original["action"])
    np.testing.assert_array_equal(arrays["observations/images/wrist"],
                                  original["observation.images.wrist"])
    np.testing.assert_array_equal(arrays["observations/extra/next.reward"],
                                  original["next.reward"])
    np.testing.assert_array_equal(arrays["observations/extra/observation.environment_state"],
                                  original["observation.environment_state"])
    assert arrays["observations/tactile/none"].shape == (t, 0, 4)
    assert arrays["observations/ee_pose"].shape == (t, 7)
    assert not arrays["observations/ee_pose"].any()
    np.testing.assert_array_equal(arrays["phase"], np.full(t, lerobot.UNKNOWN_PHASE))
    assert attrs["task"] == FOREIGN_TASKS[e] and attrs["episode_index"] == e
    assert attrs["success"] is (e == 1) and attrs["fps"] == 30.0
    assert attrs["scene"] == "so100_follower" and attrs["embodiment"] == "lerobot-import"
    assert "/phase" in ["/" + k for k in attrs["placeholders"]]
  _validates(str(tmp_path / "back"), capsys)


def test_without_success_it_is_unknown(tmp_path):
  _foreign_dataset(tmp_path / "foreign")
  info = json.loads((tmp_path / "foreign/meta/info.json").read_text())
  del info["features"]["next.success"]
  (tmp_path / "foreign/meta/info.json").write_text(json.dumps(info))
  summary = lerobot.import_dataset(str(tmp_path / "foreign"), str(tmp_path / "back"))
  assert not summary["success_known"]
  _, attrs = ep.read_episode(manifest.check_dataset(str(tmp_path / "back"))[1])
  assert attrs["success"] is False and attrs["success_known"] is False


def test_bad_input_errors_name_the_file_and_field(tmp_path, monkeypatch):
  root = tmp_path / "foreign"
  with pytest.raises(lerobot.LeRobotFormatError, match=r"meta/info.json: missing"):
    lerobot.import_dataset(str(root), str(tmp_path / "a"))
  _foreign_dataset(root, version="v2.1")
  with pytest.raises(lerobot.LeRobotFormatError, match=r"codebase_version is 'v2.1'.*v3.0 only"):
    lerobot.import_dataset(str(root), str(tmp_path / "a"))
  shutil.rmtree(root)
  _foreign_dataset(root)
  os.rename(root / "data/chunk-000/file-001.parquet", tmp_path / "moved.parquet")
  with pytest.raises(lerobot.LeRobotFormatError,
                     match=r"chunk-000/file-001.parquet: missing data file .*episode 1"):
    lerobot.import_dataset(str(root), str(tmp_path / "a"))
  os.rename(tmp_path / "moved.parquet", root / "data/chunk-000/file-001.parquet")
  rows = pq.read_table(root / lerobot.EPISODES_PATH).to_pylist()
  rows[1]["episode_index"] = 2
  pq.write_table(pa.Table.from_pylist(rows), root / lerobot.EPISODES_PATH)
  with pytest.raises(lerobot.LeRobotFormatError, match=r"meta/episodes: episode indices must "
                     r"be 0..1 without gaps; missing \[1\]"):
    lerobot.import_dataset(str(root), str(tmp_path / "a"))
  assert not (tmp_path / "a").exists()   # refused before the output was touched


def test_video_feature_without_pyav_names_feature_and_install(tmp_path, monkeypatch):
  _dataset(tmp_path / "src")
  if lerobot.video_codec_problem() is None:
    lerobot.export(str(tmp_path / "src"), str(tmp_path / "out"), video=True)
  else:   # an export with a video feature, as one from a machine with PyAV would be
    lerobot.export(str(tmp_path / "src"), str(tmp_path / "out"), video=False)
    info = json.loads((tmp_path / "out/meta/info.json").read_text())
    info["features"][CAMERA]["dtype"] = "video"
    (tmp_path / "out/meta/info.json").write_text(json.dumps(info))
  monkeypatch.setattr(lerobot, "_pyav_installed", lambda: False)
  with pytest.raises(lerobot.LeRobotFormatError,
                     match=rf"feature '{CAMERA}' is an mp4 video feature .*pip install"):
    lerobot.import_dataset(str(tmp_path / "out"), str(tmp_path / "back"))


def test_existing_output_is_refused_unless_overwrite(png_export, tmp_path):
  _, _, out = png_export
  (tmp_path / "back").mkdir()
  (tmp_path / "back" / "episode_00009.hdf5").write_bytes(b"old")
  with pytest.raises(lerobot.LeRobotFormatError, match=r"back: not empty .*--overwrite"):
    lerobot.import_dataset(str(out), str(tmp_path / "back"))
  lerobot.import_dataset(str(out), str(tmp_path / "back"), overwrite=True)
  assert len(manifest.check_dataset(str(tmp_path / "back"))) == 2   # the old file is gone
  (tmp_path / "back" / "notes.txt").write_text("mine")
  with pytest.raises(lerobot.LeRobotFormatError, match=r"notes.txt.*not a dataset's files"):
    lerobot.import_dataset(str(out), str(tmp_path / "back"), overwrite=True)


def test_command_line_export_and_import(tmp_path, capsys):
  _dataset(tmp_path / "src")
  assert lerobot.main(["export", str(tmp_path / "src"), str(tmp_path / "out"), "--no-video"]) == 0
  assert lerobot.main(["import", str(tmp_path / "out"), str(tmp_path / "back")]) == 0
  assert json.loads(capsys.readouterr().out.split("\n", 1)[1])["episodes"] == 2
  assert lerobot.main(["import", str(tmp_path / "out"), str(tmp_path / "back")]) == 1
  assert "--overwrite" in capsys.readouterr().err


# ---------------------------------------------------------------- the retrieval memory

def _recorded_dataset(directory, lengths=(150, 171, 96)) -> list[dict]:
  """Episodes as mjx_tactile.demos writes them with the demonstrator: float32 streams at
  60 Hz (a smooth descent onto the hole with tracking jitter), two pads of 9 taxels, a
  tactile image per pad, audio [T, 3, 64], and demos' attributes (hole_pos, tactile_fps,
  episode_index, a config object); the middle episode failed."""
  from mjx_tactile import demos
  rng = np.random.default_rng(7)
  attrs_list = []
  for i, t in enumerate(lengths):
    hole = [0.5 + 0.01 * i, -0.02 * i, 0.1]
    s = np.linspace(0, 1, t)[:, None]
    position = np.asarray(hole) + (1 - s) * [0.02, -0.01, 0.08] + 0.0015 * rng.normal(size=(t, 3))
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (t, 1)) + 0.01 * rng.normal(size=(t, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    pose = np.concatenate([position, quat], -1).astype(np.float32)
    pads = {p: np.abs(rng.normal(size=(t, 9, 4))).astype(np.float32) * [1e-4, 2.0, 0.3, 0.3]
            for p in ("left", "right")}
    episode = {
        "observations/qpos": rng.normal(size=(t, 9)).astype(np.float32),
        "observations/ee_pose": pose,
        "observations/gripper_pose": (pose + [0, 0, 0.01, 0, 0, 0, 0]).astype(np.float32),
        "observations/ft": rng.normal(size=(t, 6)).astype(np.float32),
        "observations/tactile": {p: v.astype(np.float32) for p, v in pads.items()},
        "observations/tactile_image": {p: rng.integers(0, 256, (t, 3, 3), dtype=np.uint8)
                                       for p in ("left", "right")},
        "observations/audio": rng.normal(-5, 1, size=(t, 3, 64)).astype(np.float32),
        "action": rng.uniform(-1, 1, (t, 6)).astype(np.float32),
        "phase": np.minimum(np.arange(t) * 4 // t, 3).astype(np.int32),
    }
    attrs = {"scene": "PegInsertion",
             "config": {"env": "PegInsertion", "overrides": {"ctrl_dt": 1 / 60}, "seed": 11},
             "embodiment": "demonstrator", "seed": 11, "episode_index": 10 + i,
             "success": i != 1, "fps": 60.0, "tactile_fps": 30.0,
             "hole_pos": np.asarray(hole, np.float32).tolist()}
    ep.write_episode(os.path.join(directory, f"episode_{10 + i:05d}.hdf5"), episode, attrs)
    attrs_list.append(attrs)
  manifest.write_manifest(str(directory), None, None, demos.RECORDED_ATTRS)
  return attrs_list


def _assert_same_demos(got, want) -> None:
  for field in ("hand_rel", "hand_quat", "gripper_rel", "tactile", "ft", "audio", "action",
                "hole_pos", "length", "success"):
    a, b = getattr(got, field), getattr(want, field)
    assert b is not None, field
    assert a.dtype == b.dtype and a.shape == b.shape, (field, a.dtype, b.dtype)
    np.testing.assert_array_equal(a, b, err_msg=field)


def test_the_retrieval_memory_reads_the_import_as_the_original(tmp_path, capsys):
  from mjx_tactile.datasets import retarget
  original = _recorded_dataset(tmp_path / "src")
  lerobot.export(str(tmp_path / "src"), str(tmp_path / "out"), video=False)
  info = json.loads((tmp_path / "out/meta/info.json").read_text())
  assert info["features"]["observation.audio"]["shape"] == [3 * 64]
  summary = lerobot.import_dataset(str(tmp_path / "out"), str(tmp_path / "back"))
  assert summary["attributes_restored"] == 3
  assert summary["mapped"]["observation.audio"] == "/observations/audio"
  for path, attrs in zip(manifest.check_dataset(str(tmp_path / "back")), original):
    arrays, back = ep.read_episode(path)
    assert {k: back[k] for k in attrs} == attrs
    assert type(back["seed"]) is int and type(back["fps"]) is float
    assert arrays["observations/audio"].shape[1:] == (3, 64)
  with open(tmp_path / "back" / manifest.MANIFEST) as f:
    required = json.load(f)["required_attrs"]
  assert {"hole_pos", "tactile_fps", "episode_index"} <= set(required)
  for successful_only in (True, False):
    got = retarget.load_robot_rate(str(tmp_path / "back"), 0.05, 0.01,
                                   successful_only=successful_only)
    want = retarget.load_robot_rate(str(tmp_path / "src"), 0.05, 0.01,
                                    successful_only=successful_only)
    assert len(want.length) == (2 if successful_only else 3)
    _assert_same_demos(got, want)
  _validates(str(tmp_path / "back"), capsys)


def test_without_the_attrs_column_the_import_falls_back_to_defaults(tmp_path):
  """lerobot's delete_episodes rewrites meta/episodes with its own columns only."""
  _recorded_dataset(tmp_path / "src", lengths=(40, 50))
  lerobot.export(str(tmp_path / "src"), str(tmp_path / "out"), video=False)
  path = tmp_path / "out" / lerobot.EPISODES_PATH
  pq.write_table(pq.read_table(path).drop_columns([lerobot.ATTRS_COLUMN]), path)
  summary = lerobot.import_dataset(str(tmp_path / "out"), str(tmp_path / "back"))
  assert summary["attributes_restored"] == 0
  _, attrs = ep.read_episode(manifest.check_dataset(str(tmp_path / "back"))[0])
  assert attrs["embodiment"] == lerobot.IMPORT_EMBODIMENT and "hole_pos" not in attrs
  rows = pq.read_table(path).to_pylist()
  rows[0][lerobot.ATTRS_COLUMN] = json.dumps({"scene": "PegInsertion"})
  pq.write_table(pa.Table.from_pylist(rows), path)
  with pytest.raises(lerobot.LeRobotFormatError, match=r"episode 0: column "
                     r"'mjx_tactile/attrs': missing \['config'"):
    lerobot.import_dataset(str(tmp_path / "out"), str(tmp_path / "back2"))


def test_a_bimanual_dataset_exports_with_arm_names_and_imports_as_the_original(tmp_path, capsys):
  """ZipTieInsertion episodes (tests/act_fixtures.py: ee_pose [T, 2, 7], ft [T, 2, 6],
  four pads, three depth cameras [T, H, W, 1]) export with one entry name per arm and
  their own task and robot type, and import back to the same keys and shapes."""
  from tests import act_fixtures
  src = act_fixtures.write_dataset(str(tmp_path / "zip"), lengths=(5, 7))
  info = lerobot.export(src, str(tmp_path / "out"), video=False)
  features = info["features"]
  assert info["robot_type"] == lerobot.ROBOT_TYPES["ZipTieInsertion"]
  assert features["observation.state"]["shape"] == [14]
  assert features["observation.state"]["names"][:2] == ["left_x", "left_y"]
  assert features["observation.state"]["names"][7] == "right_x"
  assert features["observation.ft"]["names"][6:8] == ["right_fx", "right_fy"]
  assert "observation.gripper_pose" not in features
  assert features["observation.images.top"]["shape"] == [6, 8, 3]
  tasks = _read(str(tmp_path / "out"), "meta/tasks.parquet").to_pydict()
  assert tasks["task"] == [lerobot.SCENE_TASKS["ZipTieInsertion"]]
  lerobot.import_dataset(str(tmp_path / "out"), str(tmp_path / "back"))
  _validates(str(tmp_path / "back"), capsys)
  for want_path, got_path in zip(manifest.check_dataset(src),
                                 manifest.check_dataset(str(tmp_path / "back"))):
    want, want_attrs = ep.read_episode(want_path)
    got, got_attrs = ep.read_episode(got_path)
    for key in ("observations/qpos", "observations/ee_pose", "observations/ft", "action",
                "observations/tactile/right_b"):
      assert got[key].shape == want[key].shape, key
      np.testing.assert_allclose(got[key], want[key], rtol=1e-6, atol=1e-6, err_msg=key)
    np.testing.assert_array_equal(got["observations/images/left_wrist"][..., 0],
                                  want["observations/images/left_wrist"][..., 0])
    assert got_attrs["scene"] == "ZipTieInsertion" and got_attrs["flipped"] == want_attrs["flipped"]
