"""The selection stage of `models.retrieval.knn` as one GPU kernel (Pallas on Triton).

XLA writes the [Q, M] product of the distance matmul to memory and reads it back to take
each group's minimum: at 4096 queries and 1M keys that is 16 GB each way, as long as the
matmul itself. Here each program multiplies a [BQ, D] block of queries by a [G, D] block
of keys on the tensor cores (TF32, float32 accumulation) and writes only the BQ minima of
|q|^2 - 2 q.k + |k|^2 over those G keys.

Shapes: Q queries, M keys (both padded by the caller to the blocks), D features, G keys
per group, BQ queries per block.
"""

import jax
import jax.numpy as jnp
from jax.experimental import pallas as pl
from jax.experimental.pallas import triton as plgpu


def group_minima(queries: jax.Array, query_sq: jax.Array, keys: jax.Array, key_sq: jax.Array,
                 group: int, block_q: int = 64, block_d: int = 32, num_warps: int = 4,
                 num_stages: int = 3, interpret: bool = False) -> jax.Array:
  """[Q, M / G] the minimum over each `group` consecutive keys of the expanded squared
  distance, from queries [Q, D], their squared norms [Q], keys [M, D] and theirs [M] (inf
  for a padding key). Q must divide by `block_q`, M by `group`, D by `block_d`; the three
  are powers of two of at least 16 (Triton's dot). `interpret` runs it on any backend."""
  num_queries, dim = queries.shape
  num_keys = keys.shape[0]
  for name, size, block in (("queries", num_queries, block_q), ("keys", num_keys, group),
                            ("features", dim, block_d)):
    if size % block:
      raise ValueError(f"{name}: {size} does not divide into blocks of {block}")

  def kernel(q_ref, q_sq_ref, k_ref, k_sq_ref, out_ref):
    acc = jnp.zeros((block_q, group), jnp.float32)
    for start in range(0, dim, block_d):
      a = q_ref[:, pl.ds(start, block_d)]
      b = k_ref[:, pl.ds(start, block_d)]
      acc += plgpu.dot(a, b, trans_b=True, allow_tf32=True)
    dist = q_sq_ref[...][:, None] - 2.0 * acc + k_sq_ref[...][None, :]
    out_ref[...] = jnp.min(dist, axis=1)

  # the first grid axis varies fastest: consecutive programs share one block of keys, so
  # the keys stream through once while the queries stay in L2
  minima = pl.pallas_call(
      kernel,
      out_shape=jax.ShapeDtypeStruct((num_keys // group, num_queries), jnp.float32),
      grid=(num_queries // block_q, num_keys // group),
      in_specs=[pl.BlockSpec((block_q, dim), lambda i, j: (i, 0)),
                pl.BlockSpec((block_q,), lambda i, j: (i,)),
                pl.BlockSpec((group, dim), lambda i, j: (j, 0)),
                pl.BlockSpec((group,), lambda i, j: (j,))],
      out_specs=pl.BlockSpec((None, block_q), lambda i, j: (j, i)),
      compiler_params=plgpu.CompilerParams(num_warps=num_warps, num_stages=num_stages),
      interpret=interpret,
  )(queries, query_sq, keys, key_sq)
  return minima.T
