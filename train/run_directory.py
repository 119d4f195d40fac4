"""A training run's directory: config.json, metrics.csv, TensorBoard events and orbax
checkpoints, with resume and a refusal to resume another config."""

import csv
import json
import math
import os

import orbax.checkpoint as ocp
from ml_collections import config_dict


def _flatten(d: dict, prefix: str = "") -> dict:
  out = {}
  for k, v in d.items():
    if isinstance(v, dict):
      out.update(_flatten(v, f"{prefix}{k}."))
    else:
      out[f"{prefix}{k}"] = v
  return out


def config_mismatches(saved: dict, config: config_dict.ConfigDict, fixed: tuple[str, ...],
                      saved_label: str = "checkpoint") -> list[str]:
  """'key: <saved_label> A, config B' for each dotted key under a `fixed` prefix whose
  value in `saved` (a config.json) differs from `config`'s."""
  old = _flatten(saved)
  new = _flatten(json.loads(json.dumps(config.to_dict(), default=list)))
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
    tmp = os.path.join(self.workdir, "config.json.tmp")
    with open(tmp, "w") as f:
      json.dump(config.to_dict(), f, indent=2, default=list)
    os.replace(tmp, os.path.join(self.workdir, "config.json"))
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

  def write_json(self, name: str, content: dict) -> None:
    tmp = os.path.join(self.workdir, name + ".tmp")
    with open(tmp, "w") as f:
      json.dump(content, f, indent=2)
    os.replace(tmp, os.path.join(self.workdir, name))

  def close(self) -> None:
    self.manager.wait_until_finished()
    self._tb.close()
    self._csv_file.close()
