"""train.supervised on linear regression with SGD: exact resume, the best checkpoint against
a NumPy trace of the same run, a NaN loss, and the preprocessing that travels with the
params."""

import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from flax import struct
from ml_collections import config_dict

from train import supervised

N, BATCH, STEPS, LR = 32, 8, 16, 0.03
W_TRAIN, W_VAL = np.array([1.0, 1.0]), np.array([1.0, 0.0])


@struct.dataclass
class State:
  step: jax.Array
  params: dict
  opt_state: optax.OptState


def _data():
  rng = np.random.default_rng(0)
  x, x_val = rng.normal(size=(N, 2)), rng.normal(size=(16, 2))
  # validation targets off the training ones: the SGD path passes nearest to them midway,
  # so the validation loss falls, then rises, and the best step is an inner one
  return (x.astype(np.float32), (x @ W_TRAIN).astype(np.float32), x_val.astype(np.float32),
          (x_val @ W_VAL).astype(np.float32))


def _config(**kwargs):
  return config_dict.create(seed=3, log_every=1, validate_every=2, checkpoint_every=4,
                            keep_checkpoints=2, **kwargs)


@pytest.fixture(scope="module")
def problem():
  x, y, x_val, y_val = _data()
  tx = optax.sgd(LR)

  def make_step(nan_at: int):
    @jax.jit
    def train_step(state, batch):
      bx, by = batch
      loss, grads = jax.value_and_grad(
          lambda p: jnp.mean((bx @ p["w"] - by) ** 2))(state.params)
      updates, opt_state = tx.update(grads, state.opt_state)
      params = optax.apply_updates(state.params, updates)
      bad = state.step == nan_at
      params = jax.tree.map(lambda p: jnp.where(bad, jnp.nan, p), params)
      return State(state.step + 1, params, opt_state), jnp.where(bad, jnp.nan, loss)
    return train_step

  val = jax.jit(lambda p: jnp.mean((x_val @ p["w"] - y_val) ** 2))
  params = {"w": jnp.zeros(2, jnp.float32)}
  init = State(jnp.zeros((), jnp.int32), params, tx.init(params))
  return dict(x=x, y=y, x_val=x_val, y_val=y_val, init=init, step=make_step(-1),
              nan_step=make_step(9), validate=lambda s: val(s.params))


def _fit(problem, workdir, train_step=None, batch_of=None, config=None):
  config = config or _config()
  run = supervised.open_run(str(workdir), config, ("seed",), validation=True)
  x, y = problem["x"], problem["y"]
  try:
    return supervised.fit(
        run, problem["init"], train_step or problem["step"],
        batch_of or (lambda i: (x[i], y[i])), num_samples=N, batch_size=BATCH,
        total_steps=STEPS, config=config, validate=problem["validate"], job="test",
        desc="test", progress=False)
  finally:
    run.close()


def _numpy_trace(problem, seed=3):
  """(params [STEPS + 1, 2] after each step, validation loss by validated step), float64."""
  x, y, x_val, y_val = (problem[k].astype(np.float64) for k in ("x", "y", "x_val", "y_val"))
  w, trace, val = np.zeros(2), [np.zeros(2)], {}
  for step in range(STEPS):
    epoch, i = divmod(step, N // BATCH)
    index = np.random.default_rng([seed, epoch]).permutation(N)[i * BATCH:(i + 1) * BATCH]
    w = w - LR * 2.0 / BATCH * x[index].T @ (x[index] @ w - y[index])
    trace.append(w)
    if (step + 1) % 2 == 0:
      val[step + 1] = np.mean((x_val @ w - y_val) ** 2)
  return np.array(trace), val


def test_interrupted_and_resumed_run_equals_an_uninterrupted_one(problem, tmp_path):
  full = _fit(problem, tmp_path / "a")
  calls = []

  def interrupted(i):
    calls.append(i)
    if len(calls) == 7:   # step 6 was validated and saved as the best, past checkpoint 4
      raise KeyboardInterrupt
    return problem["x"][i], problem["y"][i]

  with pytest.raises(KeyboardInterrupt):
    _fit(problem, tmp_path / "b", batch_of=interrupted)
  assert sorted(os.listdir(tmp_path / "b" / "checkpoints")) == ["4"]
  assert supervised.restore_checkpoint(str(tmp_path / "b"), "best")[0] == 6
  resumed = _fit(problem, tmp_path / "b")
  assert int(resumed.state.step) == int(full.state.step) == STEPS
  for a, b in zip(jax.tree.leaves(full.state), jax.tree.leaves(resumed.state)):
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
  assert (resumed.train_loss, resumed.val_loss) == (full.train_loss, full.val_loss)
  assert (resumed.best_step, resumed.best_val_loss) == (full.best_step, full.best_val_loss)
  _, best_a = supervised.restore_checkpoint(str(tmp_path / "a"), "best")
  _, best_b = supervised.restore_checkpoint(str(tmp_path / "b"), "best")
  np.testing.assert_array_equal(best_a["params"]["w"], best_b["params"]["w"])


def test_a_finished_run_resumed_reads_its_validation_loss_back_without_validating(problem,
                                                                                tmp_path):
  full = _fit(problem, tmp_path)
  assert set(full.timing) == {"train_s", "validation_s", "checkpoint_s"}
  assert all(v > 0 for v in full.timing.values())
  calls = []
  counted = dict(problem, validate=lambda s: calls.append(1) or problem["validate"](s))
  again = _fit(counted, tmp_path)
  assert calls == [] and again.val_loss == full.val_loss
  assert again.timing == {"train_s": 0.0, "validation_s": 0.0, "checkpoint_s": 0.0}


def test_best_checkpoint_has_the_lowest_validation_loss(problem, tmp_path):
  out = _fit(problem, tmp_path)
  trace, val = _numpy_trace(problem)
  best = min(val, key=val.get)
  assert 2 < best < STEPS   # the trace has an inner minimum, so "best" is not "latest"
  assert out.best_step == best
  np.testing.assert_allclose(out.best_val_loss, val[best], rtol=1e-4)
  step, state = supervised.restore_checkpoint(str(tmp_path), "best")
  assert step == best == int(state["step"])
  np.testing.assert_allclose(state["params"]["w"], trace[best], rtol=1e-5)
  np.testing.assert_allclose(problem["validate"](State(**state)), val[best], rtol=1e-4)
  # the latest checkpoints are kept apart, the last two
  assert sorted(map(int, os.listdir(tmp_path / "checkpoints"))) == [12, 16]
  _, latest = supervised.restore_checkpoint(str(tmp_path))
  np.testing.assert_allclose(latest["params"]["w"], trace[STEPS], rtol=1e-5)
  rows = open(tmp_path / "metrics.csv").read().splitlines()
  assert rows[0] == "step,epoch,train_loss,val_loss,seconds"
  logged = {int(r.split(",")[0]): float(r.split(",")[3]) for r in rows[1:] if r.split(",")[3]}
  np.testing.assert_allclose([logged[k] for k in val], list(val.values()), rtol=1e-4)


def test_nan_loss_stops_the_run_and_keeps_the_last_good_checkpoint(problem, tmp_path):
  with pytest.raises(FloatingPointError, match=r"at step 9; the last good checkpoint \(step 8\)"):
    _fit(problem, tmp_path, train_step=problem["nan_step"])
  assert sorted(map(int, os.listdir(tmp_path / "checkpoints"))) == [4, 8]
  step, state = supervised.restore_checkpoint(str(tmp_path))
  assert step == 8 and np.isfinite(state["params"]["w"]).all()
  best, _ = supervised.restore_checkpoint(str(tmp_path), "best")
  assert best <= 8


def test_a_nan_between_logged_steps_is_caught_one_step_later_by_its_own_step(problem,
                                                                            tmp_path):
  # step 9 (done 10) is neither logged, validated nor saved: its loss is read while step
  # 10 runs, and the run stops naming step 9 before anything of step 10 is written
  config = _config()
  config.update(log_every=7, validate_every=4, checkpoint_every=4)
  with pytest.raises(FloatingPointError, match=r"at step 9; the last good checkpoint \(step 8\)"):
    _fit(problem, tmp_path, train_step=problem["nan_step"], config=config)
  assert sorted(map(int, os.listdir(tmp_path / "checkpoints"))) == [4, 8]
  logged = [int(r.split(",")[0]) for r in open(tmp_path / "metrics.csv").read().splitlines()[1:]]
  assert logged == [4, 7, 8]


def test_preprocessing_is_loaded_back_equal_and_other_data_is_refused(tmp_path):
  config = _config()
  arrays = {"taxels.mean": np.arange(6, dtype=np.float32).reshape(2, 3),
            "taxels.std": np.full(3, 1e-6, np.float32), "scale": np.float64(0.25)}
  run = supervised.open_run(str(tmp_path), config, ("seed",), validation=False)
  supervised.save_preprocessing(run, arrays)
  supervised.save_preprocessing(run, dict(arrays))   # a resumed run with the same data
  run.close()
  loaded = supervised.load_preprocessing(str(tmp_path))
  assert sorted(loaded) == sorted(arrays)
  for k, v in arrays.items():
    assert loaded[k].dtype == np.asarray(v).dtype and loaded[k].shape == np.shape(v)
    np.testing.assert_array_equal(loaded[k], v)
  run = supervised.open_run(str(tmp_path), config, ("seed",), validation=False)
  with pytest.raises(ValueError, match=r"other preprocessing \(taxels.std differ"):
    supervised.save_preprocessing(run, {**arrays, "taxels.std": np.ones(3, np.float32)})
  with pytest.raises(FileNotFoundError, match="no preprocessing.npz"):
    supervised.load_preprocessing(str(tmp_path / "elsewhere"))


def test_training_seconds_add_every_process_up_to_the_checkpoint_resumed(problem, tmp_path):
  """A run cut after checkpoint 4 (its process started 100 s before), resumed by another
  (started 5 s before): 100 + its part up to checkpoint 4, plus the second's 5 + its own
  steps. Two calls of one process (one `started`, as train.act's evaluation loop makes)
  count its time once."""
  x, y = problem["x"], problem["y"]
  calls = []

  def interrupted(i):
    calls.append(i)
    if len(calls) == 6:
      raise KeyboardInterrupt
    return x[i], y[i]

  def fit(workdir, total, started, batch_of=lambda i: (x[i], y[i])):
    run = supervised.open_run(str(workdir), _config(), ("seed",), validation=True)
    try:
      return supervised.fit(run, problem["init"], problem["step"], batch_of, num_samples=N,
                            batch_size=BATCH, total_steps=total, config=_config(),
                            validate=problem["validate"], job="test", desc="test",
                            progress=False, started=started)
    finally:
      run.close()

  t = time.perf_counter()
  with pytest.raises(KeyboardInterrupt):
    fit(tmp_path / "a", STEPS, t - 100.0, interrupted)
  first_part = json.load(open(tmp_path / "a" / "training_seconds.json"))["4"]["seconds"]
  assert 100.0 <= first_part < 100.0 + (time.perf_counter() - t)
  t2 = time.perf_counter()
  out = fit(tmp_path / "a", STEPS, t2 - 5.0)
  assert first_part + 5.0 <= out.train_seconds <= first_part + 5.0 + (time.perf_counter() - t2)
  # one process, two calls with the same start: 2 s before it, then the rest
  t3 = time.perf_counter()
  fit(tmp_path / "b", 4, t3 - 2.0)
  out = fit(tmp_path / "b", STEPS, t3 - 2.0)
  assert 2.0 <= out.train_seconds <= 2.0 + (time.perf_counter() - t3)
