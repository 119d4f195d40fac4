"""Trace and compile seconds of the programs brax PPO builds from PegInsertion: the
training wrappers' batched reset and step, with the fresh auto-reset (a reset inside
every step) beside the pooled one (`ppo.reset_pool`), in one process.

  python -m bench.ppo_compile [--batch 4] [--pool 8] [--ctrl-dt 0.02]
"""

import argparse
import time

import jax
import jax.numpy as jnp

import mjx_tactile
from bench.sim import _device
from mjx_tactile.envs import training


def trace_and_compile(fn, *args) -> tuple[float, float, object]:
  """(trace seconds, compile seconds, the compiled function) of jit(fn) at `args`."""
  t = time.perf_counter()
  lowered = jax.jit(fn).lower(*args)
  traced = time.perf_counter() - t
  t = time.perf_counter()
  compiled = lowered.compile()
  return traced, time.perf_counter() - t, compiled


def main(argv=None):
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--batch", type=int, default=4)
  parser.add_argument("--pool", type=int, default=8, help="starts per env of the pooled reset")
  parser.add_argument("--ctrl-dt", type=float, default=0.02)
  args = parser.parse_args(argv)
  env = mjx_tactile.make("PegInsertion", ctrl_dt=args.ctrl_dt)
  keys = jax.random.split(jax.random.PRNGKey(0), args.batch)
  print(f"device {_device()} | PegInsertion, B = {args.batch}, ctrl_dt {args.ctrl_dt} s",
        flush=True)
  for pool in (0, args.pool):
    wrapped = training.wrap_for_training(env, 40, reset_pool=pool)
    name = f"pooled reset ({pool} starts per env)" if pool else "fresh auto-reset"
    r_trace, r_compile, reset = trace_and_compile(wrapped.reset, keys)
    state = reset(keys)
    s_trace, s_compile, _ = trace_and_compile(wrapped.step, state,
                                              jnp.zeros((args.batch, env.action_size)))
    print(f"{name}: reset trace {r_trace:.1f} s + compile {r_compile:.1f} s | step trace "
          f"{s_trace:.1f} s + compile {s_compile:.1f} s | both "
          f"{r_trace + r_compile + s_trace + s_compile:.1f} s", flush=True)


if __name__ == "__main__":
  main()
