"""Episode files: round trip, every corrupt-file case, atomic writes, the index
(dataset manifests: tests/test_datasets_manifest.py)."""

import json
import os

import h5py
import numpy as np
import pytest

from mjx_tactile.datasets import episodes as ep
from mjx_tactile.datasets import manifest


def _episode(t=12, rng=None):
  rng = rng or np.random.default_rng(0)
  return {
      "observations/qpos": rng.normal(size=(t, 12)),
      "observations/ee_pose": rng.normal(size=(t, 7)),
      "observations/gripper_pose": rng.normal(size=(t, 7)),
      "observations/ft": rng.normal(size=(t, 6)),
      "observations/tactile": {"left": rng.normal(size=(t, 9, 4)),
                               "right": rng.normal(size=(t, 9, 4))},
      "observations/tactile_image": {"left": rng.integers(0, 255, (t, 3, 3), dtype=np.uint8)},
      "action": rng.uniform(-1, 1, (t, 6)),
      "phase": rng.integers(0, 4, t).astype(np.int32),
  }


ATTRS = {"scene": "PegInsertion", "config": {"a": 1, "b": [1, 2]}, "embodiment": "robot",
         "seed": 3, "success": True, "fps": 20.0}


def test_round_trip(tmp_path):
  path = str(tmp_path / "episode_000.hdf5")
  episode = _episode()
  ep.write_episode(path, episode, ATTRS)
  arrays, attrs = ep.read_episode(path)
  np.testing.assert_array_equal(arrays["observations/qpos"], episode["observations/qpos"])
  np.testing.assert_array_equal(arrays["observations/tactile/right"],
                                episode["observations/tactile"]["right"])
  np.testing.assert_array_equal(arrays["observations/tactile_image/left"],
                                episode["observations/tactile_image"]["left"])
  np.testing.assert_array_equal(arrays["phase"], episode["phase"])
  assert attrs["config"] == ATTRS["config"] and attrs["embodiment"] == "robot"
  assert attrs["seed"] == 3 and bool(attrs["success"])
  with h5py.File(path) as f:
    assert list(f["observations/tactile/left"].attrs["channels"]) == list(ep.TACTILE_CHANNELS)


def test_truncated_file_names_the_file(tmp_path):
  path = str(tmp_path / "episode_000.hdf5")
  ep.write_episode(path, _episode(), ATTRS)
  size = os.path.getsize(path)
  with open(path, "r+b") as f:
    f.truncate(size // 2)
  with pytest.raises(ep.EpisodeError, match="episode_000.hdf5"):
    ep.read_episode(path)
  with open(path, "wb") as f:
    f.write(b"not hdf5 at all")
  with pytest.raises(ep.EpisodeError, match="not a readable HDF5 file"):
    ep.read_episode(path)


def test_missing_key_mismatched_lengths_and_nan_each_named(tmp_path):
  base = _episode()
  missing = dict(base)
  del missing["observations/ft"]
  path = str(tmp_path / "missing.hdf5")
  ep.write_episode(path, missing, ATTRS)
  with pytest.raises(ep.EpisodeError, match=r"missing.hdf5: missing key /observations/ft"):
    ep.read_episode(path)

  short = dict(base, action=base["action"][:-2])
  path = str(tmp_path / "short.hdf5")
  ep.write_episode(path, short, ATTRS)
  with pytest.raises(ep.EpisodeError,
                     match=r"short.hdf5: /observations/ee_pose has 12 steps but /action has 10"):
    ep.read_episode(path)

  nan = dict(base)
  nan["observations/ee_pose"] = base["observations/ee_pose"].copy()
  nan["observations/ee_pose"][5, 2] = np.nan
  path = str(tmp_path / "nan.hdf5")
  ep.write_episode(path, nan, ATTRS)
  with pytest.raises(ep.EpisodeError,
                     match=r"nan.hdf5: /observations/ee_pose holds NaN or inf "
                           r"\(first at step 5\)"):
    ep.read_episode(path)

  with pytest.raises(ep.EpisodeError, match="missing attributes"):
    ep.write_episode(str(tmp_path / "x.hdf5"), base, {"scene": "s"})


def test_interrupted_write_leaves_no_file(tmp_path):
  class Boom:
    def __array__(self, *a, **k):
      raise KeyboardInterrupt
  path = str(tmp_path / "episode.hdf5")
  with pytest.raises(KeyboardInterrupt):
    ep.write_episode(path, dict(_episode(), action=Boom()), ATTRS)
  assert os.listdir(tmp_path) == []


def test_index_statistics_and_validation(tmp_path):
  rng = np.random.default_rng(1)
  eps = [_episode(t, rng) for t in (10, 14)]
  for i, e in enumerate(eps):
    ep.write_episode(str(tmp_path / f"episode_{i:03d}.hdf5"), e, dict(ATTRS, seed=i))
  index = ep.write_index(str(tmp_path), {"left": {"rows": 3, "cols": 3}})
  assert index["num_episodes"] == 2 and index["total_steps"] == 24
  assert [e["length"] for e in index["episodes"]] == [10, 14]
  ft = np.concatenate([e["observations/ft"] for e in eps])
  np.testing.assert_allclose(index["stats"]["observations/ft"]["mean"], ft.mean(0), atol=1e-12)
  np.testing.assert_allclose(index["stats"]["observations/ft"]["std"], ft.std(0), atol=1e-12)
  with open(tmp_path / "metadata.json") as f:
    assert json.load(f)["layouts"]["left"]["rows"] == 3
  manifest.write_manifest(str(tmp_path))
  assert manifest.validate_dataset(str(tmp_path)) == []
  # every problem is reported, not only the first
  os.remove(tmp_path / "episode_001.hdf5")
  bad = dict(eps[0])
  bad["observations/ft"] = bad["observations/ft"].copy()
  bad["observations/ft"][0, 0] = np.inf
  ep.write_episode(str(tmp_path / "episode_002.hdf5"), bad, ATTRS)
  problems = manifest.validate_dataset(str(tmp_path))
  assert any("lists episode_001.hdf5, which is missing" in p for p in problems)
  assert any("does not list episode_002.hdf5" in p for p in problems)
  assert any("episode_002.hdf5: /observations/ft holds NaN" in p for p in problems)
  assert any("episode_002.hdf5: an episode file" in p for p in problems)   # the manifest's view
  assert manifest.validate_dataset(str(tmp_path / "nope")) == [
      f"{tmp_path / 'nope'}: no such dataset directory"]


def test_lerobot_export_round_trips(tmp_path):
  import pyarrow.parquet as pq

  from mjx_tactile.datasets import lerobot
  rng = np.random.default_rng(2)
  eps = [_episode(t, rng) for t in (5, 8)]
  src = tmp_path / "src"
  for i, e in enumerate(eps):
    ep.write_episode(str(src / f"episode_{i:03d}.hdf5"), e, dict(ATTRS, success=bool(i)))
  manifest.write_manifest(str(src))
  out = tmp_path / "lerobot"
  info = lerobot.export(str(src), str(out))
  assert info["codebase_version"] == "v3.0" and info["total_frames"] == 13
  assert info["features"]["observation.tactile.left"]["shape"] == [36]
  data = pq.read_table(out / "data/chunk-000/file-000.parquet").to_pydict()
  assert data["episode_index"] == [0] * 5 + [1] * 8
  assert data["frame_index"][5:8] == [0, 1, 2]
  np.testing.assert_allclose(np.array(data["action"][5:]), eps[1]["action"], rtol=1e-6)
  np.testing.assert_allclose(np.array(data["observation.tactile.right"][:5]),
                             eps[0]["observations/tactile"]["right"].reshape(5, -1), rtol=1e-6)
  np.testing.assert_allclose(data["timestamp"][5:7], [0.0, 1 / ATTRS["fps"]], rtol=1e-6)
  assert data["next.success"][-1] and not data["next.success"][4]
  episodes = pq.read_table(out / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
  assert [(e["dataset_from_index"], e["dataset_to_index"]) for e in episodes] == [(0, 5), (5, 13)]
  tasks = pq.read_table(out / "meta/tasks.parquet").to_pydict()
  assert tasks["task"] == [lerobot.TASK]
  with open(out / "meta/stats.json") as f:
    stats = json.load(f)
  ft = np.concatenate([e["observations/ft"] for e in eps])
  np.testing.assert_allclose(stats["observation.ft"]["mean"], ft.mean(0), rtol=1e-5, atol=1e-6)
