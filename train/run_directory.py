"""A training run's directory: config.json, metrics.csv, TensorBoard events and orbax
checkpoints, with resume and a refusal to resume another config."""

import csv
import json
import math
import os
import time

import numpy as np
import orbax.checkpoint as ocp
from ml_collections import config_dict
from tqdm import tqdm

from core import dotted, files


def config_mismatches(saved: dict, config: config_dict.ConfigDict, fixed: tuple[str, ...],
                      saved_label: str = "checkpoint") -> list[str]:
  """'key: <saved_label> A, config B' for each dotted key under a `fixed` prefix whose
  value in `saved` (a config.json) differs from `config`'s."""
  old = dotted.flatten(saved)
  new = dotted.flatten(json.loads(json.dumps(config.to_dict(), default=list)))
  return [f"{k}: {saved_label} {old.get(k)!r}, config {new.get(k)!r}" for k in sorted(set(old) | set(new))
          if any(k == p or k.startswith(p + ".") for p in fixed) and old.get(k) != new.get(k)]


def finite_or_none(x) -> float | None:
  """JSON has no NaN: a resumed, already finished run has no last loss."""
  return float(x) if math.isfinite(float(x)) else None


class RunDirectory:
  """`workdir` of one run. `fixed` names the config keys (dotted prefixes) that must match
  a checkpoint's for it to be resumed, e.g. ("model", "batch_size")."""

  def __init__(self, workdir: str, config: config_dict.ConfigDict, fixed: tuple[str, ...],
               keep: int, columns: tuple[str, ...]):
    self.workdir = os.path.abspath(workdir)
    os.makedirs(self.workdir, exist_ok=True)
    self._check_resume(config, fixed)
    files.write_json(os.path.join(self.workdir, "config.json"), config.to_dict(), indent=2,
                     default=list)
    self.manager = ocp.CheckpointManager(
        os.path.join(self.workdir, "checkpoints"),
        options=ocp.CheckpointManagerOptions(max_to_keep=keep, create=True))
    from tensorboardX import SummaryWriter
    self._tb = SummaryWriter(os.path.join(self.workdir, "tensorboard"))
    path = os.path.join(self.workdir, "metrics.csv")
    new = not os.path.exists(path)
    self._csv_file = open(path, "a", newline="")
    self._csv = csv.writer(self._csv_file)
    self._columns = columns
    if new:
      self._csv.writerow(("step",) + columns)

  def _check_resume(self, config, fixed):
    path = os.path.join(self.workdir, "config.json")
    if not os.path.exists(path):
      return
    with open(path) as f:
      diffs = config_mismatches(json.load(f), config, fixed)
    if diffs:
      raise ValueError(f"{self.workdir} holds a checkpoint of another config: " + "; ".join(diffs))

  def restore_or(self, state):
    """The latest checkpoint restored into the structure of `state`, or `state` itself."""
    step = self.manager.latest_step()
    if step is None:
      return state, False
    return self.manager.restore(step, args=ocp.args.StandardRestore(state)), True

  def check_finite(self, loss: float, step: int) -> None:
    """Stop the run on a NaN or inf loss, keeping the last good checkpoint."""
    if not math.isfinite(loss):
      self.close()
      raise FloatingPointError(f"loss became {loss} at step {step}; the last good checkpoint "
                               f"(step {self.manager.latest_step()}) is kept in {self.workdir}")

  def save(self, step: int, state) -> None:
    self.manager.save(step, args=ocp.args.StandardSave(state))

  def log(self, step: int, **scalars) -> None:
    for k, v in scalars.items():
      if v != "":
        self._tb.add_scalar(k.replace("_", "/", 1), float(v), step)
    self._csv.writerow([step] + [scalars.get(c, "") for c in self._columns])
    self._csv_file.flush()

  def train_epochs(self, state, train_step, batch_of, *, num_samples: int, batch_size: int,
                   total_steps: int, config: config_dict.ConfigDict, desc: str,
                   progress: bool = True, extra_scalars=lambda state, done: {},
                   started: float | None = None):
    """Runs `train_step(state, batch_of(indices)) -> (state, loss)` from `state.step` to
    `total_steps` over epochs of a fresh permutation each (seeded by `config.seed` and the
    epoch, so a resumed run sees the batches it would have seen), logging every
    `config.log_every` steps (plus `extra_scalars(state, done)`), checkpointing every
    `config.checkpoint_every` and at the end, stopping on a non-finite loss. Returns
    (state, last loss). The logged `seconds` count from `started` (a perf_counter time;
    default now)."""
    steps_per_epoch = num_samples // batch_size
    t0 = time.perf_counter() if started is None else started
    bar = tqdm(total=total_steps, initial=int(state.step), desc=desc, unit="step",
               disable=not progress)
    loss = float("nan")
    order_epoch, order = None, None
    for step in range(int(state.step), total_steps):
      epoch, i = divmod(step, steps_per_epoch)
      if epoch != order_epoch:
        order_epoch, order = epoch, np.random.default_rng([config.seed, epoch]).permutation(num_samples)
      state, loss = train_step(state, batch_of(order[i * batch_size:(i + 1) * batch_size]))
      self.check_finite(float(loss), step)
      done = step + 1
      if done % config.log_every == 0 or done == total_steps:
        self.log(done, epoch=epoch, train_loss=float(loss), seconds=time.perf_counter() - t0,
                 **extra_scalars(state, done))
        bar.set_postfix(loss=f"{float(loss):.4f}")
      if done % config.checkpoint_every == 0 or done == total_steps:
        self.save(done, state)
      bar.update(1)
    bar.close()
    return state, loss

  def write_json(self, name: str, content: dict) -> None:
    files.write_json(os.path.join(self.workdir, name), content, indent=2)

  def close(self) -> None:
    self.manager.wait_until_finished()
    self._tb.close()
    self._csv_file.close()
