"""train.masked_encoder: learning, exact resume, and the errors a user meets."""

import os

import jax
import numpy as np
import pytest

from configs import masked_encoder as config_file
from mjx_tactile.datasets import episodes as ep
from mjx_tactile.datasets import manifest
from mjx_tactile.datasets import windows as window_files
from models import trajectory_windows
from train import masked_encoder as job

pytestmark = pytest.mark.slow   # trains the encoder, twice for resume


def _dataset(path, episodes=5, t=12):
  rng = np.random.default_rng(0)
  for e in range(episodes):
    phase = np.linspace(0, 3, t)[:, None]
    action = np.tile(np.sin(phase + e), (1, 6))
    tactile = np.concatenate([np.zeros((t, 9, 1)), np.repeat(np.cos(phase + e)[:, None], 9, 1)
                              + 0.01 * rng.normal(size=(t, 9, 3))], axis=-1)
    ep.write_episode(str(path / f"episode_{e:05d}.hdf5"), {
        "observations/qpos": rng.normal(size=(t, 12)),
        "observations/ee_pose": rng.normal(size=(t, 7)),
        "observations/gripper_pose": rng.normal(size=(t, 7)),
        "observations/ft": rng.normal(size=(t, 6)),
        "observations/tactile": {"left": tactile, "right": tactile},
        "action": action, "phase": np.zeros(t, np.int32)},
        {"scene": "PegInsertion", "config": {}, "embodiment": "robot", "seed": 0,
         "success": True, "fps": 20.0})
  manifest.write_manifest(str(path))


def _config(data, workdir, epochs):
  cfg = config_file.get_config()
  cfg.data_dir, cfg.workdir, cfg.epochs = str(data), str(workdir), epochs
  cfg.model.update(content_dim=24, spatial_dim=8, layers=1, heads=2, ffn_dim=32, window=4)
  cfg.batch_size, cfg.log_every, cfg.checkpoint_every, cfg.validate_every = 8, 2, 3, 4
  cfg.learning_rate = 3e-3
  return cfg


@pytest.fixture(scope="module")
def data(tmp_path_factory):
  path = tmp_path_factory.mktemp("episodes")
  _dataset(path)
  return path


def test_resume_is_bit_identical_and_loss_decreases(data, tmp_path):
  full, state_full = job.train_and_evaluate(_config(data, tmp_path / "a", 6), progress=False)
  # an interrupted run: 2 epochs, then resumed to 6
  job.train_and_evaluate(_config(data, tmp_path / "b", 2), progress=False)
  resumed, state_resumed = job.train_and_evaluate(_config(data, tmp_path / "b", 6), progress=False)
  assert resumed["step"] == full["step"]
  for a, b in zip(jax.tree.leaves(state_full.params), jax.tree.leaves(state_resumed.params)):
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
  for a, b in zip(jax.tree.leaves(state_full.opt_state), jax.tree.leaves(state_resumed.opt_state)):
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
  rows = open(tmp_path / "a" / "metrics.csv").read().splitlines()
  losses = [float(r.split(",")[2]) for r in rows[1:]]
  assert losses[-1] < losses[0]
  assert os.path.exists(tmp_path / "a" / "config.json")
  assert os.listdir(tmp_path / "a" / "tensorboard")
  # the params and the normalisation they were trained with travel together
  params, stats = job.load_trained(str(tmp_path / "b"))
  for a, b in zip(jax.tree.leaves(state_full.params), jax.tree.leaves(params)):
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
  train_files, _ = job.split_episodes(ep.episode_files(str(data)), 0.8, 0)
  want = trajectory_windows.normaliser(window_files.load_windows(train_files, 4, "left"))
  assert list(stats) == list(want)
  for k, (mean, std) in want.items():
    assert stats[k][0].dtype == mean.dtype
    np.testing.assert_array_equal(stats[k][0], mean)
    np.testing.assert_array_equal(stats[k][1], std)
  # the best checkpoint is that of the lowest logged validation loss, resumed or not
  validated = {int(r.split(",")[0]): float(r.split(",")[3]) for r in rows[1:] if r.split(",")[3]}
  assert sorted(validated) == list(range(4, 25, 4))
  assert full["best_step"] == resumed["best_step"] == min(validated, key=validated.get)
  assert full["best_val_loss"] == resumed["best_val_loss"] == min(validated.values())


def test_checkpoint_of_another_config_is_refused(data, tmp_path):
  job.train_and_evaluate(_config(data, tmp_path, 1), progress=False)
  other = _config(data, tmp_path, 2)
  other.model.layers = 2
  with pytest.raises(ValueError, match="model.layers: checkpoint 1, config 2"):
    job.train_and_evaluate(other, progress=False)


def test_missing_dataset_says_how_to_make_one(tmp_path):
  cfg = _config(tmp_path / "nowhere", tmp_path / "run", 1)
  with pytest.raises(FileNotFoundError, match="python -m mjx_tactile.demos"):
    job.train_and_evaluate(cfg, progress=False)


def test_a_directory_of_datasets_is_read_as_one(tmp_path):
  """One dataset per peg under one directory (train.tameso's memory): every episode of
  every subdirectory, in order, each dataset checked; a directory of neither is refused."""
  for name, episodes in (("peg_15mm", 3), ("peg_20mm", 4)):
    os.makedirs(tmp_path / "memory" / name)
    _dataset(tmp_path / "memory" / name, episodes=episodes)
  files = job.dataset_files(str(tmp_path / "memory"))
  assert [os.path.relpath(f, tmp_path / "memory") for f in files] == (
      [f"peg_15mm/episode_{e:05d}.hdf5" for e in range(3)]
      + [f"peg_20mm/episode_{e:05d}.hdf5" for e in range(4)])
  train, val, n_train = job.load_split_windows(_config(tmp_path / "memory", tmp_path / "r", 1))
  # every complete window of H = 4 in each 12-step episode
  assert n_train == 6 and len(train["episode"]) + len(val["episode"]) == 7 * (12 - 4 + 1)
  os.remove(tmp_path / "memory" / "peg_20mm" / manifest.MANIFEST)
  with pytest.raises(manifest.DatasetError, match="peg_20mm: not a complete dataset"):
    job.dataset_files(str(tmp_path / "memory"))
  os.makedirs(tmp_path / "empty")
  with pytest.raises(FileNotFoundError, match="empty: no episode files"):
    job.dataset_files(str(tmp_path / "empty"))


def test_nan_loss_stops_the_run_and_keeps_the_last_checkpoint(tmp_path):
  from ml_collections import config_dict

  from train.run_directory import RunDirectory
  cfg = config_dict.create(model=config_dict.create(a=1))
  run = RunDirectory(str(tmp_path), cfg, fixed=("model",), keep=2, columns=("train_loss",))
  run.save(3, {"w": np.ones(2)})
  run.manager.wait_until_finished()
  with pytest.raises(FloatingPointError, match=r"step 7; the last good checkpoint \(step 3\)"):
    run.check_finite(float("nan"), 7)
  assert os.path.isdir(tmp_path / "checkpoints" / "3")


def test_autoencoder_objective_reconstructs_every_token_and_learns(data, tmp_path):
  cfg = _config(data, tmp_path / "ae", 4)
  cfg.objective = "autoencoder"
  metrics, _ = job.train_and_evaluate(cfg, progress=False)
  rows = open(tmp_path / "ae" / "metrics.csv").read().splitlines()
  losses = [float(r.split(",")[2]) for r in rows[1:]]
  assert losses[0] > 0 and losses[-1] < losses[0]   # a mask ratio of 0 would give 0 loss
  assert np.isfinite(metrics["val_loss"]) and metrics["val_loss"] > 0
  cfg.objective = "denoising"
  with pytest.raises(ValueError, match="objective"):
    job.train_and_evaluate(cfg, progress=False)
