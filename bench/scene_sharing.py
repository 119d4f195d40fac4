"""One compiled evaluator for every peg size against one per peg size: trace and compile
seconds of a closed-loop evaluator (`mjx_tactile.evaluation`, a policy that presses the
peg straight down) on the PegInsertion scenes of train.residual's GPU evaluation (15, 20,
25 and 10 mm pegs), compiled once per scene (the baseline) and once for all of them with
the scene as the program's input (`MjxEnv.scene_inputs`), in one process; and the largest
difference between the two programs' outputs on the same keys.

  python -m bench.scene_sharing [--episodes 8] [--steps 40] [--sizes 0.015 0.02 0.025 0.01]
"""

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

import mjx_tactile
from bench.ppo_compile import trace_and_compile
from bench.sim import _device
from mjx_tactile import evaluation

PRESS = jnp.array([0.0, 0.0, -1.0, 0.0, 0.0, 0.0])


def _episodes(env, steps: int):
  """The evaluator's body, unjitted: (keys [E]) -> per-episode metrics."""
  inner = evaluation.make_evaluator(lambda key, args: env.reset(key), env.step,
                                    lambda params, obs: PRESS, steps, env.config.ctrl_dt,
                                    peak=("insertion_depth",), flags=("blowup",), jit=False)
  return lambda keys: inner(None, None, keys)


def _seconds(program, *args, repeats: int = 3) -> float:
  """Best wall seconds of one call of a compiled program (after one warm call)."""
  jax.block_until_ready(program(*args))
  best = float("inf")
  for _ in range(repeats):
    t = time.perf_counter()
    jax.block_until_ready(program(*args))
    best = min(best, time.perf_counter() - t)
  return best


def main(argv=None):
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--episodes", type=int, default=8)
  parser.add_argument("--steps", type=int, default=40, help="env steps per episode")
  parser.add_argument("--sizes", type=float, nargs="+", default=[0.015, 0.02, 0.025, 0.01],
                      help="peg sizes, m (one scene each)")
  parser.add_argument("--ctrl-dt", type=float, default=0.02)
  args = parser.parse_args(argv)
  scenes = [mjx_tactile.make("PegInsertion", ctrl_dt=args.ctrl_dt,
                             **{"scene.peg_size": size}) for size in args.sizes]
  reference = scenes[0]
  for env in scenes[1:]:
    why = reference.program_differences(env)
    if why:
      raise SystemExit(f"error: the scenes cannot share a program: {why}")
  keys = jax.random.split(jax.random.PRNGKey(0), args.episodes)
  sizes = ", ".join(f"{1e3 * s:g}" for s in args.sizes)
  print(f"device {_device()} | PegInsertion, pegs {sizes} mm, {args.episodes} episodes x "
        f"{args.steps} steps, ctrl_dt {args.ctrl_dt} s", flush=True)

  baseline, own, own_run = [], [], []
  for size, env in zip(args.sizes, scenes):
    traced, compiled, program = trace_and_compile(_episodes(env, args.steps), keys)
    baseline.append(traced + compiled)
    own.append(jax.device_get(program(keys)))
    own_run.append(_seconds(program, keys))
    print(f"per scene, {1e3 * size:g} mm: trace {traced:.1f} s + compile {compiled:.1f} s, "
          f"run {own_run[-1]:.2f} s", flush=True)

  def shared(inputs, keys):
    with reference.bound_to(inputs):
      return _episodes(reference, args.steps)(keys)
  inputs = [env.scene_inputs(reference=reference) for env in scenes]
  traced, compiled, program = trace_and_compile(shared, inputs[0], keys)
  # a compiled program refuses arguments of another structure: no scene recompiled
  got = [jax.device_get(program(x, keys)) for x in inputs]
  shared_run = [_seconds(program, x, keys) for x in inputs]
  print(f"shared, every scene: trace {traced:.1f} s + compile {compiled:.1f} s, run "
        f"{', '.join(f'{t:.2f}' for t in shared_run)} s (per scene's own: "
        f"{', '.join(f'{t:.2f}' for t in own_run)} s)", flush=True)
  depth = max(float(np.max(np.abs(g["peak_insertion_depth"] - o["peak_insertion_depth"])))
              for g, o in zip(got, own))
  same = all(np.array_equal(g[k], o[k]) for g, o in zip(got, own)
             for k in ("success", "blowup"))
  spread = np.ptp([float(np.mean(o["peak_insertion_depth"])) for o in own])
  print(f"{len(scenes)} scenes: {sum(baseline):.1f} s per scene against {traced + compiled:.1f} "
        f"s shared ({sum(baseline) / (traced + compiled):.2f}x); shared minus own outputs: "
        f"peak insertion depth {1e3 * depth:.2g} mm at most (the scenes' means span "
        f"{1e3 * spread:.2g} mm), success and blow-ups {'equal' if same else 'DIFFER'}",
        flush=True)


if __name__ == "__main__":
  main()
