"""One supervised-training loop, shared by every Flax job (masked encoder, BYOL, and the
policies to come). A job supplies its state, its jitted `train_step(state, batch) ->
(state, loss)`, its data (`batch_of(indices) -> batch`) and optionally `validate(state) ->
float`; `fit` runs the epochs in a `RunDirectory`.

Beside the run directory's config.json, metrics.csv, TensorBoard events and latest-N
checkpoints (`checkpoints/`), a supervised run holds:
- `best/`: the checkpoint of the lowest validation loss so far, apart from the latest N;
- `preprocessing.npz`: the statistics the inputs were normalised with, so that the params
  are never used with other ones (`save_preprocessing`, `load_preprocessing`).

Resume is exact: params, optimizer state and step come from the latest checkpoint and the
data order is a function of (seed, epoch), so a resumed run equals an uninterrupted one
bit for bit (random keys must be functions of (seed, step), as the jobs' are).
"""

import math
import os
import time
from typing import Any, Callable, NamedTuple

import jax
import numpy as np
import orbax.checkpoint as ocp
from jax.sharding import SingleDeviceSharding
from ml_collections import config_dict
from tqdm import tqdm

from core import files
from train import data_parallel
from train.run_directory import RunDirectory

PREPROCESSING = "preprocessing.npz"
LATEST, BEST = "checkpoints", "best"


class Outcome(NamedTuple):
  state: Any                   # after the last step
  train_loss: float            # the last step's; nan when no step ran (the run had finished)
  val_loss: float | None       # validation loss of `state`; None without `validate`
  best_step: int | None        # step of the best checkpoint; None without `validate`
  best_val_loss: float | None
  # seconds this call spent in the train steps (with batch building), validation and
  # checkpoint writes (latest and best)
  timing: dict | None = None
  # wall seconds of training to this state, over every process that trained the run (each
  # from its `started`), as recorded with the checkpoint each resume went on from
  train_seconds: float | None = None


def open_run(workdir: str, config: config_dict.ConfigDict, fixed: tuple[str, ...],
             validation: bool) -> RunDirectory:
  """The run directory of a supervised job (`config.keep_checkpoints` latest checkpoints);
  refuses a workdir whose config differs in a `fixed` key."""
  columns = ("epoch", "train_loss") + (("val_loss",) if validation else ()) + ("seconds",)
  return RunDirectory(workdir, config, fixed, config.keep_checkpoints, columns)


class BestCheckpoint:
  """The checkpoint of the lowest validation loss, in `workdir/best`, with its loss stored
  beside it by orbax, so that a resumed run compares against the right value."""

  def __init__(self, workdir: str):
    self.manager = ocp.CheckpointManager(
        os.path.join(workdir, BEST),
        options=ocp.CheckpointManagerOptions(max_to_keep=1, create=True, best_mode="min",
                                             best_fn=lambda metrics: metrics["val_loss"]))
    self.step = self.manager.best_step()
    self.val_loss = (math.inf if self.step is None
                     else float(self.manager.metrics(self.step)["val_loss"]))

  def offer(self, step: int, state, val_loss: float) -> bool:
    """Saves `state` if `val_loss` is lower than the best so far (never a NaN); a resumed
    run that validates a step again finds the same loss, not a lower one, and saves nothing."""
    if not val_loss < self.val_loss:
      return False
    self.manager.save(step, args=ocp.args.StandardSave(state), metrics={"val_loss": val_loss})
    self.step, self.val_loss = step, val_loss
    return True

  def close(self) -> None:
    self.manager.wait_until_finished()
    self.manager.close()


def fit(run: RunDirectory, state, train_step: Callable, batch_of: Callable, *,
        num_samples: int, batch_size: int, total_steps: int, config: config_dict.ConfigDict,
        validate: Callable | None = None, job: str, desc: str, progress: bool = True,
        started: float | None = None) -> Outcome:
  """Trains `state` (a pytree with a scalar `step`) from its latest checkpoint in `run`, if
  any, to `total_steps`, over epochs of num_samples // batch_size steps, each a fresh
  permutation of the sample indices seeded by (config.seed, epoch).

  Each step is `train_step(state, batch_of(indices [batch_size]))`, the batch split over
  the devices and the state replicated. Every `config.log_every` steps the loss is logged;
  every `config.validate_every` steps `validate(state)` is, and a lower one saved as the
  best checkpoint; every `config.checkpoint_every` steps the state is saved; all three at
  the last step. A non-finite loss stops the run (FloatingPointError), keeping the last
  good checkpoint; a step's loss is read while the next step runs, and before anything of
  its step is written. The logged `seconds` count from `started` (a perf_counter time;
  default now); so does `Outcome.train_seconds`, which adds the part of every earlier
  process up to the checkpoint this one resumed from. Closing `run` is the caller's, after
  it has written its results."""
  t0 = time.perf_counter() if started is None else started
  mesh = data_parallel.data_mesh()
  data_parallel.check_batch(batch_size, mesh)
  state, resumed = run.restore_or(state)
  # the training seconds of earlier processes: a checkpoint's record holds the total and,
  # for a later call of the same process (same `started`), the part before it
  process = f"{os.getpid()}:{t0!r}"
  record = run.seconds_record(int(state.step)) if resumed else None
  before = 0.0 if record is None else (
      record["before"] if record["process"] == process else record["seconds"])
  if resumed:
    print(f"[{job}] resumed from step {int(state.step)}")
  state = data_parallel.replicate(state, mesh)
  best = BestCheckpoint(run.workdir) if validate else None
  steps_per_epoch = num_samples // batch_size
  bar = tqdm(total=total_steps, initial=int(state.step), desc=desc, unit="step",
             disable=not progress)
  loss, val_loss, validated, pending = float("nan"), None, None, None
  order_epoch, order = None, None
  timing = {"train_s": 0.0, "validation_s": 0.0, "checkpoint_s": 0.0}
  first_step = int(state.step)
  try:
    for step in range(int(state.step), total_steps):
      epoch, i = divmod(step, steps_per_epoch)
      if epoch != order_epoch:
        order_epoch = epoch
        order = np.random.default_rng([config.seed, epoch]).permutation(num_samples)
      t_step = time.perf_counter()
      batch = data_parallel.shard_batch(batch_of(order[i * batch_size:(i + 1) * batch_size]),
                                        mesh)
      state, step_loss = train_step(state, batch)
      if pending is not None:
        # the previous step's loss, read while this step runs: reading each step's own
        # loss would leave the device idle while the host builds the next batch
        loss = float(pending[1])
        run.check_finite(loss, pending[0])
      pending = (step, step_loss)
      done = step + 1
      last = done == total_steps
      validating = validate and (done % config.validate_every == 0 or last)
      logging = validating or done % config.log_every == 0 or last
      saving = done % config.checkpoint_every == 0 or last
      if logging or saving:   # nothing of a step is written before its loss is checked
        loss, pending = float(step_loss), None
        run.check_finite(loss, step)
      timing["train_s"] += time.perf_counter() - t_step
      scalars = {}
      if validating:
        t_val = time.perf_counter()
        val_loss, validated = float(validate(state)), done
        timing["validation_s"] += time.perf_counter() - t_val
        t_save = time.perf_counter()
        best.offer(done, state, val_loss)
        timing["checkpoint_s"] += time.perf_counter() - t_save
        scalars["val_loss"] = val_loss
      if logging:
        run.log(done, epoch=epoch, train_loss=loss, seconds=time.perf_counter() - t0, **scalars)
        bar.set_postfix(loss=f"{loss:.4f}")
      if saving:
        t_save = time.perf_counter()
        run.record_seconds(done, {"seconds": before + t_save - t0, "before": before,
                                  "process": process})
        run.save(done, state)
        timing["checkpoint_s"] += time.perf_counter() - t_save
      bar.update(1)
    if validate and validated != int(state.step):   # a finished run, resumed: nothing ran
      val_loss = run.logged(int(state.step), "val_loss")   # saves a compile where logged
      if val_loss is None:
        val_loss = float(validate(state))
  finally:
    bar.close()
    if best:
      best.close()
  ran = int(state.step) - first_step
  train_seconds = before + (time.perf_counter() - t0 if ran else 0.0)
  if ran:
    print(f"[{job}] {ran} steps: {timing['train_s']:.1f} s training (the first step's "
          f"compile included), {timing['validation_s']:.1f} s validating, "
          f"{timing['checkpoint_s']:.1f} s writing checkpoints")
  return Outcome(state, loss, val_loss, best.step if best else None,
                 best.val_loss if best and math.isfinite(best.val_loss) else None, timing,
                 train_seconds)


def restore_checkpoint(workdir: str, which: str = "latest") -> tuple[int, dict]:
  """(step, state as nested dicts and lists of arrays) of a run's latest or best
  checkpoint, onto this process's first device whatever devices saved it."""
  if which not in ("latest", "best"):
    raise ValueError(f"which must be 'latest' or 'best', got {which!r}")
  directory = os.path.join(os.path.abspath(workdir), LATEST if which == "latest" else BEST)
  if not os.path.isdir(directory):
    raise FileNotFoundError(f"no {which} checkpoint in {workdir}; train it first (with the "
                            "job that wrote its config.json)")
  manager = ocp.CheckpointManager(directory, item_handlers=ocp.StandardCheckpointHandler())
  step = manager.latest_step()
  if step is None:
    raise FileNotFoundError(f"no {which} checkpoint in {workdir}; train it first (with the "
                            "job that wrote its config.json)")
  device = SingleDeviceSharding(jax.local_devices()[0])
  target = jax.tree.map(lambda m: jax.ShapeDtypeStruct(m.shape, m.dtype, sharding=device),
                        manager.item_metadata(step).tree)
  state = manager.restore(step, args=ocp.args.StandardRestore(target))
  manager.close()
  return step, state


def save_preprocessing(run: RunDirectory, arrays: dict[str, np.ndarray]) -> None:
  """Writes `arrays` (name -> array) to the run's preprocessing.npz, atomically. A resumed
  run whose data gives other values is refused: its params were trained on the saved ones."""
  path = os.path.join(run.workdir, PREPROCESSING)
  if os.path.exists(path):
    saved = load_preprocessing(run.workdir)
    differ = [k for k in sorted(set(saved) | set(arrays))
              if k not in saved or k not in arrays or not np.array_equal(saved[k], arrays[k])]
    if differ:
      run.close()
      raise ValueError(f"{run.workdir} was trained with other preprocessing ({', '.join(differ)} "
                       f"differ from this data's): its dataset changed; train into another "
                       f"workdir or delete {run.workdir}")
    return
  with files.atomic_path(path) as tmp:
    with open(tmp, "wb") as f:
      np.savez(f, **arrays)


def load_preprocessing(workdir: str) -> dict[str, np.ndarray]:
  """The arrays `save_preprocessing` wrote into `workdir`."""
  path = os.path.join(os.path.abspath(workdir), PREPROCESSING)
  if not os.path.exists(path):
    raise FileNotFoundError(f"no {PREPROCESSING} in {workdir}; rerun its training job on this "
                            "workdir to write it (a finished run resumes without training)")
  with np.load(path) as saved:
    return {k: saved[k] for k in saved.files}
