"""Dataset manifests: a dataset is complete or refused, and --validate names every problem
of what it reads (corrupt HDF5, bad JSON, bad attributes, cut or mis-shaped arrays)."""

import json
import os
import re

import h5py
import numpy as np
import pytest

from mjx_tactile.datasets import episodes as ep
from mjx_tactile.datasets import manifest, retarget, windows

ATTRS = {"scene": "PegInsertion", "config": {"env": {"ctrl_dt": 0.05}}, "embodiment": "robot",
         "seed": 0, "success": True, "fps": 20.0, "tactile_fps": 20.0,
         "hole_pos": [0.004, -0.002, 0.0]}
REQUIRED = ep.REQUIRED_ATTRS + ("episode_index", "hole_pos", "tactile_fps")
SHAPES = {"observations/qpos": [12], "observations/ee_pose": [7],
          "observations/gripper_pose": [7], "observations/ft": [6],
          "observations/tactile/left": [9, 4], "observations/tactile/right": [9, 4],
          "action": [6], "phase": []}


def _episode(t, rng):
  phase = np.linspace(0, 1, t)[:, None]
  pose = np.concatenate([0.1 - 0.02 * phase * np.ones((t, 3)), np.tile([1.0, 0, 0, 0], (t, 1))], 1)
  return {"observations/qpos": rng.normal(size=(t, 12)), "observations/ee_pose": pose,
          "observations/gripper_pose": pose.copy(), "observations/ft": rng.normal(size=(t, 6)),
          "observations/tactile": {p: rng.normal(size=(t, 9, 4)) for p in ("left", "right")},
          "action": rng.uniform(-1, 1, (t, 6)), "phase": np.zeros(t, np.int32)}


def _dataset(path, lengths=(40, 44, 48), complete=True):
  """A dataset as mjx_tactile.demos writes it: plan, episodes, index, then the manifest."""
  rng = np.random.default_rng(0)
  os.makedirs(path, exist_ok=True)
  manifest.write_plan(str(path), {
      "episodes": len(lengths), "shapes": SHAPES, "required_attrs": list(REQUIRED),
      "command": f"python -m mjx_tactile.demos --episodes {len(lengths)} --out {path}",
      "resume_command": f"python -m mjx_tactile.demos --out {path} --resume"})
  for i, t in enumerate(lengths):
    ep.write_episode(str(path / f"episode_{i:05d}.hdf5"), _episode(t, rng),
                     dict(ATTRS, episode_index=i))
  if complete:
    ep.write_index(str(path), {})
    manifest.write_manifest(str(path), None, SHAPES, REQUIRED, "python -m mjx_tactile.demos")
  return str(path)


def _problems_of(directory, name):
  return [p for p in manifest.validate_dataset(directory) if name in p]


def test_a_complete_dataset_is_valid_and_loads(tmp_path):
  d = _dataset(tmp_path / "d")
  assert manifest.validate_dataset(d) == []
  assert [os.path.basename(f) for f in manifest.check_dataset(d)] == [
      "episode_00000.hdf5", "episode_00001.hdf5", "episode_00002.hdf5"]
  saved = json.load(open(os.path.join(d, manifest.MANIFEST)))
  assert saved["num_episodes"] == 3 and saved["episodes"][1]["length"] == 44
  assert saved["episodes"][0]["arrays"]["action"] == {"shape": [40, 6], "dtype": "float64"}
  assert len(saved["episodes"][2]["sha256"]) == 64
  demos = retarget.load_robot_rate(d, ctrl_dt=0.2, action_scale=0.002)
  assert len(demos.length) == 3
  loaded = windows.load_windows(manifest.check_dataset(d), 4, "left")
  assert loaded["taxels"].shape[1:] == (4, 9, 3)
  # arm positions relative to the recorded hole, its first window the episode's first steps
  first = ep.read_episode(manifest.check_dataset(d)[0])[0]["observations/ee_pose"][:4, :3]
  np.testing.assert_allclose(loaded["arm"][0, :, :3], first - ATTRS["hole_pos"], rtol=1e-5)


def test_a_dataset_without_manifest_is_refused_by_every_loader_naming_the_resume(tmp_path):
  d = _dataset(tmp_path / "d", complete=False)   # killed before its index and manifest
  resume = f"python -m mjx_tactile.demos --out {d} --resume"
  with pytest.raises(manifest.DatasetError, match=f"manifest.json: missing.*{resume}"):
    manifest.check_dataset(d)
  with pytest.raises(manifest.DatasetError, match="resume it with"):
    retarget.load_robot_rate(d, ctrl_dt=0.2, action_scale=0.002)
  with pytest.raises(manifest.DatasetError, match="not a complete dataset"):
    windows.load_windows(ep.episode_files(d), 4, "left")
  assert any("manifest.json: missing" in p for p in manifest.validate_dataset(d))


def test_a_stale_or_extra_episode_is_refused_naming_the_file(tmp_path):
  d = _dataset(tmp_path / "d")
  # another seed's episode 1 written over this one: the checksum differs
  ep.write_episode(os.path.join(d, "episode_00001.hdf5"),
                   _episode(44, np.random.default_rng(9)), dict(ATTRS, episode_index=1))
  with pytest.raises(manifest.DatasetError, match="episode_00001.hdf5: .*changed since"):
    manifest.check_dataset(d)
  with pytest.raises(manifest.DatasetError, match="episode_00001.hdf5"):
    retarget.load_robot_rate(d, ctrl_dt=0.2, action_scale=0.002)
  e = _dataset(tmp_path / "e")
  ep.write_episode(os.path.join(e, "episode_00003.hdf5"), _episode(30, np.random.default_rng(1)),
                   dict(ATTRS, episode_index=3))
  with pytest.raises(manifest.DatasetError, match="episode_00003.hdf5: an episode file .* does "
                     "not list"):
    manifest.check_dataset(e)
  os.remove(os.path.join(e, "episode_00000.hdf5"))
  problems = manifest.validate_dataset(e)
  assert any("episode_00000.hdf5: listed in" in p and "but missing" in p for p in problems)
  assert any("metadata.json: lists episode_00000.hdf5, which is missing" in p for p in problems)
  # a loader given only some files checks those, and refuses files the manifest lacks
  f = _dataset(tmp_path / "f")
  windows.load_windows(manifest.check_dataset(f)[:2], 4, "left")
  with pytest.raises(manifest.DatasetError, match="not listed"):
    manifest.check_dataset(f, [os.path.join(f, "episode_00009.hdf5")])


def test_zeroed_bytes_mid_file_name_the_file_and_the_next_episode_is_still_checked(tmp_path):
  d = _dataset(tmp_path / "d")
  path = os.path.join(d, "episode_00000.hdf5")
  size = os.path.getsize(path)
  with open(path, "r+b") as f:
    f.seek(size // 2)
    f.write(bytes(2000))
  with h5py.File(os.path.join(d, "episode_00002.hdf5"), "r+") as f:
    del f.attrs["hole_pos"]
  problems = manifest.validate_dataset(d)   # never raises
  assert any(p.startswith(f"{path}: ") and ("unreadable" in p or "corrupt" in p or
                                           "not a readable" in p) for p in problems)
  assert any("episode_00002.hdf5: missing attribute 'hole_pos'" in p for p in problems)
  assert all(p.count("\n") == 0 for p in problems)
  with pytest.raises(manifest.DatasetError, match="episode_00000.hdf5"):
    manifest.check_dataset(d)


@pytest.mark.parametrize("content,message", [
    ([1, 2, 3], "metadata.json: expected a JSON object, got a list"),
    ({"episodes": 3}, "metadata.json: key 'episodes' must be a list"),
    ({"episodes": [{"file": 1}], "num_episodes": 1}, r"metadata.json: episodes\[0\] must be"),
    ("{not json", "metadata.json: not readable JSON"),
])
def test_a_bad_index_is_one_line_naming_it(tmp_path, content, message):
  d = _dataset(tmp_path / "d")
  with open(os.path.join(d, "metadata.json"), "w") as f:
    f.write(content if isinstance(content, str) else json.dumps(content))
  problems = manifest.validate_dataset(d)
  assert len([p for p in problems if "metadata.json" in p]) >= 1
  assert any(re.search(message, p) for p in problems), problems


@pytest.mark.parametrize("content,message", [
    ([1, 2, 3], "manifest.json: expected a JSON object, got a list"),
    ({"episodes": [{"file": "episode_00000.hdf5"}], "num_episodes": 1},
     r"manifest.json: episodes\[0\] must have file, length, bytes and sha256"),
])
def test_a_bad_manifest_is_refused_naming_it(tmp_path, content, message):
  d = _dataset(tmp_path / "d")
  with open(os.path.join(d, manifest.MANIFEST), "w") as f:
    json.dump(content, f)
  with pytest.raises(manifest.DatasetError, match=message):
    manifest.check_dataset(d)
  assert any(re.search(message, p) for p in manifest.validate_dataset(d))


def _rewrite(path, edit):
  """Rewrite an episode file with `edit(arrays, attrs)` applied (checksum now stale)."""
  with h5py.File(path, "r") as f:
    arrays = {k: f[k][()] for k in ("observations/qpos", "observations/ee_pose",
                                      "observations/gripper_pose", "observations/ft", "action",
                                      "phase")}
    tactile = {p: f[f"observations/tactile/{p}"][()] for p in ("left", "right")}
    attrs = {k: v for k, v in f.attrs.items()}
  edit(arrays, tactile, attrs)
  os.remove(path)
  with h5py.File(path, "w") as f:
    for k, v in arrays.items():
      f[k] = v
    for p, v in tactile.items():
      f[f"observations/tactile/{p}"] = v
    for k, v in attrs.items():
      f.attrs[k] = v


def test_cut_arrays_bad_attributes_and_wrong_width_are_each_named(tmp_path):
  d = _dataset(tmp_path / "d", lengths=(153, 40, 40, 40))
  files = ep.episode_files(d)

  def cut(arrays, tactile, attrs):
    for k in arrays:
      arrays[k] = arrays[k][:50]
    for p in tactile:
      tactile[p] = tactile[p][:50]
  _rewrite(files[0], cut)
  _rewrite(files[1], lambda a, t, attrs: attrs.pop("hole_pos"))
  _rewrite(files[2], lambda a, t, attrs: attrs.__setitem__("config", "{env: ctrl_dt=0.05"))
  _rewrite(files[3], lambda a, t, attrs: a.__setitem__("action", np.zeros((40, 7))))
  problems = manifest.validate_dataset(d)
  assert f"{files[0]}: /action has 50 steps but the manifest says 153" in problems
  assert any(p.startswith(f"{files[0]}: /action has 50 steps but") and "metadata.json says 153"
             in p for p in problems)
  assert f"{files[1]}: missing attribute 'hole_pos'" in problems
  assert any(p.startswith(f"{files[2]}: attribute 'config' must be a JSON object")
             for p in problems)
  assert f"{files[3]}: /action has shape [40, 7], expected [T, 6]" in problems
  for f in files:
    assert any(p.startswith(f"{f}: sha256 differs") or p.startswith(f"{f}: ") and "bytes" in p
               for p in problems), f
  # the same checks hold for an episode that never had a manifest (the layout's widths)
  assert any("/action has shape [40, 7], expected [T, 6]" in p
             for p in ep.episode_problems(files[3]))
  assert f"{files[1]}: missing attribute 'hole_pos'" in ep.episode_problems(
      files[1], required_attrs=REQUIRED)


def test_declared_shapes_are_checked(tmp_path):
  d = _dataset(tmp_path / "d")
  shapes = dict(SHAPES, **{"observations/tactile/left": [16, 4]})
  problems = ep.episode_problems(ep.episode_files(d)[0], shapes)
  assert any("/observations/tactile/left has shape [40, 9, 4], expected [T, 16, 4]" in p
             for p in problems)
  with pytest.raises(manifest.DatasetError, match="expected"):
    manifest.write_manifest(d, None, shapes)


def test_leftover_temporary_files_are_reported_not_read(tmp_path):
  d = _dataset(tmp_path / "d")
  tmp = os.path.join(d, "episode_00003.hdf5.abc123.tmp")
  with open(tmp, "wb") as f:
    f.write(bytes(4000))
  assert manifest.temporary_files(d) == [tmp]
  assert manifest.validate_dataset(d) == []     # a complete dataset stays complete
  assert len(manifest.check_dataset(d)) == 3


def test_robot_rate_datasets_carry_a_manifest_and_say_how_to_rebuild(tmp_path):
  from tests.residual_fixtures import synthetic_demos
  d = str(tmp_path / "robot_rate")
  demos = synthetic_demos(np.random.default_rng(0), d=3, t=6)
  files = retarget.write_robot_rate_dataset(demos, d, fps=5.0)
  assert manifest.check_dataset(d) == files
  loaded = windows.load_windows(files, 3, "left")
  assert loaded["taxels"].shape[1:] == (3, 9, 3)
  # hole-relative already: the first window's arm positions are the memory's own
  np.testing.assert_allclose(loaded["arm"][0, :, :3], demos.hand_rel[0, :3], rtol=1e-6)
  os.remove(os.path.join(d, manifest.MANIFEST))   # killed before its manifest
  with pytest.raises(manifest.DatasetError, match=f"delete {d}; the job that wrote it"):
    windows.load_windows(files, 3, "left")


def test_recorded_poses_become_relative_to_the_episodes_hole():
  t = 4
  arrays = {"observations/ee_pose": np.tile([0.01, -0.02, 0.05, 1, 0, 0, 0], (t, 1)),
            "observations/gripper_pose": np.tile([0.0, 0.0, 0.04, 1, 0, 0, 0], (t, 1)),
            "action": np.zeros((t, 6))}
  moved = windows.hole_relative(arrays, {"hole_pos": [0.004, 0.003, 0.0]})
  np.testing.assert_allclose(moved["observations/ee_pose"][:, :3], [[0.006, -0.023, 0.05]] * t,
                             rtol=1e-6)
  np.testing.assert_allclose(moved["observations/gripper_pose"][:, :3],
                             [[-0.004, -0.003, 0.04]] * t, rtol=1e-6)
  np.testing.assert_array_equal(moved["observations/ee_pose"][:, 3:], arrays[
      "observations/ee_pose"][:, 3:])   # orientations unchanged
  assert np.asarray(arrays["observations/ee_pose"])[0, 0] == 0.01   # the input is not changed
  assert windows.hole_relative(arrays, {}) is arrays   # a robot-rate file: relative already
