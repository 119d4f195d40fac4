"""Retrieval throughput: exact JAX `knn` against faiss-cpu (exact IndexFlatL2 and HNSW with
TaMeSo-bot's M = 32, efConstruction = 400, efSearch = 400) on all CPU cores of the same
machine, and train steps/s of the masked trajectory encoder.

  python -m bench.retrieval [--keys 10000 100000 1000000] [--queries 4096] [--dim 256]
      [--k 1 5] [--data gaussian trajectory]

Each line gives knn's time beside its own distance matmul's (the same precision, the
[Q, M] product written out), both as TFLOP/s of that matmul's 2 Q M D, and recall against
float64 brute force. "trajectory" memories hold random walks, whose neighbouring keys are
near-ties.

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


def bench_jax(keys: np.ndarray, queries: np.ndarray, chunk: int, k: int, selection: str,
              group: int):
  """knn's seconds, those of its selection and exact stages alone (no second pass)
  and of its distance matmul (the same precision, the [Q, M] output written), the result
  and how many queries took the second pass (float32, then brute force)."""
  k_dev, q_dev = jax.device_put(keys), jax.device_put(queries)
  opts = dict(chunk=chunk, selection=selection, group=group)
  f = jax.jit(lambda q, x: retrieval.knn_with_stats(q, x, k, **opts))
  fast = jax.jit(lambda q, x: retrieval.knn_with_stats(q, x, k, second_pass=False, **opts))
  mm = jax.jit(retrieval.distance_matmul)
  for fn in (f, fast, mm):
    for _ in range(2):
      jax.block_until_ready(fn(q_dev, k_dev))
  seconds = _best_of(lambda: jax.block_until_ready(f(q_dev, k_dev)))
  fast_seconds = _best_of(lambda: jax.block_until_ready(fast(q_dev, k_dev)))
  matmul_seconds = _best_of(lambda: jax.block_until_ready(mm(q_dev, k_dev)))
  d, idx, uncertified = f(q_dev, k_dev)
  return seconds, fast_seconds, matmul_seconds, np.asarray(idx), int(uncertified)


def bench_reselection(keys: np.ndarray, queries: np.ndarray, chunk: int, k: int, group: int,
                      fallback_batch: int = 32) -> float:
  """Seconds of one round of knn's second pass without its loop: the float32 re-selection
  (selection and exact stages, the certificate) of `fallback_batch` queries over every
  key, as `knn_with_stats` runs it (`models.retrieval` internals, for where its time goes)."""
  memory = retrieval._prepare(jax.device_put(keys), chunk, group, None, "xla")
  fallback = retrieval._fallback_memory(memory, fallback_batch)
  q = jax.device_put(queries[:fallback_batch])
  f = jax.jit(lambda q: retrieval._select_certified(q, fallback, k, None, "f32", "xla"))
  for _ in range(2):
    jax.block_until_ready(f(q))
  return _best_of(lambda: jax.block_until_ready(f(q)))


def bench_kernel(keys: np.ndarray, queries: np.ndarray, group: int, config: str) -> float:
  """Seconds of `knn_kernel.group_minima` alone at `config` "BQxBKxBD:warps" (the fused
  selection kernel's tile; a GPU's Triton only)."""
  from models import knn_kernel
  tile, warps = config.split(":")
  block_q, block_k, block_d = (int(v) for v in tile.split("x"))
  q = jax.device_put(queries[: len(queries) // block_q * block_q])
  x = jax.device_put(keys[: len(keys) // block_k * block_k])
  q_sq, x_sq = jnp.sum(q * q, 1), jnp.sum(x * x, 1)
  f = jax.jit(lambda a, b, c, d: knn_kernel.group_minima(
      a, b, c, d, group, block_q, block_k, block_d, num_warps=int(warps)))
  for _ in range(2):
    jax.block_until_ready(f(q, q_sq, x, x_sq))
  return _best_of(lambda: jax.block_until_ready(f(q, q_sq, x, x_sq)))


def recall_float64(queries: np.ndarray, keys: np.ndarray, idx: np.ndarray, block: int = 32
                   ) -> float:
  """Fraction of the returned neighbours [Q, k] that are among each query's k nearest by
  float64 brute force (a neighbour tied with the k-th within 1e-6 counts)."""
  k = idx.shape[1]
  keys64 = keys.astype(np.float64)
  key_sq = (keys64 ** 2).sum(1)
  hits = 0
  for s in range(0, len(queries), block):
    q = queries[s:s + block].astype(np.float64)
    sq = (q ** 2).sum(1)[:, None] - 2 * q @ keys64.T + key_sq[None]
    kth = np.partition(sq, k - 1, axis=1)[:, k - 1]
    got = np.take_along_axis(sq, idx[s:s + block], 1)
    hits += int((got <= kth[:, None] + 1e-6 * np.abs(kth[:, None])).sum())
  return hits / idx.size


def memory(kind: str, m: int, dim: int, num_queries: int, rng) -> tuple[np.ndarray, np.ndarray]:
  """Keys [M, D] and queries [Q, D]. "gaussian": independent normal keys and queries.
  "trajectory": a memory of random-walk trajectories of 1000 steps (step 1% of the spread),
  queries next to its points, so neighbouring keys are near-ties."""
  if kind == "gaussian":
    return (rng.normal(size=(m, dim)).astype(np.float32),
            rng.normal(size=(num_queries, dim)).astype(np.float32))
  length = min(1000, m)
  walks = -(-m // length)
  keys = np.empty((walks * length, dim), np.float32)
  for w in range(walks):
    steps = 0.01 * rng.normal(size=(length, dim)).astype(np.float32)
    keys[w * length:(w + 1) * length] = rng.normal(size=dim) + np.cumsum(steps, axis=0)
  keys = keys[:m]
  queries = keys[rng.integers(0, m, num_queries)] + 0.005 * rng.normal(size=(num_queries, dim))
  return keys, queries.astype(np.float32)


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
  parser.add_argument("--k", type=int, nargs="+", default=[1, 5])
  parser.add_argument("--data", nargs="+", default=["gaussian", "trajectory"],
                      choices=["gaussian", "trajectory"])
  parser.add_argument("--chunk", type=int, default=None, help="knn's default if not given")
  parser.add_argument("--selection", nargs="+", default=["xla"], choices=["xla", "pallas"])
  parser.add_argument("--group", type=int, default=None, help="knn's default if not given")
  parser.add_argument("--kernel-configs", nargs="*", default=[],
                      help="time the fused selection kernel alone at these tiles, "
                           "BQxBKxBD:warps (e.g. 128x128x32:8), beside the matmul")
  parser.add_argument("--reselection", action="store_true",
                      help="also time one float32 re-selection of 32 queries (a second-pass "
                           "round without its loop) per memory and k")
  parser.add_argument("--recall-queries", type=int, default=256,
                      help="queries checked against float64 brute force")
  parser.add_argument("--no-faiss", action="store_true")
  parser.add_argument("--encoder-steps", type=int, default=20)
  args = parser.parse_args(argv)
  print(f"device {_device()} | {os.cpu_count()} CPU cores | queries {args.queries} x "
        f"{args.dim} | selection matmul {retrieval.selection_matmul()}")
  rng = np.random.default_rng(0)
  for kind in args.data:
    for m in args.keys:
      keys, queries = memory(kind, m, args.dim, args.queries, rng)
      flops = 2.0 * args.queries * m * args.dim
      for k, selection in [(k, s) for k in args.k for s in args.selection]:
        try:
          seconds, fast_seconds, matmul_seconds, idx, uncertified = bench_jax(
              keys, queries, args.chunk, k, selection, args.group)
        except Exception as e:   # a kernel that does not lower here is a result to print
          print(f"{kind} M={m:>9,} k={k} selection {selection}: failed: "
                f"{type(e).__name__}: {str(e)[:400]}", flush=True)
          continue
        check = min(args.recall_queries, len(queries))
        recall = recall_float64(queries[:check], keys, idx[:check])
        line = (f"{kind} M={m:>9,} k={k} selection {selection}: knn {1e3 * seconds:.2f} ms "
                f"({args.queries / seconds:,.0f} q/s, {flops / seconds / 1e12:.1f} TFLOP/s) | "
                f"its distance matmul {1e3 * matmul_seconds:.2f} ms "
                f"({flops / matmul_seconds / 1e12:.1f} TFLOP/s) | knn / matmul "
                f"{seconds / matmul_seconds:.2f}x | recall@{k} {recall:.3f} vs float64 "
                f"({check} queries) | second pass {uncertified}/{args.queries} | "
                f"without it {1e3 * fast_seconds:.2f} ms ({fast_seconds / matmul_seconds:.2f}x)")
        if k == 1 and kind == "gaussian" and not args.no_faiss:
          peers = bench_faiss(keys, queries, idx[:, 0])
          if peers is None:
            line += " | faiss-cpu: not installed"
          else:
            flat_qps, hnsw_qps, recall_h, build = peers
            line += (f" | faiss IndexFlatL2 {flat_qps:,.0f} q/s | faiss HNSW {hnsw_qps:,.0f} "
                     f"q/s, recall@1 {recall_h:.3f}, build {build:.0f} s")
        print(line, flush=True)
      for k in args.k if args.reselection else ():
        reselect = bench_reselection(keys, queries, args.chunk, k, args.group)
        print(f"{kind} M={m:>9,} k={k} second pass, one float32 re-selection of 32 queries "
              f"(no loop): {1e3 * reselect:.2f} ms", flush=True)
      for config in args.kernel_configs:
        try:
          kernel_seconds = bench_kernel(keys, queries, args.group or 32, config)
          print(f"{kind} M={m:>9,} fused selection kernel {config}: "
                f"{1e3 * kernel_seconds:.2f} ms ({flops / kernel_seconds / 1e12:.1f} TFLOP/s)",
                flush=True)
        except Exception as e:
          print(f"{kind} M={m:>9,} fused selection kernel {config}: failed: "
                f"{type(e).__name__}: {str(e)[:400]}", flush=True)
  if args.encoder_steps:
    print(f"masked trajectory encoder (seed 001 size, batch 128): "
          f"{bench_encoder(steps=args.encoder_steps):.1f} train steps/s")


if __name__ == "__main__":
  main()
