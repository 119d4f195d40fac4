"""Seed 002's speeds: the dataset's generation, the estimators' training, batched.

  python -m bench.exploratory [--batch 500] [--shapes cube cylinder elliptic hexagonal]
      [--train-batch 32] [--models conv3d_ts cnn_lstm cnn_lstm_ae] [--size gpu|cpu]

Prints the device; per shape the motion's compile time and its rollout of `--batch`
trials (episodes/s, physics steps/s); C MuJoCo stepping the first shape's scene on all
cores (the same physics and native tactile sensors, no controller) as the baseline; the
total for all shapes (the seed's ~2000 trials: 4 shapes x 500; goal on one GPU: under 2
minutes); the online loop's episodes/s with the oracle predictor; then per model the jitted
Adam update's train steps/s and samples/s at the clip length of `--size` (gpu: the seed's
750 steps), with `configs/exploratory.py`'s model sizes. Trials are rolled out but not
written (writing is `mjx_tactile.datasets.exploration`'s). `--size cpu` shrinks the motion
to the tests' 40-step sample.
"""

import argparse
import multiprocessing
import os
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import optax

import mjx_tactile
from configs import exploratory as exploratory_config
from mjx_tactile import envs
from mjx_tactile.experts import exploratory
from mjx_tactile.scenes import peg_insertion as scene
from models import error_estimators
from tasks import exploratory_estimation as estimation
from tasks import exploratory_online as online

CPU_ENV = {"scene.start_height": 0.003}
CPU_MOTION = {"sample_steps": 40, "press_max_steps": 10, "tilt_steps": 30, "settle_steps": 3,
              "approach_depth": 0.006}


def bench_generation(shape: str, batch: int, size: str) -> dict:
  motion = envs.apply_overrides(exploratory.default_config(),
                                CPU_MOTION if size == "cpu" else {})
  overrides = {**(CPU_ENV if size == "cpu" else {}), "scene.peg_shape": shape}
  env = mjx_tactile.make("ExploratoryInsertion", **overrides)
  steps = exploratory.steps_needed(motion, env.config.ctrl_dt)
  run = exploratory.make_run(env, motion, steps)
  keys = exploratory.episode_keys(0, 0, batch)
  t = time.perf_counter()
  compiled = run.lower(keys).compile()
  compile_s = time.perf_counter() - t
  t = time.perf_counter()
  demo = jax.block_until_ready(compiled(keys))
  seconds = time.perf_counter() - t
  return {"compile_s": compile_s, "seconds": seconds, "episodes_per_s": batch / seconds,
          "physics_steps_per_s": batch * steps * env.n_substeps / seconds,
          "full_samples": float(np.mean(np.asarray(demo.success))), "steps": steps}


def _c_worker(args) -> tuple[int, float]:
  shape, size, envs_per_process, steps = args
  overrides = {**(CPU_ENV if size == "cpu" else {}), "scene.peg_shape": shape}
  model = mjx_tactile.make("ExploratoryInsertion", **overrides).mj_model
  datas = [mujoco.MjData(model) for _ in range(envs_per_process)]
  for d in datas:
    d.ctrl[:] = 0.0
    d.ctrl[2] = -0.02          # press the object down onto the hole's edge, as the motion does
  t = time.perf_counter()
  for d in datas:
    for _ in range(steps):
      mujoco.mj_step(model, d)
  return envs_per_process * steps, time.perf_counter() - t


def c_physics_steps_per_second(shape: str, size: str, envs: int, steps: int) -> tuple[float, int]:
  """(physics steps/s, processes) of C MuJoCo stepping the same scene, its native
  `<tactile>` sensors on, one process per core: the baseline of the rollout."""
  procs = os.cpu_count() or 1
  platforms = os.environ.get("JAX_PLATFORMS")
  os.environ["JAX_PLATFORMS"] = "cpu"   # the workers build the env; keep them off the GPU
  try:
    with multiprocessing.get_context("spawn").Pool(procs) as pool:
      results = pool.map(_c_worker, [(shape, size, max(envs // procs, 1), steps)] * procs)
  finally:
    if platforms is None:
      os.environ.pop("JAX_PLATFORMS")
    else:
      os.environ["JAX_PLATFORMS"] = platforms
  return sum(n for n, _ in results) / max(t for _, t in results), procs


def bench_training(name: str, batch: int, config, clip_steps: int, steps: int) -> dict:
  clip = (clip_steps, 4, 6, 6)
  model = error_estimators.build(
      name, estimation.model_config(name, config.model_overrides), clip)
  rng = np.random.default_rng(0)
  x = jnp.asarray(rng.uniform(-1, 1, (batch,) + clip), jnp.float32)
  y = jnp.asarray(rng.normal(0, 5, (batch, 2)), jnp.float32)
  params = model.init({"params": jax.random.PRNGKey(0)}, x[:1])["params"]
  tx = optax.adam(config.learning_rate)
  opt_state = tx.init(params)

  def update(params, opt_state, x, y, key):
    def loss_fn(p):
      prediction, aux = model.apply({"params": p}, x, deterministic=False,
                                    rngs={"dropout": key})
      return error_estimators.loss(prediction, aux, y)[0]
    loss, grads = jax.value_and_grad(loss_fn)(params)
    updates, opt_state = tx.update(grads, opt_state, params)
    return optax.apply_updates(params, updates), opt_state, loss

  t = time.perf_counter()
  compiled = jax.jit(update).lower(params, opt_state, x, y, jax.random.PRNGKey(1)).compile()
  compile_s = time.perf_counter() - t
  params, opt_state, loss = compiled(params, opt_state, x, y, jax.random.PRNGKey(1))
  jax.block_until_ready(loss)
  t = time.perf_counter()
  for i in range(steps):
    params, opt_state, loss = compiled(params, opt_state, x, y, jax.random.PRNGKey(i))
  jax.block_until_ready(loss)
  rate = steps / (time.perf_counter() - t)
  return {"steps_per_s": rate, "samples_per_s": rate * batch, "compile_s": compile_s}


def bench_online(batch: int, size: str) -> dict:
  """Online episodes/s (seed 002 IV.E's loop, up to 20 attempts) with the oracle
  predictor (the true offset, affine scale 1), the 20 mm cylinder, gain 0.6."""
  motion = envs.apply_overrides(exploratory.default_config(), {
      **(CPU_MOTION if size == "cpu" else {}), "approach_depth": 0.021 if size == "cpu" else
      0.028})
  env = mjx_tactile.make("ExploratoryInsertion", **(CPU_ENV if size == "cpu" else {}))
  run = online.make_online(env, motion, online.default_config(), online.affine_predictor)
  keys = exploratory.episode_keys(0, 0, batch)
  params, gain = online.affine_params(1.0), jnp.asarray(0.6)
  t = time.perf_counter()
  compiled = run.lower(keys, params, gain).compile()
  compile_s = time.perf_counter() - t
  t = time.perf_counter()
  episodes = jax.block_until_ready(compiled(keys, params, gain))
  seconds = time.perf_counter() - t
  return {"episodes_per_s": batch / seconds, "seconds": seconds, "compile_s": compile_s,
          "attempts": float(np.mean(np.asarray(episodes.attempts))),
          "success": float(np.mean(np.asarray(episodes.success)))}


def main(argv=None):
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--size", default="gpu", choices=["cpu", "gpu"])
  parser.add_argument("--batch", type=int, default=500, help="trials rolled out at once")
  parser.add_argument("--shapes", nargs="+", default=list(scene.PEG_SHAPES))
  parser.add_argument("--train-batch", type=int, default=32)
  parser.add_argument("--models", nargs="*", default=["conv3d_ts", "cnn_lstm", "cnn_lstm_ae"],
                      choices=error_estimators.MODELS)
  parser.add_argument("--train-steps", type=int, default=20)
  parser.add_argument("--online-batch", type=int, default=200, help="0: no online figure")
  parser.add_argument("--c-envs", type=int, default=64, help="C MuJoCo envs over all cores")
  parser.add_argument("--c-steps", type=int, default=2000, help="physics steps per C env")
  args = parser.parse_args(argv)
  device = jax.devices()[0]
  print(f"device: {device.device_kind} ({device.platform}); size {args.size}", flush=True)
  total = {"compile_s": 0.0, "seconds": 0.0, "episodes": 0}
  for shape in args.shapes:
    r = bench_generation(shape, args.batch, args.size)
    total["compile_s"] += r["compile_s"]
    total["seconds"] += r["seconds"]
    total["episodes"] += args.batch
    print(f"generation {shape}: {args.batch} trials of {r['steps']} steps in {r['seconds']:.2f} s "
          f"({r['episodes_per_s']:.1f} episodes/s, {r['physics_steps_per_s']:,.0f} physics "
          f"steps/s; compile {r['compile_s']:.0f} s); {100 * r['full_samples']:.0f}% full "
          "samples", flush=True)
  if args.shapes and args.c_envs:
    rate, procs = c_physics_steps_per_second(args.shapes[0], args.size, args.c_envs,
                                             args.c_steps)
    print(f"C MuJoCo, {args.shapes[0]}, {procs} processes, {args.c_envs} envs: {rate:,.0f} "
          "physics steps/s (the same scene and sensors, no controller)", flush=True)
  if args.shapes:
    print(f"generation, all {total['episodes']} trials: {total['seconds']:.1f} s rolling out, "
          f"{total['compile_s']:.0f} s compiling, "
          f"{total['seconds'] + total['compile_s']:.1f} s in all", flush=True)
  if args.online_batch:
    r = bench_online(args.online_batch, args.size)
    print(f"online, oracle predictor, B = {args.online_batch}: {r['episodes_per_s']:.2f} "
          f"episodes/s ({r['seconds']:.1f} s, {r['attempts']:.1f} attempts per episode, "
          f"{100 * r['success']:.0f}% success; compile {r['compile_s']:.0f} s)", flush=True)
  config = exploratory_config.get_config(args.size)
  for name in args.models:
    clip_steps = exploratory.default_config().sample_steps if args.size == "gpu" else (
        CPU_MOTION["sample_steps"])
    r = bench_training(name, args.train_batch, config, clip_steps, args.train_steps)
    print(f"train {name} batch {args.train_batch}, clip {clip_steps} steps: "
          f"{r['steps_per_s']:.2f} steps/s, {r['samples_per_s']:.0f} samples/s "
          f"(compile {r['compile_s']:.0f} s)", flush=True)


if __name__ == "__main__":
  main()
