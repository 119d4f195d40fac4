"""Retrieval throughput: exact JAX `knn` against faiss-cpu (exact IndexFlatL2 and HNSW with
TaMeSo-bot's M = 32, efConstruction = 400, efSearch = 400) on all CPU cores of the same
machine, and train steps/s of the masked trajectory encoder.

  python -m bench.retrieval [--keys 10000 100000 1000000] [--queries 4096] [--dim 256]

hnswlib ships no wheels, so faiss's IndexHNSWFlat is the HNSW peer. A peer that is not
installed is reported as "not installed", never estimated.
"""

import argparse
import os
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from models import masked_trajectory_encoder as mte
from models import retrieval


def _device() -> str:
  d = jax.devices()[0]
  return f"{d.platform}:{getattr(d, 'device_kind', d)}"


def _best_of(fn, repeats=3):
  best = np.inf
  for _ in range(repeats):
    t0 = time.perf_counter()
    fn()
    best = min(best, time.perf_counter() - t0)
  return best


def bench_jax(keys: np.ndarray, queries: np.ndarray, chunk: int):
  k_dev, q_dev = jax.device_put(keys), jax.device_put(queries)
  f = jax.jit(lambda q, x: retrieval.knn(q, x, 1, chunk=chunk))
  jax.block_until_ready(f(q_dev, k_dev))
  seconds = _best_of(lambda: jax.block_until_ready(f(q_dev, k_dev)))
  _, idx = f(q_dev, k_dev)
  return len(queries) / seconds, np.asarray(idx)[:, 0]


def bench_faiss(keys, queries, exact_idx):
  try:
    import faiss
  except ImportError:
    return None
  faiss.omp_set_num_threads(os.cpu_count())
  flat = faiss.IndexFlatL2(keys.shape[1])
  flat.add(keys)
  flat_qps = len(queries) / _best_of(lambda: flat.search(queries, 1), repeats=1)
  hnsw = faiss.IndexHNSWFlat(keys.shape[1], 32)
  hnsw.hnsw.efConstruction = 400
  t0 = time.perf_counter()
  hnsw.add(keys)
  build = time.perf_counter() - t0
  hnsw.hnsw.efSearch = 400
  hnsw_qps = len(queries) / _best_of(lambda: hnsw.search(queries, 1), repeats=1)
  _, idx = hnsw.search(queries, 1)
  recall = float(np.mean(idx[:, 0] == exact_idx))
  return flat_qps, hnsw_qps, recall, build


def bench_encoder(batch: int = 128, steps: int = 20) -> float:
  cfg = mte.default_config()
  model = mte.from_config(cfg)
  rng = jax.random.PRNGKey(0)
  h = cfg.window
  window = mte.TrajectoryWindow(
      taxels=jnp.zeros((batch, h, 9, 3)), action=jnp.zeros((batch, h, 6)),
      ft=jnp.zeros((batch, h, 6)), arm=jnp.zeros((batch, h, 7)), gripper=jnp.zeros((batch, h, 7)))
  params = model.init(rng, window, mte.query_mask(batch, h))
  tx = optax.adam(1e-4)
  opt_state = tx.init(params)

  @jax.jit
  def step(params, opt_state, rng):
    mask, _ = mte.random_mask(rng, batch, h, cfg.max_mask_ratio)
    def loss_fn(p):
      _, recon = model.apply(p, window, mask, deterministic=False, rngs={"dropout": rng})
      return mte.reconstruction_loss(window, mask, recon)
    grads = jax.grad(loss_fn)(params)
    updates, opt_state = tx.update(grads, opt_state)
    return optax.apply_updates(params, updates), opt_state

  params, opt_state = step(params, opt_state, rng)
  jax.block_until_ready(params)
  t0 = time.perf_counter()
  for i in range(steps):
    params, opt_state = step(params, opt_state, jax.random.fold_in(rng, i))
  jax.block_until_ready(params)
  return steps / (time.perf_counter() - t0)


def main(argv=None):
  parser = argparse.ArgumentParser(description=__doc__)
  parser.add_argument("--keys", type=int, nargs="+", default=[10_000, 100_000, 1_000_000])
  parser.add_argument("--queries", type=int, default=4096)
  parser.add_argument("--dim", type=int, default=256)
  parser.add_argument("--chunk", type=int, default=65536)
  parser.add_argument("--encoder-steps", type=int, default=20)
  args = parser.parse_args(argv)
  print(f"device {_device()} | {os.cpu_count()} CPU cores | queries {args.queries} x {args.dim}")
  rng = np.random.default_rng(0)
  queries = rng.normal(size=(args.queries, args.dim)).astype(np.float32)
  for m in args.keys:
    keys = rng.normal(size=(m, args.dim)).astype(np.float32)
    qps, idx = bench_jax(keys, queries, args.chunk)
    check = min(256, len(queries))   # recall of the JAX result against NumPy brute force
    sq = ((queries[:check] ** 2).sum(1)[:, None] - 2 * queries[:check] @ keys.T
          + (keys ** 2).sum(1)[None])
    recall_jax = float(np.mean(np.argmin(sq, axis=1) == idx[:check]))
    line = (f"M={m:>9,}: JAX exact knn {qps:,.0f} q/s, recall@1 {recall_jax:.3f} "
            f"(vs NumPy, {check} queries)")
    peers = bench_faiss(keys, queries, idx)
    if peers is None:
      line += " | faiss-cpu: not installed"
    else:
      flat_qps, hnsw_qps, recall, build = peers
      line += (f" | faiss IndexFlatL2 {flat_qps:,.0f} q/s | faiss HNSW {hnsw_qps:,.0f} q/s, "
               f"recall@1 {recall:.3f}, build {build:.0f} s")
    print(line, flush=True)
  print(f"masked trajectory encoder (seed 001 size, batch 128): "
        f"{bench_encoder(steps=args.encoder_steps):.1f} train steps/s")


if __name__ == "__main__":
  main()
