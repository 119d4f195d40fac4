"""A training run's directory: config.json, metrics.csv, TensorBoard events and orbax
checkpoints, with resume and a refusal to resume another config."""

import csv
import json
import math
import os

import jax
import numpy as np
import orbax.checkpoint as ocp
from ml_collections import config_dict

from core import dotted, files

# keys added to the jobs' configs after runs were made, with the value those runs had: an
# older config.json that lacks one still resumes (2026-12-24: the memory's pegs)
ADDED_KEYS = {"demos.peg_sizes": []}


def config_mismatches(saved: dict, config: config_dict.ConfigDict, fixed: tuple[str, ...],
                      saved_label: str = "checkpoint") -> list[str]:
  """'key: <saved_label> A, config B' for each dotted key under a `fixed` prefix whose
  value in `saved` (a config.json; an ADDED_KEYS key it lacks at its old value) differs
  from `config`'s."""
  new = dotted.flatten(json.loads(json.dumps(config.to_dict(), default=list)))
  old = {**{k: v for k, v in ADDED_KEYS.items() if k in new}, **dotted.flatten(saved)}
  return [f"{k}: {saved_label} {old.get(k)!r}, config {new.get(k)!r}"
          for k in sorted(set(old) | set(new))
          if any(k == p or k.startswith(p + ".") for p in fixed) and old.get(k) != new.get(k)]


def finite_or_none(x) -> float | None:
  """JSON has no NaN: a resumed, already finished run has no last loss."""
  return float(x) if math.isfinite(float(x)) else None


def claim(workdir: str, config: config_dict.ConfigDict, fixed: tuple[str, ...],
          saved_label: str = "checkpoint") -> None:
  """Make `workdir` the directory of a run of `config`: refuse (ValueError, naming every
  differing key) one whose config.json differs under the `fixed` keys, then write
  config.json."""
  os.makedirs(workdir, exist_ok=True)
  path = os.path.join(workdir, "config.json")
  if os.path.exists(path):
    diffs = config_mismatches(files.read_json(path), config, fixed, saved_label)
    if diffs:
      raise ValueError(f"{workdir} holds a run of another config: " + "; ".join(diffs))
  files.write_json(path, config.to_dict(), indent=2, default=list)


def restore_latest(directory: str, like) -> tuple[object, int | None]:
  """(the latest orbax checkpoint in `directory` restored into the structure of `like`,
  its step), or (`like`, None) where there is none."""
  if not os.path.isdir(directory):
    return like, None
  manager = ocp.CheckpointManager(os.path.abspath(directory))
  step = manager.latest_step()
  if step is None:
    return like, None
  return manager.restore(step, args=ocp.args.StandardRestore(like)), int(step)


TRAINING_SECONDS = "training_seconds.json"   # step -> seconds of training up to it


class RunDirectory:
  """`workdir` of one run. `fixed` names the config keys (dotted prefixes) that must match
  a checkpoint's for it to be resumed, e.g. ("model", "batch_size")."""

  def __init__(self, workdir: str, config: config_dict.ConfigDict, fixed: tuple[str, ...],
               keep: int, columns: tuple[str, ...], step_column: str = "step"):
    self.workdir = os.path.abspath(workdir)
    claim(self.workdir, config, fixed)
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
      self._csv.writerow((step_column,) + columns)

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

  def latest_step(self) -> int | None:
    return self.manager.latest_step()

  def save(self, step: int, state) -> None:
    """Checkpoint `state` at `step`; a state holding NaN or inf is refused
    (FloatingPointError), keeping the last good checkpoint."""
    if not all(np.isfinite(np.asarray(x)).all() for x in jax.tree.leaves(state)
               if np.issubdtype(np.asarray(x).dtype, np.inexact)):
      raise FloatingPointError(
          f"the state became non-finite at step {step}; the last good checkpoint (step "
          f"{self.manager.latest_step()}) is kept in {self.workdir}")
    self.manager.save(step, args=ocp.args.StandardSave(state), force=True)
    self.manager.wait_until_finished()

  def log_tensorboard(self, step: int, scalars: dict) -> None:
    """`scalars` to TensorBoard under their own names."""
    for k, v in scalars.items():
      self._tb.add_scalar(k, float(v), step)

  def log(self, step: int, tensorboard: bool = True, **scalars) -> None:
    """A metrics.csv row of `scalars` ("" for none), and with `tensorboard` each of them
    as a TensorBoard scalar (the first "_" of its name becomes "/": train_loss ->
    train/loss)."""
    for k, v in scalars.items():
      if v != "" and tensorboard:
        self._tb.add_scalar(k.replace("_", "/", 1), float(v), step)
    self._csv.writerow([step] + [scalars.get(c, "") for c in self._columns])
    self._csv_file.flush()

  def _column(self, column: str) -> list[tuple[str, str]] | None:
    """(step, value) of every metrics.csv row for `column`; None if it has no such column."""
    self._csv_file.flush()
    with open(self._csv_file.name, newline="") as f:
      rows = list(csv.reader(f))
    if column not in rows[0]:
      return None
    at = rows[0].index(column)
    return [(row[0], row[at]) for row in rows[1:] if row]

  def logged(self, step: int, column: str) -> float | None:
    """The last value metrics.csv holds for `column` at `step`; None if it holds none."""
    values = [float(v) for s, v in self._column(column) or () if s == str(step) and v != ""]
    return values[-1] if values else None

  def seconds_record(self, step: int) -> dict | None:
    """What `record_seconds` wrote with the checkpoint of `step`; None if nothing was."""
    path = os.path.join(self.workdir, TRAINING_SECONDS)
    if not os.path.exists(path):
      return None
    with open(path) as f:
      return json.load(f).get(str(step))

  def record_seconds(self, step: int, record: dict) -> None:
    """Keeps `record` (training seconds up to the checkpoint of `step`, and whose) for a
    resume to go on from; atomic, like every write of a run."""
    path = os.path.join(self.workdir, TRAINING_SECONDS)
    recorded = {}
    if os.path.exists(path):
      with open(path) as f:
        recorded = json.load(f)
    recorded[str(step)] = record
    self.write_json(TRAINING_SECONDS, recorded)

  def write_json(self, name: str, content: dict) -> None:
    files.write_json(os.path.join(self.workdir, name), content, indent=2)

  def close(self) -> None:
    self.manager.wait_until_finished()
    self._tb.close()
    self._csv_file.close()
