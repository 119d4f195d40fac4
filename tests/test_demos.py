"""The scripted expert and the demonstrations CLI."""

import os

import h5py
import numpy as np
import pytest

from mjx_tactile import demos
from mjx_tactile import embodiment as embodiments
from mjx_tactile.datasets import episodes as ep
from mjx_tactile.datasets import manifest, recording

pytestmark = pytest.mark.slow   # generates demonstrations (compiles the env and the expert)

SHORT = {"episode_length": 120}
EXACT = {"hole_noise": 0.0}


@pytest.fixture(scope="module")
def robot_dataset(tmp_path_factory):
  out = str(tmp_path_factory.mktemp("robot"))
  summary = demos.generate("PegInsertion", 4, "robot", out, batch=4, seed=7,
                           overrides=SHORT, expert_overrides=EXACT, progress=False)
  return out, summary


def test_expert_succeeds_with_zero_uncertainty(robot_dataset):
  out, summary = robot_dataset
  assert summary["success_rate"] >= 0.75
  assert manifest.validate_dataset(out) == []
  assert len(manifest.check_dataset(out)) == summary["episodes"] == 4
  for path in ep.episode_files(out):
    arrays, attrs = ep.read_episode(path)
    phase = arrays["phase"]
    assert np.all(np.diff(phase) >= 0), "phases only move forward"
    assert phase[0] == 0 and attrs["embodiment"] == "robot"
    if attrs["success"]:
      assert len(phase) < SHORT["episode_length"]
  with open(os.path.join(out, "summary.json")) as f:
    assert '"success_rate"' in f.read()
  assert os.path.getsize(os.path.join(out, "summary.png")) > 10_000


def test_generation_is_deterministic_given_a_seed(robot_dataset, tmp_path):
  out, _ = robot_dataset
  # Each episode's draws are a function of (seed, episode index), whatever the batches;
  # the rest is the same program on the same inputs (the compiled rollout is the
  # fixture's, from the session's compilation cache), so the files are equal exactly.
  from mjx_tactile.experts import peg_insertion as peg_expert
  np.testing.assert_array_equal(
      np.asarray(peg_expert.episode_keys(7, 0, 4)),
      np.concatenate([np.asarray(peg_expert.episode_keys(7, 0, 2)),
                      np.asarray(peg_expert.episode_keys(7, 2, 2))]))
  demos.generate("PegInsertion", 4, "robot", str(tmp_path), batch=4, seed=7,
                 overrides=SHORT, expert_overrides=EXACT, progress=False)
  for a, b in zip(ep.episode_files(out), ep.episode_files(str(tmp_path))):
    arrays_a, attrs_a = ep.read_episode(a)
    arrays_b, attrs_b = ep.read_episode(b)
    assert arrays_a.keys() == arrays_b.keys()
    assert attrs_a["hole_pos"] == attrs_b["hole_pos"]
    assert attrs_a["success"] == attrs_b["success"]
    for key in arrays_a:
      np.testing.assert_array_equal(arrays_a[key], arrays_b[key], err_msg=key)


def test_validate_cli_reports_every_problem(robot_dataset, tmp_path, capsys):
  out, _ = robot_dataset
  assert demos.main(["--validate", out]) == 0
  broken = tmp_path / "broken"
  broken.mkdir()
  for name in os.listdir(out):
    with open(os.path.join(out, name), "rb") as src, open(broken / name, "wb") as dst:
      dst.write(src.read())
  with h5py.File(broken / "episode_00001.hdf5", "r+") as f:
    del f["observations/ft"]
  os.remove(broken / "episode_00002.hdf5")
  assert demos.main(["--validate", str(broken)]) == 1
  printed = capsys.readouterr().out
  assert "episode_00001.hdf5: missing key /observations/ft" in printed
  assert "lists episode_00002.hdf5, which is missing" in printed
  with pytest.raises(SystemExit):
    demos.main(["--episodes", "2"])   # no --out


def test_generating_into_an_existing_dataset_is_refused_before_the_env_is_built(robot_dataset):
  out, _ = robot_dataset
  before = manifest.check_dataset(out)
  with pytest.raises(demos.OutError,
                     match="already holds a complete dataset .*--append.*--overwrite"):
    demos.generate("PegInsertion", 2, "robot", out, batch=2, seed=8, overrides=SHORT,
                   expert_overrides=EXACT, progress=False)
  assert manifest.check_dataset(out) == before   # nothing overwritten, nothing mixed in


def test_tracking_noise_and_held_tactile_frames():
  body = embodiments.get("demonstrator")
  poses = np.zeros((2000, 7))
  noisy = recording.tracking_noise(poses, body, np.random.default_rng(0))
  jitter = noisy[:, :3]
  inliers = np.abs(jitter).max(1) < 5 * body.pose_noise
  assert abs(jitter[inliers].std() - body.pose_noise) < 0.1 * body.pose_noise
  assert 0.5 * body.outlier_prob < (~inliers).mean() < 2 * body.outlier_prob
  np.testing.assert_array_equal(noisy[:, 3:], 0.0)
  assert recording.tracking_noise(poses, embodiments.get("robot"), None) is poses
  held = recording.hold(np.arange(7), 2)
  np.testing.assert_array_equal(held, [0, 0, 2, 2, 4, 4, 6])
  with pytest.raises(ValueError, match="embodiment must be one of"):
    embodiments.get("human")


def test_replay_actions_hand_computed():
  from mjx_tactile.datasets import replay
  fps, speed = 60.0, 0.01                       # 10 mm/s straight down
  t = np.arange(121) / fps
  poses = np.zeros((121, 7))
  poses[:, 2] = 0.1 - speed * t
  demo, robot = embodiments.get("demonstrator"), embodiments.get("robot")
  home = np.array([0.0, 0.0, 0.1])
  actions = replay.replay_actions(poses, fps, home, scale=0.01, demonstrator=demo, robot=robot)
  assert actions.shape == (12, 6)               # 2 s at 5 Hz, then the last frame
  # first action: to the retargeted start, offset by the demonstrator's grasp (z -3 mm)
  # (the zero-phase filter's backward pass leaves a 0.2 mm transient at the start)
  np.testing.assert_allclose(actions[0, :3] * 0.01, [0.001, 0.0, -0.003], atol=3e-4)
  # then 2 mm per 0.2 s step, down: actions of -0.2 (zero-phase low-pass: no lag inside)
  np.testing.assert_allclose(actions[3:-4, 2], -0.2, atol=0.01)
  np.testing.assert_allclose(np.sum(actions[:, 2]) * 0.01, -0.02 - 0.003, atol=1e-3)


def test_replaying_robot_demos_on_the_robot_loses_little(robot_dataset):
  from mjx_tactile.datasets import replay
  out, summary = robot_dataset
  recorded = [ep.read_episode(p) for p in ep.episode_files(out)]
  success = replay.replay_success(recorded, demonstrator_name="robot")
  assert success.mean() >= summary["success_rate"] - 0.25


def test_expert_slows_down_where_the_surface_is_expected():
  import jax.numpy as jnp

  from mjx_tactile.experts import peg_insertion as expert
  cfg = expert.default_config()
  dt, home = 0.1, jnp.array([0.0, 0.0, 0.3])
  obs = {"ft": jnp.zeros(6), "tactile": jnp.zeros((2, 9, 3)),
         "ee_pose": jnp.concatenate([home, jnp.array([1.0, 0, 0, 0])])}

  def next_z(depth_below_home):
    target = home - jnp.array([0.0, 0.0, depth_below_home])
    state = expert.ExpertState(
        phase=jnp.array(expert.Phase.CONTACT, jnp.int32), hole_estimate=jnp.zeros(2),
        contact_z=home[2], spiral_angle=jnp.zeros(()), ft_rest=jnp.zeros(6),
        tactile_rest=jnp.zeros((2, 9)), target=target)
    return float(expert.act(obs, state, cfg, home, dt)[1].target[2])

  # 3 mm a step (3 cm/s) above the slow zone, 1 mm a step (1 cm/s) inside it
  np.testing.assert_allclose(next_z(0.003), 0.3 - 0.003 - 0.003, atol=1e-7)
  np.testing.assert_allclose(next_z(0.007), 0.3 - 0.007 - 0.001, atol=1e-7)


@pytest.mark.parametrize("field,value,message", [
    ("contact_speed", 0.0, "expert.contact_speed must be > 0"),
    ("descend_speed", -0.01, "expert.descend_speed must be > 0"),
    ("hold_time", -1.0, "expert.hold_time must be >= 0"),
    ("spiral_pitch", 0.003, "expert.spiral_pitch must be <= 0.002"),
    ("spiral_max_radius", 0.0005, "spiral_max_radius .* must be >= spiral_pitch"),
])
def test_expert_config_rejects_values_that_would_stall_it(field, value, message):
  from mjx_tactile.experts import peg_insertion as expert
  expert.validate(expert.default_config())
  cfg = expert.default_config()
  cfg[field] = value
  with pytest.raises(ValueError, match=message):
    expert.validate(cfg)


def test_demos_cli_names_a_bad_expert_field_before_building_the_env(tmp_path, monkeypatch):
  from mjx_tactile import envs
  monkeypatch.setattr(envs, "make", lambda *a, **k: pytest.fail("env built before the check"))
  with pytest.raises(ValueError, match="expert.contact_speed"):
    demos.generate("PegInsertion", 2, "robot", str(tmp_path / "d"), 2, 0, {},
                   {"contact_speed": 0.0}, progress=False)
  assert not (tmp_path / "d").exists()


def test_tactile_images_are_the_depth_map_of_each_episode(robot_dataset):
  from mjx_tactile import envs
  out, summary = robot_dataset
  grid = envs.make("PegInsertion", **SHORT).tactile_sensors.grid_index(0)
  for path in ep.episode_files(out):
    arrays, _ = ep.read_episode(path)
    for pad in recording.PADS:
      depth = arrays[f"observations/tactile/{pad}"][..., 0]   # [T, N]
      expected = np.round(np.clip(depth[:, grid] / recording.IMAGE_MAX_DEPTH, 0, 1) * 255)
      np.testing.assert_array_equal(arrays[f"observations/tactile_image/{pad}"], expected)
  parts = [summary[f"{k}_seconds"] for k in ("compile", "rollout", "write")]
  assert all(p > 0 for p in parts) and sum(parts) <= summary["seconds"]
