"""Physics throughput of the PegInsertion scene: MJX with and without the tactile proxy,
against C MuJoCo with its own tactile sensor on all CPU cores (`mujoco.rollout`).

  python -m bench.sim [--batches 1024 4096 16384] [--steps 50] [--c-batch 1024]

Prints one line per figure with the device name; BENCHMARKS.md holds the results.
"""

import argparse
import copy
import os
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx
from mujoco import rollout as mj_rollout

import mjx_tactile


def _device() -> str:
  d = jax.devices()[0]
  return f"{d.platform}:{getattr(d, 'device_kind', d)}"


def _timed(fn, *args, repeats=3):
  out = fn(*args)
  jax.block_until_ready(out)   # compile
  out = fn(*args)
  jax.block_until_ready(out)   # mjx.step recompiles once on its own output
  best = np.inf
  for _ in range(repeats):
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    best = min(best, time.perf_counter() - t0)
  return best


def bench_mjx(env, batch: int, steps: int) -> dict:
  """Seconds per `steps` physics steps of `batch` envs: physics only, and physics with the
  tactile proxy evaluated after every physics step (the env evaluates it once per policy
  step, so this is an upper bound on its cost)."""
  mx, sensors = env.mjx_model, env.tactile_sensors
  data = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), batch)).pipeline_state
  data = data.replace(ctrl=data.ctrl.at[:, 2].set(-0.01))

  def physics(data):
    def body(d, _):
      return mjx.step(mx, d), None
    return jax.lax.scan(body, data, None, length=steps)[0]

  def physics_tactile(data):
    def body(carry, _):
      d, acc = carry
      d = mjx.step(mx, d)
      return (d, acc + jnp.sum(sensors.sensordata(d))), None
    return jax.lax.scan(body, (data, 0.0), None, length=steps)[0]

  vm = lambda f: jax.jit(jax.vmap(f))
  t_phys = _timed(vm(physics), data)
  t_tac = _timed(vm(physics_tactile), data)
  return {"physics": t_phys, "physics_tactile": t_tac}


def bench_c(env, batch: int, steps: int, nthread: int, sensors_on: bool) -> float:
  m = env.mj_model
  if not sensors_on:
    m = copy.deepcopy(m)
    m.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_SENSOR
  datas = [mujoco.MjData(m) for _ in range(nthread)]
  d0 = mujoco.MjData(m)
  mujoco.mj_forward(m, d0)
  spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
  state = np.zeros(mujoco.mj_stateSize(m, spec))
  mujoco.mj_getState(m, d0, state, spec)
  initial = np.tile(state, (batch, 1))
  ctrl = np.zeros((batch, steps, m.nu))
  ctrl[:, :, 2] = -0.01
  with mj_rollout.Rollout(nthread=nthread) as r:
    r.rollout(m, datas, initial, ctrl)  # warm-up
    t0 = time.perf_counter()
    r.rollout(m, datas, initial, ctrl)
    return time.perf_counter() - t0


def main(argv=None):
  parser = argparse.ArgumentParser(description=__doc__)
  parser.add_argument("--batches", type=int, nargs="+", default=[1024, 4096, 16384])
  parser.add_argument("--steps", type=int, default=50, help="physics steps per timing")
  parser.add_argument("--c-batch", type=int, default=1024, help="C MuJoCo rollouts")
  parser.add_argument("--shape", default="cylinder")
  parser.add_argument("--layout", default="papillarray")
  args = parser.parse_args(argv)
  nthread = os.cpu_count()
  env = mjx_tactile.make("PegInsertion", **{"scene.peg_shape": args.shape,
                                            "scene.tactile_layout": args.layout})
  print(f"device {_device()} | scene {args.shape} {args.layout} | {nthread} CPU cores | "
        f"mujoco {mujoco.__version__} jax {jax.__version__}")
  t_c = bench_c(env, args.c_batch, args.steps, nthread, sensors_on=True)
  t_c_off = bench_c(env, args.c_batch, args.steps, nthread, sensors_on=False)
  c_rate = args.c_batch * args.steps / t_c
  print(f"C MuJoCo rollout, {nthread} threads, B={args.c_batch}: {c_rate:,.0f} steps/s with "
        f"its tactile sensor, {args.c_batch * args.steps / t_c_off:,.0f} steps/s sensors off")
  for batch in args.batches:
    t = bench_mjx(env, batch, args.steps)
    n = batch * args.steps
    share = t["physics_tactile"] / t["physics"] - 1.0
    print(f"MJX B={batch}: physics {n / t['physics']:,.0f} steps/s | physics+tactile every "
          f"step {n / t['physics_tactile']:,.0f} steps/s | proxy cost {100 * share:+.1f}% of a "
          f"physics step | with tactile vs C all cores "
          f"{n / t['physics_tactile'] / c_rate:.2f}x")


if __name__ == "__main__":
  main()
