"""Random actions in B parallel envs: `python -m mjx_tactile.random_rollout` prints the
batched rollout's throughput and the taxel forces it reads (no policy, no dataset)."""

import argparse
import time

import jax
import jax.numpy as jnp

from mjx_tactile import envs
from mjx_tactile.rollout import make_rollout


def random_policy(obs, rng: jax.Array) -> jax.Array:
  """Uniform actions in [-1, 1] with a downward bias: the demo's stand-in for a policy."""
  del obs
  spread = jnp.array([0.3, 0.3, 0.5, 0.1, 0.1, 0.1])
  action = jax.random.uniform(rng, (6,), minval=-1.0, maxval=1.0) * spread
  return action.at[2].add(-0.5)


def main(argv=None) -> None:
  parser = argparse.ArgumentParser(description=__doc__)
  parser.add_argument("--env", default="PegInsertion", choices=envs.registered())
  parser.add_argument("--batch", type=int, default=32, help="parallel envs B")
  parser.add_argument("--steps", type=int, default=20, help="policy steps T")
  parser.add_argument("--seed", type=int, default=0)
  parser.add_argument("--layout", default="papillarray", help="tactile layout")
  args = parser.parse_args(argv)
  if args.batch < 1 or args.steps < 1:
    parser.error("--batch and --steps must be >= 1")

  print(f"[rollout] devices: {jax.devices()}")
  env = envs.make(args.env, **{"scene.tactile_layout": args.layout})
  run = make_rollout(env, random_policy, args.batch, args.steps)
  t0 = time.perf_counter()
  final, traj = run(jax.random.PRNGKey(args.seed))
  jax.block_until_ready(traj.reward)
  compile_s = time.perf_counter() - t0
  t0 = time.perf_counter()
  final, traj = run(jax.random.PRNGKey(args.seed + 1))
  jax.block_until_ready(traj.reward)
  run_s = time.perf_counter() - t0
  env_steps = args.batch * args.steps
  physics = env_steps * env.n_substeps
  print(f"[rollout] B={args.batch} T={args.steps}: first call (with compile) {compile_s:.1f} s, "
        f"second {run_s:.2f} s: {env_steps / run_s:,.0f} env steps/s, "
        f"{physics / run_s:,.0f} physics steps/s")
  tac = traj.obs["tactile"]  # [T, B, pads, N, 3]
  fn = tac[..., 0]
  print(f"[rollout] tactile {tuple(tac.shape[2:])} per env: mean F_n per pad over the run "
        f"{jnp.mean(fn, axis=(0, 1, 3))} N, peak {float(jnp.max(fn)):.3f} N")
  print("[rollout] env 0, last step, left pad F_n (N):")
  grid = env.tactile_sensors.grid_index(0)
  last = fn[-1, 0, 0]
  print(jnp.round(last[jnp.asarray(grid)] if grid.size else last, 3))
  depth = 1e3 * float(jnp.mean(traj.metrics["insertion_depth"][-1]))
  print(f"[rollout] insertion depth (mm) at the end: mean {depth:.2f}, "
        f"successes {int(jnp.sum(traj.metrics['success']))}, "
        f"blow-ups {int(jnp.sum(traj.metrics['blowup']))}")


if __name__ == "__main__":
  main()
