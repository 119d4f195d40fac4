"""Train TaMeSo-bot's masked trajectory encoder on recorded demonstrations.

  python -m train.masked_encoder --config=configs/masked_encoder.py --config.epochs=5

The run directory (`config.workdir`) holds config.json, metrics.csv, TensorBoard events
and orbax checkpoints. Rerunning with the same workdir resumes exactly: params, optimizer
state and step are restored, the mask and dropout keys are functions of (seed, step), and
the data order of (seed, epoch), so a resumed run equals an uninterrupted one bit for bit.
"""

import os
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct
from ml_collections import config_dict

from mjx_tactile.datasets import episodes as episode_files
from mjx_tactile.datasets import windows as window_files
from models import masked_trajectory_encoder as mte
from models import trajectory_windows
from train import data_parallel
from train.run_directory import RunDirectory, finite_or_none

FIXED_KEYS = ("model", "batch_size", "learning_rate", "seed", "pad", "train_fraction", "objective")
OBJECTIVES = ("masked", "autoencoder")


def _masks(objective: str, rng, b: int, h: int, max_mask: float):
  """(tokens hidden from the encoder, tokens the loss reconstructs), each [B, H, 10].
  "masked": TaMeSo-bot's random masking, the hidden tokens reconstructed; "autoencoder"
  (seed 001's "w/o masking"): nothing hidden, every token reconstructed."""
  if objective == "autoencoder":
    hidden = jnp.zeros((b, h, mte.TOKENS_PER_STEP), bool)
    return hidden, ~hidden
  mask, _ = mte.random_mask(rng, b, h, max_mask)
  return mask, mask


@struct.dataclass
class TrainState:
  step: jax.Array
  params: dict
  opt_state: optax.OptState


def _split(files: list[str], fraction: float, seed: int) -> tuple[list[str], list[str]]:
  order = np.random.default_rng(seed).permutation(len(files))
  n_train = max(1, int(round(fraction * len(files))))
  if n_train >= len(files):
    raise ValueError(f"train_fraction {fraction} leaves no validation episode out of {len(files)}")
  return [files[i] for i in sorted(order[:n_train])], [files[i] for i in sorted(order[n_train:])]


def make_train_step(model: mte.MaskedTrajectoryEncoder, tx, seed: int, max_mask: float,
                    objective: str = "masked"):
  base = jax.random.PRNGKey(seed)

  @jax.jit
  def train_step(state: TrainState, batch: mte.TrajectoryWindow):
    rng = jax.random.fold_in(base, state.step)
    k_mask, k_drop = jax.random.split(rng)
    b, h = batch.action.shape[:2]
    hidden, target = _masks(objective, k_mask, b, h, max_mask)

    def loss_fn(params):
      _, recon = model.apply(params, batch, hidden, deterministic=False, rngs={"dropout": k_drop})
      return mte.reconstruction_loss(batch, target, recon)

    loss, grads = jax.value_and_grad(loss_fn)(state.params)
    updates, opt_state = tx.update(grads, state.opt_state, state.params)
    params = optax.apply_updates(state.params, updates)
    return TrainState(step=state.step + 1, params=params, opt_state=opt_state), loss

  return train_step


def make_eval_step(model: mte.MaskedTrajectoryEncoder, seed: int, max_mask: float,
                   objective: str = "masked"):
  @jax.jit
  def eval_step(params, batch: mte.TrajectoryWindow, index: jax.Array):
    b, h = batch.action.shape[:2]
    rng = jax.random.fold_in(jax.random.PRNGKey(seed + 1), index)
    hidden, target = _masks(objective, rng, b, h, max_mask)
    _, recon = model.apply(params, batch, hidden, deterministic=True)
    return mte.reconstruction_loss(batch, target, recon)
  return eval_step


def train_and_evaluate(config: config_dict.ConfigDict, workdir: str | None = None,
                       progress: bool = True) -> dict:
  """Train (or resume) in `workdir`; returns (final metrics, TrainState)."""
  workdir = os.path.abspath(workdir or config.workdir)
  t0 = time.perf_counter()
  objective = config.get("objective", "masked")
  if objective not in OBJECTIVES:   # before anything is loaded or written to the workdir
    raise ValueError(f"objective must be one of {OBJECTIVES}, got {objective!r}")
  if not os.path.isdir(config.data_dir):
    raise FileNotFoundError(
        f"no dataset at {config.data_dir}; create one with: python -m mjx_tactile.demos "
        f"--env PegInsertion --episodes 300 --out {config.data_dir}")
  files = episode_files.episode_files(config.data_dir)
  if len(files) < 2:
    raise ValueError(f"{config.data_dir}: need at least 2 episodes (train and validation), got {len(files)}")
  train_files, val_files = _split(files, config.train_fraction, config.seed)
  window = config.model.window
  train = window_files.load_windows(train_files, window, config.pad)
  val = window_files.load_windows(val_files, window, config.pad)
  stats = trajectory_windows.normaliser(train)
  n_train = len(train["episode"])
  batch_size = min(config.batch_size, n_train)
  steps_per_epoch = n_train // batch_size
  total_steps = steps_per_epoch * config.epochs
  print(f"[masked_encoder] {len(train_files)} train / {len(val_files)} val episodes, "
        f"{n_train} train windows of {window}, {steps_per_epoch} steps per epoch, "
        f"{total_steps} steps ({time.perf_counter() - t0:.1f} s to load)")

  model = mte.from_config(config.model)
  tx = optax.adam(config.learning_rate)
  sample = trajectory_windows.as_batch(train, np.arange(batch_size), stats)
  params = model.init(jax.random.PRNGKey(config.seed), sample, mte.query_mask(batch_size, window))
  state = TrainState(step=jnp.zeros((), jnp.int32), params=params, opt_state=tx.init(params))

  run = RunDirectory(workdir, config, fixed=FIXED_KEYS, keep=config.keep_checkpoints,
                     columns=("epoch", "train_loss", "val_loss", "seconds"))
  state, resumed = run.restore_or(state)
  if resumed:
    print(f"[masked_encoder] resumed from step {int(state.step)}")
  mesh = data_parallel.data_mesh()
  data_parallel.check_batch(batch_size, mesh)
  state = data_parallel.replicate(state, mesh)
  train_step = make_train_step(model, tx, config.seed, config.model.max_mask_ratio, objective)
  eval_step = make_eval_step(model, config.seed, config.model.max_mask_ratio, objective)

  def validate(params) -> float:
    n_val = len(val["episode"])
    losses = [float(eval_step(params, trajectory_windows.as_batch(
        val, np.arange(s, min(s + batch_size, n_val)), stats), s))
        for s in range(0, n_val, batch_size)]
    return float(np.mean(losses))

  def periodic_val_loss(state, done) -> dict:
    due = done == total_steps or done % (config.log_every * 10) == 0
    return {"val_loss": validate(state.params) if due else ""}

  state, loss = run.train_epochs(
      state, train_step,
      lambda indices: data_parallel.shard_batch(
          trajectory_windows.as_batch(train, indices, stats), mesh),
      num_samples=n_train, batch_size=batch_size, total_steps=total_steps, config=config,
      desc="masked encoder", progress=progress, extra_scalars=periodic_val_loss, started=t0)
  metrics = {"step": int(state.step), "train_loss": finite_or_none(loss), "val_loss": validate(state.params),
             "seconds": time.perf_counter() - t0}
  run.write_json("final_metrics.json", metrics)
  run.close()
  print(f"[masked_encoder] done: {metrics}")
  return metrics, state


def main(argv):
  del argv
  from train import distributed
  distributed.maybe_initialize()
  train_and_evaluate(_CONFIG.value)


if __name__ == "__main__":
  from absl import app
  from ml_collections import config_flags
  _CONFIG = config_flags.DEFINE_config_file("config", "configs/masked_encoder.py")
  app.run(main)
