"""Where a train.vttb step goes, beside bench.vttb's bare update, on one recorded dataset:

  python -m bench.vttb_train_profile --data_dir data/contour_wipe [--size gpu] [--model vttb]

Prints ms per step, each the mean of --steps steps after two warm-up steps, for
1. bench.vttb's update (state donated, one fixed batch), synced once at the end;
2. the same, synced every step (`float(loss)`, as `supervised.fit` does);
3. train.vttb's `train_step` (augmentation, state not donated) on the fixed batch, synced;
4. the same with augmentation off;
5. train_step on a fresh `tasks.vttb.training_batch` each step (what fit runs);
6. training_batch alone (host indexing, transfer and the eager input scaling).
The device figure of record is train.vttb's own rate (NOTES.md, VTTB).
"""

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from configs import vttb as vttb_config
from mjx_tactile.datasets import histories
from models import vttb_registry
from tasks import vttb
from train import vttb as job


def ms_per_step(step_once, steps: int, sync_at_end=None) -> float:
  step_once()
  step_once()
  if sync_at_end:
    sync_at_end()
  t = time.perf_counter()
  for _ in range(steps):
    step_once()
  if sync_at_end:
    sync_at_end()
  return (time.perf_counter() - t) / steps * 1e3


def main(argv=None):
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--data_dir", required=True)
  parser.add_argument("--size", choices=("cpu", "gpu"), default="cpu")
  parser.add_argument("--model", default="vttb")
  parser.add_argument("--steps", type=int, default=50)
  args = parser.parse_args(argv)
  config = vttb_config.get_config(args.size)
  config.data_dir = args.data_dir
  model_config, name = config.model_config, args.model
  data = histories.load(config.data_dir, slice(None))
  part = sorted(set(data.part))[0]
  max_depth = job.eval_env(config, part).config.camera.max_depth
  norm = vttb.Normalization.from_arrays(vttb.statistics(data, config.stride))
  rng = np.random.default_rng(0)
  batch_of = lambda: vttb.training_batch(
      data, rng.integers(0, data.num_steps, config.batch_size), model_config.history,
      config.stride, max_depth, config.tactile_max_depth, norm)
  batch = batch_of()
  model = vttb_registry.make_policy_model(name, model_config)
  params = jax.jit(model.init)(jax.random.PRNGKey(0), batch)
  tx = optax.adam(config.learning_rate)
  print(f"device: {jax.devices()[0].device_kind} ({jax.default_backend()}); {name} at "
        f"--size {args.size}, batch {config.batch_size}, T = {model_config.history}, "
        f"{sum(x.size for x in jax.tree.leaves(params)) / 1e6:.1f}M params", flush=True)

  def bare(params, opt_state, batch, key):
    loss_fn = lambda p: vttb_registry.policy_loss(p, batch, key, name, model_config)
    (loss, _), grads = jax.value_and_grad(loss_fn, has_aux=True)(params)
    updates, opt_state = tx.update(grads, opt_state, params)
    return optax.apply_updates(params, updates), opt_state, loss

  bare = jax.jit(bare, donate_argnums=(0, 1))
  box = {"p": jax.tree.map(jnp.copy, params), "o": tx.init(params), "loss": None}

  def bare_step(sync: bool):
    def once():
      box["p"], box["o"], box["loss"] = bare(box["p"], box["o"], batch, jax.random.PRNGKey(1))
      if sync:
        float(box["loss"])
    return once

  rows = [("bench.vttb's update, synced at the end",
           ms_per_step(bare_step(False), args.steps, lambda: float(box["loss"]))),
          ("the same, synced every step", ms_per_step(bare_step(True), args.steps))]
  del box["p"], box["o"]
  no_augmentation = config.augmentation.copy_and_resolve_references()
  no_augmentation.update(shift_pad=0, hflip_prob=0.0, vflip_prob=0.0, rotate_prob=0.0)
  state = {"s": job.TrainState(jnp.zeros((), jnp.int32), params, tx.init(params))}

  def train_step(step_fn, fresh: bool):
    def once():
      state["s"], loss = step_fn(state["s"], batch_of() if fresh else batch)
      float(loss)
    return once

  augmented = job.make_train_step(name, model_config, config.augmentation, tx, 0)
  plain = job.make_train_step(name, model_config, no_augmentation, tx, 0)
  rows += [("train.vttb's train_step, fixed batch", ms_per_step(train_step(augmented, False),
                                                                args.steps)),
           ("  without augmentation", ms_per_step(train_step(plain, False), args.steps)),
           ("train_step on a fresh batch each step", ms_per_step(train_step(augmented, True),
                                                                 args.steps)),
           ("training_batch alone",
            ms_per_step(lambda: jax.block_until_ready(batch_of()), args.steps))]
  for label, ms in rows:
    print(f"{label}: {ms:.2f} ms/step ({1e3 / ms:.1f} steps/s)", flush=True)


if __name__ == "__main__":
  main()
