"""Success of the bimanual scripted experts per subtask (seed 003's tasks), the expert that
feels the texture against the blind one that guesses it.

  python -m bench.experts --env ZipTieInsertion [--episodes 200] [--batch 200]

Prints the device, the compile and rollout times, and for each expert each subtask's
success with its 95% Wilson interval, how often the face it acted on was the right one,
and, for the failures, the phase each ended in.
"""

import argparse
import collections
import time

import jax
import numpy as np

import mjx_tactile
from mjx_tactile import demos, evaluation
from mjx_tactile.experts import bimanual as expert


def _rate(k: int, n: int) -> str:
  lo, hi = evaluation.wilson_interval(k, n)
  return f"{100 * k / n:5.1f}% [{100 * lo:.1f}, {100 * hi:.1f}] ({k}/{n})"


def main(argv=None):
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--env", default="ZipTieInsertion", choices=sorted(expert.TASKS))
  parser.add_argument("--episodes", type=int, default=200)
  parser.add_argument("--batch", type=int, default=200)
  parser.add_argument("--seed", type=int, default=0)
  parser.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                      help="env overrides, e.g. cameras.enabled=false")
  args = parser.parse_args(argv)
  env = mjx_tactile.make(args.env, **demos.parse_set(args.set))
  steps = env.config.episode_length
  run = expert.make_run(env, expert.default_config(), steps, args.env)
  print(f"device: {jax.devices()[0].device_kind} ({jax.devices()[0].platform}); {args.env}, "
        f"{steps} steps of {env.config.ctrl_dt} s, batch {args.batch}", flush=True)
  half = args.batch // 2
  blind_mask = np.array([False] * half + [True] * (args.batch - half))
  results = collections.defaultdict(list)
  t0 = time.perf_counter()
  compiled = None
  for first in range(0, args.episodes * 2, args.batch):
    keys = expert.episode_keys(args.seed, first, args.batch)
    t = time.perf_counter()
    if compiled is None:
      compiled = run.lower(keys, blind_mask).compile()
      print(f"compile: {time.perf_counter() - t:.1f} s", flush=True)
      t = time.perf_counter()
    demo = jax.device_get(compiled(keys, blind_mask))
    print(f"batch of {args.batch} (half blind): {time.perf_counter() - t:.1f} s", flush=True)
    last_phase = np.array([demo.phase[max(int(n) - 1, 0), b] for b, n in enumerate(demo.length)])
    for name, mask in (("tactile", ~blind_mask), ("blind", blind_mask)):
      results[name].append({"subtasks": demo.subtasks[mask], "face": demo.face[mask],
                            "flipped": demo.flipped[mask], "last_phase": last_phase[mask],
                            "length": demo.length[mask]})
  print(f"total: {time.perf_counter() - t0:.1f} s", flush=True)
  for name, parts in results.items():
    r = {k: np.concatenate([p[k] for p in parts])[:args.episodes] for k in parts[0]}
    n = len(r["face"])
    right = (r["face"] > 0) == ~r["flipped"]
    print(f"\n{name} expert, {n} episodes ({int(r['flipped'].sum())} flipped):")
    for i, sub in enumerate(env.SUBTASKS):
      print(f"  {sub:7s} {_rate(int(r['subtasks'][:, i].sum()), n)}")
    print(f"  face right {_rate(int(right.sum()), n)}")
    failed = ~r["subtasks"][:, -1]
    ended = collections.Counter(expert.PHASE_NAMES[p] for p in r["last_phase"][failed])
    print(f"  failures ended in: {dict(ended)}; mean length {r['length'].mean():.1f} steps")


if __name__ == "__main__":
  main()
