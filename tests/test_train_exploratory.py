"""train.exploratory and its library: the 85/15 split, the runs each study needs, a
train step that learns, exact resume, the checkpoint-averaging predictor, the report's
verdicts on hand-made results, and configs and data refused by name."""

import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from ml_collections import config_dict

from models import error_estimators
from tasks import exploratory_estimation as estimation
from tests import exploratory_fixtures as fx
from train import exploratory as job
from train import exploratory_checkpoints, supervised
from train import exploratory_report as report

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def fake_load(data):
  """run_all's `load` over in-memory Samples, motion -> Samples."""
  def load(data_dir, motion):
    del data_dir
    return data[motion]
  return load


def test_split_is_85_15_deterministic_disjoint_covering_and_stratified():
  shape = np.array(["cube"] * 40 + ["cylinder"] * 31 + ["elliptic"] * 20 + ["hexagonal"] * 12)
  train, val = estimation.split(shape, 0.15, seed=3)
  assert len(val) == round(0.15 * len(shape)) == 15
  assert not set(train) & set(val)
  assert sorted(np.concatenate([train, val]).tolist()) == list(range(len(shape)))
  for s in set(shape):
    assert abs((shape[val] == s).sum() - 0.15 * (shape == s).sum()) < 1
  again = estimation.split(shape, 0.15, seed=3)
  np.testing.assert_array_equal(again[1], val)
  assert not np.array_equal(estimation.split(shape, 0.15, seed=4)[1], val)
  with pytest.raises(ValueError, match="leaves 0 for validation"):
    estimation.split(shape[:3], 0.15, seed=0)


def test_runs_of_every_study_are_planned_once(tmp_path):
  config = fx.tiny_config(str(tmp_path))
  names = [s.name for s in estimation.plan_runs(config)]
  assert len(names) == len(set(names))
  assert names[:6] == ["cnn_lstm-press_tilt", "cnn_lstm_ae-press_tilt",
                       "conv3d_ts-press_tilt-k2x4x6", "cnn_lstm-press", "cnn_lstm_ae-press",
                       "conv3d_ts-press-k2x4x6"]
  # Table II adds 3 ablations, Fig. 6 3 x 4 areas and 3 depths, less the default kernel's
  assert len(names) == 6 + 3 + (12 - 1) + (3 - 1)
  assert "conv3d_ts-press_tilt-k2x1x3" in names and "conv3d_ts-press_tilt-k4x4x6" in names
  config.update(studies="", models="cnn_lstm")
  assert [s.name for s in estimation.plan_runs(config)] == ["cnn_lstm-press_tilt",
                                                             "cnn_lstm-press"]
  config.update(models="")
  assert [s.name for s in estimation.plan_runs(config)] == ["conv3d_ts-press_tilt-k2x4x6"]


@pytest.mark.parametrize("overrides, message", [
    (dict(studies="table1,table3"), "unknown study 'table3'; valid studies: table1, table2, fig6"),
    (dict(models="conv3d_ts,transformer"), "unknown model 'transformer'; valid models: conv3d_ts"),
    (dict(motions="press,tilt"), "unknown motion 'tilt'; valid motions: press_tilt, press"),
])
def test_an_unknown_name_is_refused_listing_the_valid_ones(tmp_path, overrides, message):
  config = fx.tiny_config(str(tmp_path / "run"), **overrides)
  with pytest.raises(ValueError, match=message):
    job.run_all(config, progress=False, load=fake_load({}))
  assert not os.path.exists(config.workdir)


def test_a_model_override_no_model_has_is_refused():
  config = fx.tiny_config("unused")
  config.model_overrides.kernal = (2, 4, 6)
  with pytest.raises(ValueError, match="model_overrides.kernal is a field of no model; the "
                                       "models' fields: cnn_channels"):
    estimation.plan_runs(config)
  config.model_overrides = config_dict.create(kernel=4)   # a kernel of the wrong type
  with pytest.raises(ValueError, match=r"model_overrides.kernel = 4 does not fit conv3d_ts's "
                                       r"kernel = \(150, 4, 6\)"):
    estimation.plan_runs(config)


def test_data_that_does_not_fit_is_refused_before_training(tmp_path):
  config = fx.tiny_config(str(tmp_path / "run"), studies="fig6")
  data = {"press_tilt": fx.samples(clip=(6, 4, 6, 6))}
  with pytest.raises(ValueError, match=r"kernel d = 4 does not divide the press_tilt clips' "
                                       r"time steps T = 6 .*choose d among 1, 2, 3, 6"):
    job.run_all(config, progress=False, load=fake_load(data))
  config = fx.tiny_config(str(tmp_path / "run"), studies="", models="conv3d")
  with pytest.raises(ValueError, match="holds 'press' clips, not 'press_tilt'"):
    job.run_all(config, progress=False,
                load=fake_load({m: fx.samples(motion="press") for m in estimation.MOTIONS}))
  assert not os.path.exists(config.workdir)


def test_a_missing_motion_directory_names_the_command_that_records_it(tmp_path):
  with pytest.raises(FileNotFoundError, match=r"no press dataset at .*/data/press; record one "
                                              r"with: python -m mjx_tactile.datasets."
                                              r"exploration --out .*/data --motions press"):
    job.load_motion(str(tmp_path / "data"), "press")


def test_an_unknown_study_on_the_command_line_is_one_line(tmp_path):
  result = subprocess.run(
      [sys.executable, "-m", "train.exploratory", "--config=configs/exploratory.py",
       "--config.studies=table9", f"--config.workdir={tmp_path / 'run'}"],
      capture_output=True, text=True, timeout=300, cwd=REPO)
  assert result.returncode == 2
  assert result.stderr.strip().splitlines() == [
      "[exploratory] error: unknown study 'table9'; valid studies: table1, table2, fig6 "
      "(--debug shows the traceback)"]


@pytest.mark.slow   # ~22 s on CPU (the not-slow subset's 3-minute budget)
def test_the_train_step_learns_a_learnable_offset():
  data = fx.samples(n=48)
  config = estimation.model_config("conv3d_ts", fx.tiny_config("unused").model_overrides)
  model = error_estimators.build("conv3d_ts", config, fx.CLIP)
  tx = optax.adam(1e-2)
  state = estimation.init_state(model, tx, data.x[:1], seed=0)
  step = estimation.make_train_step(model, tx, seed=0)
  validate = estimation.make_validator(model, data.x, data.label, batch_size=16)
  before = validate(state.params)
  order = np.random.default_rng(0).permutation(np.tile(np.arange(48), 20)).reshape(-1, 16)
  batch_of = estimation.batch_source(data.x, data.label)
  for indices in order:
    state, loss = step(state, batch_of(indices))
    assert np.isfinite(float(loss))
  after = validate(state.params)
  assert before > 4.0 and after < 0.2 * before
  # validation is the MSE over every sample, deterministic, whatever the batch size
  prediction = model.apply(state.params, jnp.asarray(data.x))[0]
  want = float(jnp.mean((prediction - data.label) ** 2))
  assert validate(state.params) == pytest.approx(want, rel=1e-5)
  assert estimation.make_validator(model, data.x, data.label, 5)(state.params) == (
      pytest.approx(want, rel=1e-5))


@pytest.fixture(scope="module")
def straight_run(tmp_path_factory):
  tmp = tmp_path_factory.mktemp("straight")
  config = fx.tiny_config(str(tmp / "runs"), studies="", models="conv3d_ts,cnn_lstm_ae",
                          motions="press_tilt")
  data = {"press_tilt": fx.samples()}
  path = job.run_all(config, progress=False, load=fake_load(data))
  return config, data, path


@pytest.mark.slow   # the straight_run fixture trains two models: ~50 s with these tests
def test_training_writes_run_directories_and_a_report(straight_run):
  config, data, path = straight_run
  assert path == os.path.join(config.workdir, "report.md")
  for name in ("conv3d_ts-press_tilt-k2x4x6", "cnn_lstm_ae-press_tilt"):
    final = json.load(open(os.path.join(config.workdir, name, job.FINAL_METRICS)))
    assert final["step"] == 4 and final["best_step"] in (2, 4)
    assert final["train_samples"] + final["val_samples"] == 24 and final["val_samples"] == 4
    assert np.isfinite(final["val_mse"])
  train, val = estimation.split(data["press_tilt"].shape, 0.15, config.seed)
  label = data["press_tilt"].label
  assert final["mean_offset_mse"] == pytest.approx(
      np.mean((label[val] - label[train].mean(0)) ** 2))
  results = json.load(open(os.path.join(config.workdir, "results.json")))
  assert results["table1"]["press_tilt"]["conv3d_ts"] == pytest.approx(
      json.load(open(os.path.join(config.workdir, "conv3d_ts-press_tilt-k2x4x6",
                                  job.FINAL_METRICS)))["val_mse"])
  assert results["table1"]["press"]["conv3d_ts"] is None
  text = open(path).read()
  assert "cnn_lstm_ae-press_tilt" in text and "not measured (seed 7.394)" in text
  for png in ("tables.png", "fig6.png"):
    assert os.path.getsize(os.path.join(config.workdir, png)) > 1000


@pytest.mark.slow   # the straight_run fixture trains two models: ~50 s with these tests
def test_an_interrupted_and_resumed_run_equals_an_uninterrupted_one(tmp_path, straight_run):
  config, data, _ = straight_run
  resumed = fx.tiny_config(str(tmp_path / "runs"), studies="", models="conv3d_ts",
                           motions="press_tilt", steps=2)
  job.run_all(resumed, progress=False, load=fake_load(data))
  resumed.steps = 4
  job.run_all(resumed, progress=False, load=fake_load(data))
  name = "conv3d_ts-press_tilt-k2x4x6"
  for which in ("latest", "best"):
    want_step, want = supervised.restore_checkpoint(os.path.join(config.workdir, name), which)
    got_step, got = supervised.restore_checkpoint(os.path.join(resumed.workdir, name), which)
    assert got_step == want_step
    jax.tree.map(np.testing.assert_array_equal, got["params"], want["params"])
  # the report's training time counts both processes, more than the last one ran
  final = json.load(open(os.path.join(resumed.workdir, name, job.FINAL_METRICS)))
  assert final["train_seconds"] > final["seconds"]
  # a finished run is re-reported, not retrained
  before = os.path.getmtime(os.path.join(resumed.workdir, name, job.FINAL_METRICS))
  job.run_all(resumed, progress=False, load=fake_load(data))
  assert os.path.getmtime(os.path.join(resumed.workdir, name, job.FINAL_METRICS)) == before


@pytest.mark.slow   # the straight_run fixture trains two models: ~50 s with these tests
def test_a_workdir_of_another_model_config_is_refused(straight_run):
  config, data, _ = straight_run
  other = fx.tiny_config(config.workdir, studies="", models="cnn_lstm_ae", motions="press_tilt")
  other.model_overrides.lstm_hidden = 4
  with pytest.raises(ValueError, match="holds a run of another config: "
                                       "model_config.lstm_hidden: checkpoint 8, config 4"):
    job.run_all(other, progress=False, load=fake_load(data))


@pytest.mark.slow   # the straight_run fixture trains two models: ~50 s with these tests
def test_the_predictor_averages_the_checkpoints_outputs(straight_run):
  config, data, _ = straight_run
  workdir = os.path.join(config.workdir, "cnn_lstm_ae-press_tilt")
  params = exploratory_checkpoints.load_checkpoints(workdir)
  x = data["press_tilt"].x[:3]
  saved = json.load(open(os.path.join(workdir, "config.json")))
  model = error_estimators.build("cnn_lstm_ae", estimation.model_config(
      "cnn_lstm_ae", config.model_overrides))
  first = model.apply(params[0], x)[0]
  extra = model.init(jax.random.PRNGKey(7), x)   # another checkpoint, far from the first
  second = model.apply(extra, x)[0]
  assert saved["model"] == "cnn_lstm_ae" and not np.allclose(first, second, atol=1e-3)
  predict = estimation.make_predictor([params[0], extra], "cnn_lstm_ae",
                                      estimation.model_config("cnn_lstm_ae",
                                                              config.model_overrides))
  np.testing.assert_allclose(predict(x), (first + second) / 2, rtol=1e-5, atol=1e-6)
  # the online loop's entry: the run directory's best and latest checkpoints, averaged
  loaded = exploratory_checkpoints.load_predictor(workdir)
  want = np.mean([model.apply(p, x)[0] for p in params], axis=0)
  np.testing.assert_allclose(loaded(x), want, rtol=1e-5, atol=1e-6)
  assert loaded(x).shape == (3, 2)


def _hand_made(config, values: dict) -> dict:
  """run name -> final metrics of the (model, motion, kernel) -> val_mse in `values`."""
  out = {}
  for (model, motion, kernel), v in values.items():
    name = estimation.RunSpec(model, motion, kernel).name
    out[name] = {"run": name, "model": model, "motion": motion, "kernel": kernel,
                 "val_mse": v, "final_val_mse": v, "best_step": 4, "step": 4,
                 "mean_offset_mse": 8.0, "batch_size": 4,
                 "train_samples": 20, "val_samples": 4, "seconds": 1.0, "device": "cpu"}
  return out


def test_report_verdicts_on_hand_made_results(tmp_path):
  config = fx.tiny_config(str(tmp_path / "report"))
  k = (2, 4, 6)
  values = {("conv3d_ts", "press_tilt", k): 4.0, ("cnn_lstm", "press_tilt", None): 6.0,
            ("cnn_lstm_ae", "press_tilt", None): 5.5, ("conv3d_ts", "press", k): 6.5,
            ("cnn_lstm", "press", None): 7.0, ("cnn_lstm_ae", "press", None): 6.0,
            ("conv3d_temporal", "press_tilt", k): 4.2, ("conv3d_spatial", "press_tilt", k): 3.9}
  for h in (1, 2, 4):                      # the loss falls with h*w, but for one kernel
    for w in (1, 2, 3, 6):
      if (h, w) != (4, 6):
        values[("conv3d_ts", "press_tilt", (2, h, w))] = 8.0 - 0.15 * h * w
  values[("conv3d_ts", "press_tilt", (1, 4, 6))] = 5.0
  values[("conv3d_ts", "press_tilt", (4, 4, 6))] = 3.0   # best at the largest d
  verdicts = dict(report.orderings(report.tables(config, _hand_made(config, values))))
  pressing, proposed = (f"Table I: Conv3D-TS is below both CNN-LSTM baselines ({m})"
                        for m in ("parallel pressing motion", "proposed motion"))
  assert verdicts[proposed] == "holds"
  assert verdicts[pressing] == ("does not hold: Conv3D-TS 6.500 is not below CNN-LSTM-AE "
                                "6.000 mm^2")
  assert verdicts["Table I: the proposed motion is below parallel pressing (CNN-LSTM)"] == (
      "holds")
  # Conv3D alone was not run: every Table II ordering that needs it is not measured
  assert verdicts["Table II: the full Conv3D-TS is at or below every ablation"] == "not measured"
  assert verdicts["Table II: Conv3D-spatial transformer is below Conv3D alone"] == "not measured"
  assert verdicts["Fig. 6: the loss falls as the receptive area h*w grows"].startswith(
      "holds (Spearman rho = -")
  assert verdicts["Fig. 6: the best depth d lies inside the sweep"] == (
      "does not hold: the best d = 4 (3.000 mm^2) is the largest swept")
  assert verdicts["Fig. 6: the best depth is d = 150"] == (
      "not measured (d = 150 was not measured)")
  path = report.write_report(config, _hand_made(config, values))
  text = open(path).read()
  assert "| Validation MSE (mm^2) | not measured (seed 6.014) | 4.200 (seed 4.246)" in text
  assert "- Table I: Conv3D-TS is below both CNN-LSTM baselines (parallel pressing motion): " \
         "**does not hold: Conv3D-TS 6.500 is not below CNN-LSTM-AE 6.000 mm^2**" in text
  saved = json.load(open(os.path.join(config.workdir, "results.json")))
  assert saved["table2"]["conv3d"] is None and saved["seed"]["table2"]["conv3d"] == 6.014
  assert {"ordering": "Table II: the full Conv3D-TS is at or below every ablation",
          "verdict": "not measured"} in saved["orderings"]


def test_receptive_area_that_does_not_help_fails_plainly():
  area = [(1, 1, 3.0), (2, 3, 4.0), (4, 6, 5.0)]
  assert report.area_verdict(area) == ("does not hold: Spearman rho = +1.00 over 3 kernels, "
                                       "the loss does not fall as h*w grows")
  assert report.area_verdict([(1, 1, 3.0), (2, 3, None)]).startswith("not measured")
  assert report.seed_depth_verdict([(75, 4.3), (150, 4.1), (250, 4.5)]) == "holds (4.100 mm^2)"
  assert report.inner_depth_verdict([(75, 4.3), (150, 4.1), (250, 4.5)]) == (
      "holds (best d = 150, 4.100 mm^2)")


@pytest.mark.slow
def test_the_cli_trains_table_one_on_a_generated_dataset_and_resumes(tmp_path, monkeypatch):
  """Both motions' datasets written by `exploration.generate` (one shape, 24-step clips):
  pressing rolled out in the env (a minute's compile on 2 cores), press-and-tilt from
  synthetic rollouts of the env's shapes (test_exploratory_insertion rolls it out). Table
  I trained by the CLI, then the same command again: every run finished, only re-reported."""
  from mjx_tactile.datasets import exploration
  fx.synthetic_rollouts(monkeypatch)
  data = str(tmp_path / "data")
  exploration.generate(data, 8, estimation.MOTIONS, ("cube",), batch=8, seed=0, overrides={},
                       expert_overrides={"sample_steps": 24, "press_max_steps": 8,
                                         "tilt_steps": 16}, progress=False)
  workdir = str(tmp_path / "runs")
  command = [sys.executable, "-m", "train.exploratory", "--config=configs/exploratory.py",
             f"--config.data_dir={data}", f"--config.workdir={workdir}",
             "--config.studies=table1", "--config.model_overrides.kernel=(4, 4, 6)",
             "--config.steps=4", "--config.batch_size=4",
             "--config.validate_every=2", "--config.checkpoint_every=2"]
  # the session's compilation cache: the press runs load the programs of the press_tilt
  # runs (the same clip shapes) instead of compiling them again
  env = dict(os.environ, JAX_COMPILATION_CACHE_DIR=jax.config.jax_compilation_cache_dir,
             JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="1")
  first = subprocess.run(command, capture_output=True, text=True, timeout=600, cwd=REPO,
                         env=env)
  assert first.returncode == 0, first.stderr
  results = json.load(open(os.path.join(workdir, "results.json")))
  for motion in estimation.MOTIONS:
    for model in estimation.TABLE_I_MODELS:
      assert np.isfinite(results["table1"][motion][model])
  assert results["runs"]["conv3d_ts-press_tilt-k4x4x6"]["val_samples"] == 1
  verdicts = {o["ordering"]: o["verdict"] for o in results["orderings"]}
  assert verdicts["Table I: the proposed motion is below parallel pressing (Conv3D-TS)"] != (
      "not measured")
  assert verdicts["Table II: the full Conv3D-TS is at or below every ablation"] == "not measured"
  final = os.path.join(workdir, "cnn_lstm-press", job.FINAL_METRICS)
  before = os.path.getmtime(final)
  again = subprocess.run(command, capture_output=True, text=True, timeout=600, cwd=REPO,
                         env=env)
  assert again.returncode == 0, again.stderr
  assert os.path.getmtime(final) == before
  assert "report:" in again.stdout
