"""train.act and its data: action chunks against a NumPy loop, the tactile image against
the taxel grid, variants as seed 003 defines them, errors that name what to do, exact
resume, and (slow) the closed-loop evaluation and report in the bimanual env."""

import json
import os
import subprocess
import sys

import jax
import numpy as np
import pytest
from ml_collections import config_dict

from configs import act as act_config
from mjx_tactile.datasets import chunks
from tasks import bimanual_act
from tests import act_fixtures
from train import act as act_job
from train import act_report, supervised

TINY_MODEL = dict(dim=16, heads=2, ffn_dim=32, chunk_size=4, vae_encoder_layers=1,
                  encoder_layers=1, decoder_layers=1, latent_dim=4)


def tiny_config(tmp_path, data_dir, **overrides) -> config_dict.ConfigDict:
  config = act_config.get_config()
  config.model.update(**TINY_MODEL)
  config.model.backbone.update(width=4, stage_sizes=(1,), group_size=2)
  config.model.ensemble.tpe_span = 2
  config.update(data_dir=data_dir, workdir=str(tmp_path / "run"), batch_size=4, steps=4,
                validation_episodes=1, validate_every=2, log_every=1, checkpoint_every=2,
                eval_episodes=0, video_episodes=0)
  config.update(**overrides)
  return config


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
  return act_fixtures.write_dataset(str(tmp_path_factory.mktemp("zip") / "data"))


def test_action_chunks_match_a_numpy_loop_with_padding_past_each_episode(dataset):
  data = chunks.load(dataset, act_fixtures.CAMERAS)
  n = 5
  indices = np.array([0, 10, 13, 14, 29, data.num_steps - 1])
  actions, is_pad = chunks.action_chunks(data, indices, n)
  starts = np.concatenate([[0], np.cumsum([14, 16, 18])])
  for row, t in enumerate(indices):
    e = np.searchsorted(starts, t, side="right") - 1
    end = starts[e + 1]
    for i in range(n):
      want = data.action[min(t + i, end - 1)]
      np.testing.assert_array_equal(actions[row, i], want)
      assert is_pad[row, i] == (t + i >= end)
  # the dataset's last step: only its own action is valid
  assert is_pad[-1].tolist() == [False, True, True, True, True]


def test_statistics_clip_the_std_as_act_does(dataset):
  data = chunks.load(dataset, act_fixtures.CAMERAS)
  stats = chunks.statistics(data, min_std=0.2)
  np.testing.assert_allclose(stats["state_mean"], data.state.mean(0), rtol=1e-5, atol=1e-7)
  np.testing.assert_allclose(stats["action_std"], np.maximum(data.action.std(0), 0.2), rtol=1e-5)


def test_tactile_image_puts_each_pad_in_its_channel_on_the_grid():
  grid = np.array([[2, 0, 1], [5, 4, 3]])
  depth = np.arange(4 * 6, dtype=np.float32).reshape(4, 6) * 1e-4        # [4 pads, 6 taxels]
  image = np.asarray(bimanual_act.tactile_image(depth, grid, max_depth=1e-3))
  assert image.shape == (2, 3, 4) and image.dtype == np.uint8
  for p in range(4):
    for r in range(2):
      for c in range(3):
        want = round(min(depth[p, grid[r, c]] / 1e-3, 1.0) * 255)
        assert image[r, c, p] == want


def test_variants_are_the_rows_of_tables_one_and_two():
  model = act_config.get_config().model
  rows = {name: bimanual_act.variant_model_config(model, name) for name in bimanual_act.VARIANTS}
  def row(name):
    c = rows[name]
    return ("tactile" in c.cameras, c.chunk_weighting, c.ensemble.kind)
  assert row("act") == (False, "uniform", "act")
  assert row("act_tactile") == (True, "uniform", "act")
  assert row("ours") == (True, "edl", "tpe")
  assert row("ours_act_te") == (True, "edl", "act")
  assert row("wo_edl") == (True, "uniform", "tpe")
  assert row("wo_tpe") == (True, "uniform", "none")
  assert row("wo_tac") == (False, "uniform", "none")
  assert row("edl_tpe") == (False, "edl", "tpe")
  assert model.cameras == act_config.get_config().model.cameras   # not modified


def test_an_unknown_variant_lists_the_valid_ones_before_anything_runs(tmp_path, dataset):
  config = tiny_config(tmp_path, dataset, variants="ours,act_vision")
  with pytest.raises(ValueError, match="unknown variant 'act_vision'; valid variants: act, "
                                       "act_tactile, ours"):
    act_job.run_all(config, progress=False)
  assert not os.path.exists(config.workdir)


def test_a_camera_the_dataset_lacks_lists_the_cameras_it_has(tmp_path, dataset):
  config = tiny_config(tmp_path, dataset, cameras="top,front")
  with pytest.raises(ValueError, match="no /observations/images/front: its cameras are "
                                       "left_wrist, right_wrist, top"):
    act_job.run_all(config, progress=False)


def test_a_dataset_without_images_fails_before_training_naming_the_command(tmp_path):
  data = act_fixtures.write_dataset(str(tmp_path / "blind"), lengths=(8, 8), cameras=())
  config = tiny_config(tmp_path, data)
  with pytest.raises(ValueError, match=r"recorded without cameras .* python -m "
                                       r"mjx_tactile.demos --env ZipTieInsertion"):
    act_job.run_all(config, progress=False)
  assert not os.path.exists(os.path.join(config.workdir, "checkpoints"))
  with pytest.raises(FileNotFoundError, match="record one with: python -m mjx_tactile.demos "
                                              "--env ZipTieInsertion"):
    act_job.run_all(tiny_config(tmp_path, str(tmp_path / "absent")), progress=False)


def test_an_unknown_config_key_fails_on_the_command_line_naming_it(tmp_path, dataset):
  result = subprocess.run(
      [sys.executable, "-m", "train.act", "--config=configs/act.py", "--config.nope=1",
       f"--config.data_dir={dataset}"], capture_output=True, text=True, timeout=300,
      cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
  assert result.returncode != 0
  assert "nope" in result.stderr


@pytest.fixture(scope="module")
def straight_run(tmp_path_factory, dataset):
  tmp = tmp_path_factory.mktemp("straight")
  config = tiny_config(tmp, dataset)
  path = act_job.run_all(config, progress=False)
  return config, path


@pytest.mark.slow   # `straight_run` trains for ~36 s on CPU
def test_training_writes_a_supervised_run_and_a_report(straight_run):
  config, path = straight_run
  assert path == os.path.join(config.workdir, "report.md")
  assert "Not evaluated in closed loop" in open(path).read()
  final = json.load(open(os.path.join(config.workdir, "final_metrics.json")))
  assert final["step"] == 4 and final["evaluation"] is None and np.isfinite(final["val_loss"])
  saved = supervised.load_preprocessing(config.workdir)
  data = chunks.load(config.data_dir, act_fixtures.CAMERAS, episodes=slice(None, -1))
  np.testing.assert_allclose(saved["action_mean"], data.action.mean(0), rtol=1e-5, atol=1e-7)
  assert os.path.exists(os.path.join(config.workdir, "report.png"))


@pytest.mark.slow   # `straight_run` trains for ~36 s on CPU
def test_an_interrupted_and_resumed_run_equals_an_uninterrupted_one(tmp_path, straight_run):
  config, _ = straight_run
  resumed = tiny_config(tmp_path, config.data_dir, steps=2)
  act_job.run_all(resumed, progress=False)
  resumed.steps = 4
  act_job.run_all(resumed, progress=False)
  _, want = supervised.restore_checkpoint(config.workdir)
  _, got = supervised.restore_checkpoint(resumed.workdir)
  assert int(got["step"]) == 4
  jax.tree.map(np.testing.assert_array_equal, got["params"], want["params"])
  # the report's training time counts both processes, more than the last one ran
  final = json.load(open(os.path.join(resumed.workdir, "final_metrics.json")))
  assert final["train_seconds"] > final["seconds"]


def test_orderings_are_computed_from_the_intervals():
  cell = lambda k, n=100: {"rate": k / n, "ci95": list(_wilson(k, n))}
  final = {"act": {"align": cell(50), "insert": cell(5)},
           "act_tactile": {"align": cell(90), "insert": cell(40)},
           "ours": {"align": cell(95), "insert": cell(38)}}
  verdicts = dict(act_report.orderings("ZipTieInsertion", final))
  assert verdicts["tactile beats vision-only on Align (ACT with Tactile > ACT)"] == (
      "holds (intervals separate)")
  assert verdicts["ours is at least ACT+tactile on Insert (Ours >= ACT with Tactile)"] == (
      "does not hold")
  assert verdicts["W/O Tac. fails Align (W/O Tac. < Ours)"] == "not measured"


def _wilson(k, n):
  from mjx_tactile import evaluation
  return evaluation.wilson_interval(k, n)


@pytest.mark.slow
def test_closed_loop_evaluation_and_report_in_the_recorded_env(tmp_path, dataset):
  """Two variants, each evaluated in closed loop (the dataset's env: 12 steps, 8x6
  cameras) twice during training: evaluations.json holds each subtask's count and its
  Wilson interval, the report its table, the orderings and the plot."""
  from mjx_tactile import evaluation
  config = tiny_config(tmp_path, dataset, variants="act,ours", steps=4, eval_every=2,
                       eval_episodes=3, eval_batch=2, video_episodes=1)
  path = act_job.run_all(config, progress=False)
  for name in ("act", "ours"):
    evaluations = act_report.read_evaluations(os.path.join(config.workdir, name))
    assert sorted(evaluations) == [2, 4]
    for summary in evaluations.values():
      assert summary["episodes"] == 3 and summary["subtasks"] == ["grasp", "align", "insert"]
      for sub in summary["subtasks"]:
        k = summary[sub]["successes"]
        assert summary[sub]["ci95"] == pytest.approx(list(evaluation.wilson_interval(k, 3)))
    qpos = np.load(os.path.join(config.workdir, name, act_report.VIDEO_QPOS))
    assert qpos.shape == (1, 12, 27) and np.isfinite(qpos).all()
  report = open(path).read()
  assert "| ACT | no | ACT's TE | no |" in report and "| Ours | yes | yes | yes |" in report
  assert "tactile beats vision-only on Align" in report
  assert os.path.exists(os.path.join(config.workdir, "report.png"))
