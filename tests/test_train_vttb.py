"""train.vttb: errors that name what to do, exact resume, and (slow) a recorded ContourWipe
dataset trained on and evaluated in closed loop, with its report."""

import json
import os

import jax
import numpy as np
import pytest

from configs import vttb as vttb_config
from mjx_tactile import demos
from mjx_tactile.datasets import episodes as episode_files
from tests import act_fixtures
from train import supervised
from train import vttb as vttb_job

TINY_ENV = {"camera.width": 8, "camera.height": 6, "episode_length": 30,
            "wipe_length": 0.03}


def tiny_config(tmp_path, data_dir, **overrides):
  config = vttb_config.get_config()
  config.model_config.update(history=2, dim=8, heads=2, layers=1, cross_layers=1, ffn_dim=8,
                             patch_grid=(1, 2))
  config.model_config.backbone.update(width=2, stage_sizes=(1,), group_size=2)
  config.model_config.head.hidden_sizes = (8,)
  config.model_config.rnn.update(hidden=4, layers=1)
  config.update(data_dir=data_dir, workdir=str(tmp_path / "run"), stride=2, batch_size=4,
                steps=4, validation_episodes=1, validation_samples=8, validate_every=2,
                log_every=1, checkpoint_every=2, video_episodes=0)
  config.evaluate.update(seen="upper_arm", unseen="", poses="supine", trials=0, batch=2,
                         episode_length=12)
  config.update(**overrides)
  return config


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
  """Three scripted wipes of the upper arm, recorded as mjx_tactile.demos records them."""
  root = tmp_path_factory.mktemp("wipe") / "data"
  demos.generate("ContourWipe", 3, None, str(root / "upper_arm"), batch=3, seed=0,
                 overrides=TINY_ENV, expert_overrides={}, progress=False)
  return str(root)


def test_an_unknown_model_is_refused_with_the_valid_names(tmp_path):
  config = tiny_config(tmp_path, str(tmp_path / "none"), models="vttb,bc_transformer")
  with pytest.raises(ValueError, match="unknown model 'bc_transformer'; valid models: vttb, "
                                       "no_tactile, no_depth, bc, bc_rnn, bc_vit, bc_vtt"):
    vttb_job.run_all(config, progress=False)


def test_a_bad_model_config_is_refused_naming_the_key(tmp_path):
  config = tiny_config(tmp_path, str(tmp_path / "none"))
  config.model_config.dim = 7
  with pytest.raises(ValueError, match=r"dim \(7\) must be divisible by heads \(2\)"):
    vttb_job.run_all(config, progress=False)


def test_a_missing_dataset_names_the_command_that_records_one(tmp_path):
  config = tiny_config(tmp_path, str(tmp_path / "nowhere"))
  with pytest.raises(FileNotFoundError, match="python -m mjx_tactile.demos --env ContourWipe"):
    vttb_job.run_all(config, progress=False)


def test_a_dataset_of_another_scene_is_refused_naming_the_file(tmp_path):
  other = act_fixtures.write_dataset(str(tmp_path / "zip" / "upper_arm"))
  config = tiny_config(tmp_path, str(tmp_path / "zip"))
  with pytest.raises(episode_files.EpisodeError, match=f"{other}/episode_00000.hdf5: a "
                                                       "ZipTieInsertion episode, not ContourWipe"):
    vttb_job.run_all(config, progress=False)


@pytest.mark.slow
def test_an_interrupted_and_resumed_run_equals_an_uninterrupted_one(dataset, tmp_path):
  whole = tiny_config(tmp_path / "whole", dataset, steps=4)
  vttb_job.train_model(whole, "vttb", whole.workdir, progress=False)
  part = tiny_config(tmp_path / "part", dataset, steps=2)
  vttb_job.train_model(part, "vttb", part.workdir, progress=False)
  part.steps = 4
  vttb_job.train_model(part, "vttb", part.workdir, progress=False)
  _, a = supervised.restore_checkpoint(whole.workdir)
  _, b = supervised.restore_checkpoint(part.workdir)
  for x, y in zip(jax.tree.leaves(a["params"]), jax.tree.leaves(b["params"])):
    np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@pytest.mark.slow
def test_training_evaluates_in_closed_loop_and_writes_the_report(dataset, tmp_path,
                                                                 monkeypatch):
  # two models on one part: one evaluator compile each (the costly part on a CPU)
  config = tiny_config(tmp_path, dataset, models="vttb,bc", video_episodes=1,
                       steps=2)
  config.evaluate.update(trials=2, unseen="")
  path = vttb_job.run_all(config, progress=False)
  report = open(path).read()
  assert "## Verdicts" in report
  final, trained = {}, {}
  for name in ("vttb", "bc"):
    workdir = os.path.join(config.workdir, name)
    with open(os.path.join(workdir, vttb_job.EVALUATION)) as f:
      final[name] = evaluation = json.load(f)
    with open(os.path.join(workdir, "final_metrics.json")) as f:
      trained[name] = json.load(f)
    cell = evaluation["parts"]["upper_arm"]
    assert cell["episodes"] == 2
    assert sum(cell[o]["count"] for o in ("completed", "partial", "failed")) == 2
    assert len(evaluation["force_trace"]["upper_arm"]["mean"]) == 12
    assert 0.0 <= cell["force_mean"] <= cell["force_max"]
    assert os.path.exists(os.path.join(workdir, "best"))
  assert os.path.getsize(os.path.join(config.workdir, "fig5.png")) > 5_000
  assert os.path.getsize(os.path.join(config.workdir, "fig7.png")) > 5_000
  # Table I from the same summaries, the upper arm's standing in for an unseen part
  as_unseen = {n: {"parts": {"chest": e["parts"]["upper_arm"], **e["parts"]},
                   "force_trace": {"chest": e["force_trace"]["upper_arm"], **e["force_trace"]}}
               for n, e in final.items()}
  table = open(vttb_job.vttb_report.write_report(str(tmp_path / "table"), as_unseen,
                                                 ("upper_arm",), ("chest",), 0.1, trained,
                                                 "no video")).read()
  completed = final["vttb"]["parts"]["upper_arm"]["completed"]["count"]
  row = next(line for line in table.splitlines() if line.startswith("| chest |"))
  assert "## Table I" in table and row.endswith("| 80/10/10 |")   # the seed's C / P / F
  assert row.startswith(f"| chest | {100 * completed / 2:.0f} [")
  # the VTTB of lowest validation NLL is the one evaluated, and a rerun only re-reports
  path = os.path.join(config.workdir, "vttb", vttb_job.EVALUATION)
  before = os.path.getmtime(path)
  vttb_job.run_all(config, progress=False)
  assert os.path.getmtime(path) == before
  # one more part: the finished one is reused and only the new one is evaluated (stopped
  # at its evaluator, which would compile), as an evaluation cut between parts resumes

  class Stop(Exception):
    pass

  evaluated = []

  def make_evaluator(env, *args, **kwargs):
    evaluated.append(env.config.scene.part)
    raise Stop

  monkeypatch.setattr(vttb_job.vttb, "make_evaluator", make_evaluator)
  config.evaluate.unseen = "chest"
  with pytest.raises(Stop):
    vttb_job.run_all(config, progress=False)
  assert evaluated == ["chest"]
