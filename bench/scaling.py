"""Scaling over devices (issue 6): env steps/s, masked-encoder training throughput
(windows/s; train steps/s is that over the global batch) and sharded kNN throughput
(query-key pairs/s; queries/s is that over the keys) on 1, 2, 4, ... of this host's
devices, and the efficiency rate(n) / (n * rate(1)). Work per device is fixed (weak
scaling): B envs, a batch of `--batch` windows, and `--keys` keys per device with one
query batch.

  python -m bench.scaling [--envs 1024] [--batch 128] [--keys 1000000] [--steps 10]

On CPU, `XLA_FLAGS=--xla_force_host_platform_device_count=4` makes 4 devices of one CPU
(useful to run it, meaningless as a figure).
"""

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.sharding import NamedSharding
from jax.sharding import PartitionSpec as P

import mjx_tactile
from models import masked_trajectory_encoder as mte
from models import sharded_retrieval
from train import data_parallel


def _mesh(n: int):
  return jax.sharding.Mesh(np.asarray(jax.devices()[:n]), ("data",),
                           axis_types=(jax.sharding.AxisType.Auto,))


def _rate(fn, args, work: float, repeats: int = 3) -> float:
  jax.block_until_ready(fn(*args))
  jax.block_until_ready(fn(*args))   # mjx.step recompiles once on its own output
  best = np.inf
  for _ in range(repeats):
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    best = min(best, time.perf_counter() - t0)
  return work / best


def env_rate(n: int, envs_per_device: int, steps: int) -> float:
  env = mjx_tactile.make("PegInsertion")
  mesh, batch = _mesh(n), envs_per_device * n
  keys = jax.device_put(jax.random.split(jax.random.PRNGKey(0), batch),
                        NamedSharding(mesh, P("data")))
  state = jax.jit(jax.vmap(env.reset))(keys)

  @jax.jit
  def run(state):
    def body(s, _):
      return jax.vmap(env.step)(s, jnp.zeros((batch, 6))), None
    return jax.lax.scan(body, state, None, length=steps)[0]
  return _rate(run, (state,), batch * steps)


def encoder_rate(n: int, batch_per_device: int, steps: int) -> float:
  cfg = mte.default_config()
  model, mesh, batch, h = mte.from_config(cfg), _mesh(n), batch_per_device * n, cfg.window
  window = mte.TrajectoryWindow(
      taxels=jnp.ones((batch, h, 9, 3)), action=jnp.ones((batch, h, 6)), ft=jnp.ones((batch, h, 6)),
      arm=jnp.ones((batch, h, 7)), gripper=jnp.ones((batch, h, 7)))
  params = model.init(jax.random.PRNGKey(0), window, mte.query_mask(batch, h))
  tx = optax.adam(1e-4)
  state = data_parallel.replicate((params, tx.init(params)), mesh)
  window = data_parallel.shard_batch(window, mesh)

  @jax.jit
  def run(state, window):
    def body(carry, i):
      params, opt = carry
      rng = jax.random.PRNGKey(i)
      mask, _ = mte.random_mask(rng, batch, h, cfg.max_mask_ratio)
      loss = lambda p: mte.reconstruction_loss(
          window, mask, model.apply(p, window, mask, deterministic=False, rngs={"dropout": rng})[1])
      updates, opt = tx.update(jax.grad(loss)(params), opt)
      return (optax.apply_updates(params, updates), opt), None
    return jax.lax.scan(body, state, jnp.arange(steps))[0]
  return _rate(run, (state, window), steps * batch)   # windows trained per second


def knn_rate(n: int, keys_per_device: int, queries: int, dim: int) -> float:
  rng = np.random.default_rng(0)
  keys = rng.normal(size=(keys_per_device * n, dim)).astype(np.float32)
  q = jnp.asarray(rng.normal(size=(queries, dim)).astype(np.float32))
  memory = sharded_retrieval.shard_keys(keys, _mesh(n))
  fn = jax.jit(sharded_retrieval.sharded_knn, static_argnums=2)
  return _rate(fn, (q, memory, 1), queries * keys.shape[0])   # query-key pairs per second


def main(argv=None):
  parser = argparse.ArgumentParser(description=__doc__)
  parser.add_argument("--envs", type=int, default=1024, help="envs per device")
  parser.add_argument("--steps", type=int, default=10, help="env steps / train steps per timing")
  parser.add_argument("--batch", type=int, default=128, help="encoder windows per device")
  parser.add_argument("--keys", type=int, default=1_000_000, help="keys per device")
  parser.add_argument("--queries", type=int, default=4096)
  parser.add_argument("--dim", type=int, default=256)
  parser.add_argument("--only", nargs="*", default=["env", "encoder", "knn"])
  args = parser.parse_args(argv)
  total = jax.device_count()
  counts = [n for n in (1, 2, 4, 8, 16) if n <= total]
  d = jax.devices()[0]
  print(f"devices: {total} x {d.platform}:{getattr(d, 'device_kind', d)}")
  benches = {"env": ("env steps/s", lambda n: env_rate(n, args.envs, args.steps)),
             "encoder": ("encoder windows/s", lambda n: encoder_rate(n, args.batch, args.steps)),
             "knn": ("kNN query-key pairs/s",
                     lambda n: knn_rate(n, args.keys, args.queries, args.dim))}
  for name in args.only:
    label, fn = benches[name]
    base = None
    for n in counts:
      rate = fn(n)
      base = base or rate
      print(f"{label:>22} | {n} devices: {rate:,.1f} | efficiency {rate / (n * base):.1%}",
            flush=True)


if __name__ == "__main__":
  main()
