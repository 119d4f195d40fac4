"""Throughput of the bimanual envs (seed 003's scenes) with pads and depth cameras, against
C MuJoCo doing the same work on all cores.

  python -m bench.bimanual --env ZipTieInsertion [--batches 1024 4096] [--steps 20]
      [--c-envs 64]

MJX: env steps/s of `jit(vmap(env.step))` over B envs from reset states, with the four
pads and the three depth cameras, and again with the cameras off (their share of the
step). C MuJoCo: one process per core, each stepping its envs through the same policy
step (the env's physics substeps, MuJoCo's own <tactile> sensors computed on the last one,
as the env reads its pads once per step; before 2026-12-22's session 50 on every one) and
rendering each camera's depth at the same size with `mujoco.Renderer`. Both hold the
hands at home.
"""

import argparse
import multiprocessing
import os
import time

import jax
import jax.numpy as jnp

import mjx_tactile
from core import headless_gl


def _device() -> str:
  d = jax.devices()[0]
  return f"{d.device_kind} ({d.platform})"


def mjx_steps_per_second(env, batch: int, steps: int) -> tuple[float, float]:
  """(env steps/s, compile s) of `steps` batched env steps in one jitted scan, the best
  of three timings."""
  reset = jax.jit(jax.vmap(env.reset))
  states = reset(jax.random.split(jax.random.PRNGKey(0), batch))
  action = jnp.zeros((batch, env.action_size))

  @jax.jit
  def run(states):
    def body(s, _):
      return jax.vmap(env.step)(s, action), None
    return jax.lax.scan(body, states, None, length=steps)[0]

  t = time.perf_counter()
  out = jax.block_until_ready(run(states))
  compile_s = time.perf_counter() - t
  out = jax.block_until_ready(run(out))   # mjx.step's weak-typed time recompiles once
  best = float("inf")
  for _ in range(3):   # the best of three: one short timing on a shared CPU is noisy
    t = time.perf_counter()
    out = jax.block_until_ready(run(out))
    best = min(best, time.perf_counter() - t)
  return batch * steps / best, compile_s


def camera_setup(env) -> tuple[tuple[str, ...], tuple[int, int]]:
  """(camera names, (height, width)) an env renders: the bimanual envs' `cameras`, or
  ContourWipe's one tool `camera`."""
  if "cameras" in env.config:
    return tuple(env.camera_names), (env.config.cameras.height, env.config.cameras.width)
  import mujoco
  name = mujoco.mj_id2name(env.mj_model, mujoco.mjtObj.mjOBJ_CAMERA, env.camera.cam_id)
  return (name,), (env.config.camera.height, env.config.camera.width)


def _c_worker(args) -> tuple[int, float]:
  env_name, overrides, envs, steps = args
  import mujoco
  env = mjx_tactile.make(env_name, **overrides)
  model = env.mj_model
  substeps = int(round(env.config.ctrl_dt / model.opt.timestep))
  names, (height, width) = camera_setup(env)
  renderer = mujoco.Renderer(model, height, width)
  renderer.enable_depth_rendering()
  datas = []
  for _ in range(envs):
    d = mujoco.MjData(model)
    mujoco.mj_forward(model, d)
    datas.append(d)
  sensors_off = model.opt.disableflags | mujoco.mjtDisableBit.mjDSBL_SENSOR
  sensors_on = model.opt.disableflags
  t = time.perf_counter()
  for _ in range(steps):
    for d in datas:
      # the env reads its pads once per env step: C computes its sensors on the last
      # physics step only, as the MJX env does its proxy
      model.opt.disableflags = sensors_off
      for _ in range(substeps - 1):
        mujoco.mj_step(model, d)
      model.opt.disableflags = sensors_on
      mujoco.mj_step(model, d)
      for camera in names:
        renderer.update_scene(d, camera=camera)
        renderer.render()
  return envs * steps, time.perf_counter() - t


def c_steps_per_second(env_name: str, overrides: dict, envs: int, steps: int) -> tuple[float, int]:
  """(env steps/s, processes) of C MuJoCo with Renderer depth images on every core."""
  headless_gl.choose_mujoco_gl()   # inherited by the workers, which import mujoco first thing
  if headless_gl.rendering_disabled():
    raise RuntimeError(f"MUJOCO_GL={os.environ['MUJOCO_GL']}: no GL here for the C baseline's "
                       "mujoco.Renderer (install libEGL, or pass --c-envs 0)")
  procs = os.cpu_count() or 1
  per = max(envs // procs, 1)
  ctx = multiprocessing.get_context("spawn")
  # The workers build the env, whose mjx.put_model would otherwise open the GPU in every one.
  platforms = os.environ.get("JAX_PLATFORMS")
  os.environ["JAX_PLATFORMS"] = "cpu"
  try:
    with ctx.Pool(procs) as pool:
      results = pool.map(_c_worker, [(env_name, overrides, per, steps)] * procs)
  finally:
    if platforms is None:
      os.environ.pop("JAX_PLATFORMS")
    else:
      os.environ["JAX_PLATFORMS"] = platforms
  done = sum(n for n, _ in results)
  return done / max(s for _, s in results), procs


def main(argv=None):
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--env", default="ZipTieInsertion",
                      choices=["ZipTieInsertion", "VelcroFastening"])
  parser.add_argument("--batches", type=int, nargs="+", default=[1024, 4096])
  parser.add_argument("--steps", type=int, default=20, help="env (policy) steps per timing")
  parser.add_argument("--c-envs", type=int, default=64, help="C MuJoCo envs over all cores")
  parser.add_argument("--c-steps", type=int, default=10)
  args = parser.parse_args(argv)
  with_cameras = mjx_tactile.make(args.env)
  without = mjx_tactile.make(args.env, **{"cameras.enabled": False})
  cams = with_cameras.config.cameras
  print(f"device: {_device()}; {args.env}, {len(with_cameras.camera_names)} cameras "
        f"{cams.width}x{cams.height}, 4 pads x {with_cameras.observation_size['tactile'][1]} "
        f"taxels, ctrl_dt {with_cameras.config.ctrl_dt} s", flush=True)
  for batch in args.batches:
    rate, compile_s = mjx_steps_per_second(with_cameras, batch, args.steps)
    rate_off, _ = mjx_steps_per_second(without, batch, args.steps)
    share = 1.0 - rate / rate_off
    print(f"MJX B={batch}: {rate:,.0f} env steps/s with cameras (compile {compile_s:.0f} s), "
          f"{rate_off:,.0f} without; cameras' share of the step {100 * share:.0f}%", flush=True)
  if args.c_envs:
    rate, procs = c_steps_per_second(args.env, {}, args.c_envs, args.c_steps)
    print(f"C MuJoCo + Renderer, {procs} processes, {args.c_envs} envs: {rate:,.0f} env "
          "steps/s", flush=True)


if __name__ == "__main__":
  main()
