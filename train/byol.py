"""Train BYOL (tactile images) or BYOL-A (audio log-mel) encoders from scratch.

  python -m train.byol --config=configs/byol_tactile.py [--config.epochs=20]
  python -m train.byol --config=configs/byol_audio.py

Same run directory and exact resume as `train.masked_encoder`: params, target params,
optimizer state and step are checkpointed; augmentation keys are functions of
(seed, step) and the data order of (seed, epoch).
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
from models import byol
from train import data_parallel
from train.run_directory import RunDirectory, finite_or_none

FIXED_KEYS = ("modality", "model", "batch_size", "learning_rate", "seed", "pad")


@struct.dataclass
class TrainState:
  step: jax.Array
  online: dict
  target: dict
  opt_state: optax.OptState


def load_samples(config) -> np.ndarray:
  """Tactile images [N, H, W, 1] in [0, 1], or spectrograms [N, T, F], of every episode step."""
  if not os.path.isdir(config.data_dir):
    raise FileNotFoundError(
        f"no dataset at {config.data_dir}; create one with: python -m mjx_tactile.demos "
        f"--env PegInsertion --episodes 300 --out {config.data_dir}"
        + (" --set audio=true" if config.modality == "audio" else ""))
  key = (f"observations/tactile_image/{config.pad}" if config.modality == "tactile"
         else "observations/audio")
  samples = []
  for path in episode_files.episode_files(config.data_dir):
    arrays, _ = episode_files.read_episode(path)
    if key not in arrays:
      hint = " (record audio with --set audio=true)" if config.modality == "audio" else ""
      raise episode_files.EpisodeError(f"{path}: missing key /{key}{hint}")
    samples.append(arrays[key])
  if not samples:
    raise ValueError(f"{config.data_dir}: no episode files")
  x = np.concatenate(samples).astype(np.float32)
  return x[..., None] / 255.0 if config.modality == "tactile" else x


def train_and_evaluate(config: config_dict.ConfigDict, workdir: str | None = None,
                       progress: bool = True):
  """Train (or resume); returns (final metrics, TrainState)."""
  if config.modality not in ("tactile", "audio"):
    raise ValueError(f"modality must be 'tactile' or 'audio', got {config.modality!r}")
  t0 = time.perf_counter()
  data = load_samples(config)
  n = len(data)
  batch_size = min(config.batch_size, n)
  steps_per_epoch = n // batch_size
  total_steps = steps_per_epoch * config.epochs
  print(f"[byol] {config.modality}: {n} samples of {data.shape[1:]}, {total_steps} steps")
  stats = byol.AudioStats(mean=jnp.asarray(data.mean()), std=jnp.asarray(data.std() + 1e-6))
  model = byol.from_config(config.model)
  views = (byol.tactile_views if config.modality == "tactile"
           else lambda rng, x: byol.audio_views(rng, x, stats))
  sample = views(jax.random.PRNGKey(0), jnp.asarray(data[:batch_size]))[0]
  online = model.init(jax.random.PRNGKey(config.seed), sample)
  tx = optax.adam(config.learning_rate)
  state = TrainState(step=jnp.zeros((), jnp.int32), online=online, target=online,
                     opt_state=tx.init(online))
  run = RunDirectory(workdir or config.workdir, config, FIXED_KEYS, config.keep_checkpoints,
                     columns=("epoch", "train_loss", "seconds"))
  state, resumed = run.restore_or(state)
  if resumed:
    print(f"[byol] resumed from step {int(state.step)}")
  mesh = data_parallel.data_mesh()
  data_parallel.check_batch(batch_size, mesh)
  state = data_parallel.replicate(state, mesh)
  base = jax.random.PRNGKey(config.seed + 7)
  decay = config.model.ema_decay

  @jax.jit
  def train_step(state: TrainState, batch: jax.Array):
    v1, v2 = views(jax.random.fold_in(base, state.step), batch)
    loss, grads = jax.value_and_grad(
        lambda p: byol.byol_loss(model, p, state.target, v1, v2))(state.online)
    updates, opt_state = tx.update(grads, state.opt_state, state.online)
    online = optax.apply_updates(state.online, updates)
    return TrainState(step=state.step + 1, online=online,
                      target=byol.ema_update(state.target, online, decay),
                      opt_state=opt_state), loss

  state, loss = run.train_epochs(
      state, train_step,
      lambda indices: data_parallel.shard_batch(jnp.asarray(data[indices]), mesh),
      num_samples=n, batch_size=batch_size, total_steps=total_steps, config=config,
      desc=f"byol {config.modality}", progress=progress, started=t0)
  metrics = {"step": int(state.step), "train_loss": finite_or_none(loss), "seconds": time.perf_counter() - t0}
  run.write_json("final_metrics.json", metrics)
  run.close()
  print(f"[byol] done: {metrics}")
  return metrics, state


def main(argv):
  del argv
  from train import distributed
  distributed.maybe_initialize()
  train_and_evaluate(_CONFIG.value)


if __name__ == "__main__":
  from absl import app
  from ml_collections import config_flags
  _CONFIG = config_flags.DEFINE_config_file("config", "configs/byol_tactile.py")
  app.run(main)
