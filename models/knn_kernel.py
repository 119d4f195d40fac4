"""The selection stage of `models.retrieval.knn` as one GPU kernel (Pallas on Triton).

XLA writes the [Q, M] product of the distance matmul to memory and reads it back to take
each group's minimum: at 4096 queries and 1M keys that is 16 GB each way, as long as the
matmul itself. Here each program multiplies a [BQ, D] block of queries by a [BK, D] block
of keys on the tensor cores (TF32, float32 accumulation) and writes only the minima of
|q|^2 - 2 q.k + |k|^2 over each G of those keys.

Shapes: Q queries, M keys (both padded by the caller to the blocks), D features, G keys
per group.
"""

import jax
import jax.numpy as jnp
from jax.experimental import pallas as pl
from jax.experimental.pallas import triton as plgpu


def group_minima(queries: jax.Array, query_sq: jax.Array, keys: jax.Array, key_sq: jax.Array,
                 group: int, block_q: int = 128, block_k: int = 128, block_d: int = 32,
                 num_warps: int = 4, num_stages: int = 3, interpret: bool = False) -> jax.Array:
  """[Q, M / G] the minimum over each `group` consecutive keys of the expanded squared
  distance, from queries [Q, D], their squared norms [Q], keys [M, D] and theirs [M] (inf
  for a padding key). Each program computes a [block_q, block_k] tile. Q must divide by
  `block_q`, M by `block_k`, `block_k` by `group` and D by `block_d`; all powers of two,
  the blocks at least 16 (Triton's dot). `interpret` runs it on any backend, for tests.
  The default tile and warps were the fastest of five on an H200 (BENCHMARKS.md,
  2026-12-24: 11.3 ms at 1M x 256 x 4096, against 12.3 ms with 8 warps)."""
  num_queries, dim = queries.shape
  num_keys = keys.shape[0]
  for name, size, block in (("queries", num_queries, block_q), ("keys", num_keys, block_k),
                            ("features", dim, block_d), ("block_k", block_k, group)):
    if size % block:
      raise ValueError(f"{name}: {size} does not divide into blocks of {block}")
  per_tile = block_k // group

  def kernel(q_ref, q_sq_ref, k_ref, k_sq_ref, out_ref):
    def accumulate(step, acc):
      cols = pl.ds(pl.multiple_of(step * block_d, block_d), block_d)
      return acc + plgpu.dot(q_ref[:, cols], k_ref[:, cols], trans_b=True, allow_tf32=True)

    acc = jax.lax.fori_loop(0, dim // block_d, accumulate,
                            jnp.zeros((block_q, block_k), jnp.float32))
    dist = q_sq_ref[...][:, None] - 2.0 * acc + k_sq_ref[...][None, :]
    out_ref[...] = jnp.min(dist.reshape(block_q, per_tile, group), axis=2)

  # the first grid axis varies fastest: consecutive programs share one block of keys, so
  # the keys stream through once while the queries stay in L2
  return pl.pallas_call(
      kernel,
      out_shape=jax.ShapeDtypeStruct((num_queries, num_keys // group), jnp.float32),
      grid=(num_queries // block_q, num_keys // block_k),
      in_specs=[pl.BlockSpec((block_q, dim), lambda i, j: (i, 0)),
                pl.BlockSpec((block_q,), lambda i, j: (i,)),
                pl.BlockSpec((block_k, dim), lambda i, j: (j, 0)),
                pl.BlockSpec((block_k,), lambda i, j: (j,))],
      out_specs=pl.BlockSpec((block_q, per_tile), lambda i, j: (i, j)),
      compiler_params=plgpu.CompilerParams(num_warps=num_warps, num_stages=num_stages),
      interpret=interpret,
  )(queries, query_sq, keys, key_sq)
