"""Seed 004's speeds: ContourWipe with its camera and pad, VTTB's training, and batched
closed-loop episodes.

  python -m bench.vttb [--envs 1024] [--size gpu|cpu] [--models vttb bc bc_rnn ...]
      [--eval-envs 256] [--c-envs 64]

Prints the device; MJX env steps/s at B = `--envs` with the tool camera and the pad (and
without the camera: its share of the step); C MuJoCo stepping the same scene and rendering
the camera's depth with mujoco.Renderer on every core, the baseline; per model the jitted
Adam update's train steps/s and samples/s at batch 16 and history T on synthetic inputs of
the env's image sizes (`--size gpu`: the seed's model sizes, configs/vttb.py:gpu), and the
same model in train.vttb's own loop (`--job-steps`: batches built from recorded arrays,
augmentation, the loss check); and the
closed-loop evaluation's episodes/s and env steps/s with VTTB (random params) in
`--eval-envs` envs.
"""

import argparse
import tempfile
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

import mjx_tactile
from bench import bimanual as env_speed
from configs import vttb as vttb_config
from mjx_tactile.datasets import histories
from models import vttb_registry
from tasks import vttb
from train import supervised
from train import vttb as vttb_job


def synthetic_batch(env, model_config, batch: int, rng) -> dict:
  t = model_config.history
  h, w = env.observation_size["depth"]
  th, tw = env.observation_size["tactile"]
  return {"depth": jnp.asarray(rng.uniform(0, 1, (batch, t, h, w, 1)), jnp.float32),
          "tactile": jnp.asarray(rng.uniform(-1, 1, (batch, t, th, tw, 1)), jnp.float32),
          "proprio": jnp.asarray(rng.normal(size=(batch, t, 7)), jnp.float32),
          "actions": jnp.asarray(rng.uniform(-0.9, 0.9, (batch, t, 6)), jnp.float32),
          "step_is_pad": jnp.zeros((batch, t), bool),
          "contact": jnp.ones((batch, t), jnp.float32)}


def bench_train(env, name: str, model_config, batch: int, steps: int) -> dict:
  data = synthetic_batch(env, model_config, batch, np.random.default_rng(0))
  params = vttb_registry.make_policy_model(name, model_config).init(jax.random.PRNGKey(0), data)
  tx = optax.adam(1e-5)
  opt_state = tx.init(params)

  def update(params, opt_state, data, key):
    loss_fn = lambda p: vttb_registry.policy_loss(p, data, key, name, model_config)
    (loss, _), grads = jax.value_and_grad(loss_fn, has_aux=True)(params)
    updates, opt_state = tx.update(grads, opt_state, params)
    return optax.apply_updates(params, updates), opt_state, loss

  t = time.perf_counter()
  compiled = jax.jit(update, donate_argnums=(0, 1)).lower(
      params, opt_state, data, jax.random.PRNGKey(1)).compile()
  compile_s = time.perf_counter() - t
  params, opt_state, loss = compiled(params, opt_state, data, jax.random.PRNGKey(1))
  jax.block_until_ready(loss)
  t = time.perf_counter()
  for i in range(steps):
    params, opt_state, loss = compiled(params, opt_state, data, jax.random.PRNGKey(i))
  jax.block_until_ready(loss)
  rate = steps / (time.perf_counter() - t)
  count = sum(x.size for x in jax.tree.leaves(params))
  return {"steps_per_s": rate, "samples_per_s": rate * batch, "compile_s": compile_s,
          "params": count}


def synthetic_history(env, episodes: int, length: int, rng) -> histories.HistoryData:
  """A recorded dataset's arrays at the env's image sizes, random values."""
  (h, w), (th, tw) = env.observation_size["depth"], env.observation_size["tactile"]
  steps = episodes * length
  starts = np.repeat(np.arange(0, steps, length), length)
  return histories.HistoryData(
      depth=rng.uniform(0, env.config.camera.max_depth, (steps, h, w)).astype(np.float32),
      tactile=rng.normal(0, 1e-3, (steps, th, tw)).astype(np.float32),
      proprio=rng.normal(size=(steps, 7)).astype(np.float32),
      action=rng.uniform(-1, 1, (steps, 6)).astype(np.float32),
      episode_start=starts, episode_end=starts + length,
      part=(env.config.scene.part,) * episodes, fps=1 / env.config.ctrl_dt)


def _job_state_and_step(name: str, config, sample: dict):
  """train.vttb's fresh TrainState for model `name` (initialised on `sample`) and its
  jitted step, as the job builds them."""
  model = vttb_registry.make_policy_model(name, config.model_config)
  params = jax.jit(model.init)(jax.random.PRNGKey(0), sample)
  tx = optax.adam(config.learning_rate)
  state = vttb_job.TrainState(jnp.zeros((), jnp.int32), params, tx.init(params))
  return state, vttb_job.make_train_step(name, config.model_config, config.augmentation, tx, 0)


def bench_job_loop(env, name: str, size: str, steps: int) -> dict:
  """train.vttb's own training loop (supervised.fit: host batches from recorded arrays,
  augmentation, the loss check, logging) at batch 16: steps/s of a resumed fit of `steps`
  steps, after a first fit of one step that compiles."""
  config = vttb_config.get_config(size)
  config.update(log_every=steps + 1, validate_every=steps + 1, checkpoint_every=steps + 1)
  data = synthetic_history(env, 16, 100, np.random.default_rng(0))
  norm = vttb.Normalization.from_arrays(vttb.statistics(data, config.stride))
  history = config.model_config.history
  batch_of = lambda idx: vttb.training_batch(data, idx, history, config.stride,
                                             env.config.camera.max_depth,
                                             config.tactile_max_depth, norm)
  state, train_step = _job_state_and_step(name, config, batch_of(np.arange(2)))
  with tempfile.TemporaryDirectory() as workdir:
    timings = []
    for total in (1, 1 + steps):
      run = supervised.open_run(workdir, config, vttb_job.FIXED_KEYS, validation=False)
      out = supervised.fit(run, state, train_step, batch_of, num_samples=data.num_steps,
                           batch_size=16, total_steps=total, config=config, job="bench",
                           desc="", progress=False)
      run.close()
      timings.append(out.timing["train_s"])
  return {"steps_per_s": steps / timings[1], "first_step_s": timings[0]}


def bench_job_step(env, name: str, size: str, steps: int) -> dict:
  """train.vttb's jitted step alone (`make_train_step`: augmentation inside, state not
  donated) on one device batch of 16, no loop around it: steps/s after compile. Beside
  `bench_train` (no augmentation, donated) and `bench_job_loop` it says which side of
  the job's loop its time is on."""
  config = vttb_config.get_config(size)
  batch = synthetic_batch(env, config.model_config, 16, np.random.default_rng(0))
  state, train_step = _job_state_and_step(name, config, batch)
  t = time.perf_counter()
  for _ in range(2):   # the second call sees the first's output types
    state, loss = train_step(state, batch)
  jax.block_until_ready(loss)
  compile_s = time.perf_counter() - t
  t = time.perf_counter()
  for _ in range(steps):
    state, loss = train_step(state, batch)
  jax.block_until_ready(loss)
  return {"steps_per_s": steps / (time.perf_counter() - t), "compile_s": compile_s}


def bench_closed_loop(env, model_config, envs: int) -> dict:
  """Episodes/s of tasks.vttb's evaluator (one pose) with random VTTB params."""
  rng = np.random.default_rng(0)
  data = synthetic_batch(env, model_config, 2, rng)
  params = vttb_registry.make_policy_model("vttb", model_config).init(jax.random.PRNGKey(0),
                                                                       data)
  norm = vttb.Normalization(jnp.zeros(7), jnp.ones(7), jnp.zeros(6), jnp.ones(6))
  evaluator = vttb.make_evaluator(env, "vttb", model_config, norm, 5, 2e-3, envs)
  starts = {"key": jax.random.split(jax.random.PRNGKey(0), envs),
            "pose": jnp.zeros((envs,), jnp.int32)}
  t = time.perf_counter()
  jax.block_until_ready(evaluator(params, None, starts))
  compile_s = time.perf_counter() - t
  t = time.perf_counter()
  jax.block_until_ready(evaluator(params, None, starts))
  seconds = time.perf_counter() - t
  return {"episodes_per_s": envs / seconds, "compile_s": compile_s,
          "env_steps_per_s": envs * env.config.episode_length / seconds}


def main(argv=None):
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--envs", type=int, default=1024,
                      help="MJX envs for env steps/s; 0 skips the env (and C MuJoCo) timing")
  parser.add_argument("--steps", type=int, default=10, help="env steps per timing")
  parser.add_argument("--size", choices=("gpu", "cpu"), default="gpu")
  parser.add_argument("--models", nargs="*", default=list(vttb_registry.MODELS))
  parser.add_argument("--train-steps", type=int, default=20)
  parser.add_argument("--job-steps", type=int, default=50,
                      help="steps of train.vttb's own loop per model; 0 skips it")
  parser.add_argument("--eval-envs", type=int, default=256, help="0 skips the closed loop")
  parser.add_argument("--episode-length", type=int, default=150)
  parser.add_argument("--c-envs", type=int, default=64, help="C MuJoCo envs; 0 skips it")
  parser.add_argument("--c-steps", type=int, default=5)
  args = parser.parse_args(argv)
  env = mjx_tactile.make("ContourWipe", episode_length=args.episode_length)
  cam = env.config.camera
  print(f"device: {env_speed._device()}; ContourWipe ({env.config.scene.part}), tool camera "
        f"{cam.width}x{cam.height}, pad {env.observation_size['tactile']}, ctrl_dt "
        f"{env.config.ctrl_dt} s", flush=True)
  if args.envs:
    rate, compile_s = env_speed.mjx_steps_per_second(env, args.envs, args.steps)
    print(f"MJX B={args.envs}: {rate:,.0f} env steps/s with camera and pad "
          f"(compile {compile_s:.0f} s)", flush=True)
  if args.c_envs and args.envs:
    rate_c, procs = env_speed.c_steps_per_second("ContourWipe", {}, args.c_envs, args.c_steps)
    print(f"C MuJoCo + Renderer, {procs} processes, {args.c_envs} envs: {rate_c:,.0f} env "
          f"steps/s (MJX {rate / rate_c:.2f}x)", flush=True)
  model_config = vttb_config.get_config(args.size).model_config
  for name in args.models:
    r = bench_train(env, name, model_config, 16, args.train_steps)
    print(f"train {name} (batch 16, T={model_config.history}, {r['params'] / 1e6:.1f}M params): "
          f"{r['steps_per_s']:.2f} steps/s, {r['samples_per_s']:.0f} samples/s (compile "
          f"{r['compile_s']:.0f} s)", flush=True)
    if args.job_steps:
      r = bench_job_step(env, name, args.size, args.train_steps)
      print(f"train {name}, train.vttb's jitted step alone (augmentation, state not donated; "
            f"one device batch): {r['steps_per_s']:.2f} steps/s (compile {r['compile_s']:.0f} s)",
            flush=True)
      r = bench_job_loop(env, name, args.size, args.job_steps)
      print(f"train {name} in train.vttb's loop (host batches, augmentation, loss check): "
            f"{r['steps_per_s']:.2f} steps/s (first step {r['first_step_s']:.0f} s)",
            flush=True)
  if args.eval_envs:
    r = bench_closed_loop(env, model_config, args.eval_envs)
    print(f"closed loop, VTTB, {args.eval_envs} envs x {env.config.episode_length} steps: "
          f"{r['episodes_per_s']:.2f} episodes/s, {r['env_steps_per_s']:,.0f} env steps/s "
          f"(compile {r['compile_s']:.0f} s)", flush=True)


if __name__ == "__main__":
  main()
