"""Nearest-neighbour retrieval in JAX: exact chunked kNN, VINN weighting (MimicTouch),
TaMeSo-bot's random choice among the top k and MimicTouch's per-input normalisation. The
frozen memory that acts with them inside a jitted env step is
`models.retrieval_prior.RetrievalPrior`.

Shapes: Q queries, M database keys, D features, K neighbours, A action dims.
"""

from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np


def _is_concrete(x) -> bool:
  return not isinstance(x, jax.core.Tracer)


def _check_database(keys, name="keys"):
  if keys.ndim != 2:
    raise ValueError(f"{name} must be [M, D], got shape {keys.shape}")
  if keys.shape[0] == 0:
    raise ValueError(f"{name}: the database is empty")
  if _is_concrete(keys) and not np.isfinite(np.asarray(keys)).all():
    bad = int(np.argmax(~np.isfinite(np.asarray(keys)).all(axis=1)))
    raise ValueError(f"{name} holds NaN or inf (first in row {bad}); they would be retrieved")


def _check_queries(queries, keys, k):
  if queries.ndim != 2:
    raise ValueError(f"queries must be [Q, D], got shape {queries.shape}")
  if queries.shape[1] != keys.shape[1]:
    raise ValueError(f"query dimension {queries.shape[1]} does not match the database's "
                     f"{keys.shape[1]}")
  if not 1 <= k <= keys.shape[0]:
    raise ValueError(f"k must be in [1, {keys.shape[0]}] (the database size), got {k}")
  if _is_concrete(queries) and not np.isfinite(np.asarray(queries)).all():
    raise ValueError("queries hold NaN or inf")


def _chunked_topk(sq_dist_fn, num_queries: int, num_keys: int, k: int, chunk: int):
  """Smallest-k of sq_dist_fn(start, size) [Q, size] over key chunks, merged by scan."""
  chunk = min(chunk, num_keys)
  num_chunks = -(-num_keys // chunk)

  def body(carry, c):
    best_d, best_i = carry
    start = c * chunk
    d = sq_dist_fn(start, chunk)                                     # [Q, chunk]
    ids = start + jnp.arange(chunk)
    d = jnp.where(ids[None] < num_keys, d, jnp.inf)                  # padding of the last chunk
    neg, local = jax.lax.top_k(-d, min(k, chunk))
    merged_d = jnp.concatenate([best_d, -neg], axis=1)
    merged_i = jnp.concatenate([best_i, ids[local]], axis=1)
    neg, pick = jax.lax.top_k(-merged_d, k)
    return (-neg, jnp.take_along_axis(merged_i, pick, axis=1)), None

  init = (jnp.full((num_queries, k), jnp.inf), jnp.full((num_queries, k), -1, jnp.int32))
  (best_d, best_i), _ = jax.lax.scan(body, init, jnp.arange(num_chunks))
  return best_d, best_i


def knn(queries: jax.Array, keys: jax.Array, k: int, chunk: int = 65536
        ) -> tuple[jax.Array, jax.Array]:
  """Exact L2 top-k: distances [Q, K] ascending and indices [Q, K] into `keys` [M, D].

  Keys are scanned in chunks of `chunk`, so memory is O(Q * chunk) whatever M is. The
  candidates come from the matmul expansion |q|^2 - 2 q.k + |k|^2; the returned distances
  are recomputed exactly from the differences. Queries holding NaN get indices -1 and
  infinite distances under jit (eager calls raise), so a NaN is never retrieved.
  """
  _check_database(keys)
  _check_queries(queries, keys, k)
  m = keys.shape[0]
  chunk = min(chunk, m)
  pad = (-m) % chunk
  padded = jnp.pad(keys, ((0, pad), (0, 0)))
  key_sq = jnp.sum(padded * padded, axis=1)
  q_sq = jnp.sum(queries * queries, axis=1, keepdims=True)

  def sq_dist(start, size):
    block = jax.lax.dynamic_slice_in_dim(padded, start, size)
    block_sq = jax.lax.dynamic_slice_in_dim(key_sq, start, size)
    return q_sq - 2.0 * queries @ block.T + block_sq[None]

  _, idx = _chunked_topk(sq_dist, queries.shape[0], m, k, chunk)
  exact = jnp.sqrt(jnp.sum((queries[:, None] - keys[idx]) ** 2, axis=-1))
  order = jnp.argsort(exact, axis=1)   # re-sort on the exact distances
  exact = jnp.take_along_axis(exact, order, axis=1)
  idx = jnp.take_along_axis(idx, order, axis=1)
  finite = jnp.all(jnp.isfinite(queries), axis=1, keepdims=True)
  return jnp.where(finite, exact, jnp.inf), jnp.where(finite, idx, -1)


def vinn_weights(distances: jax.Array) -> jax.Array:
  """[..., K] VINN weights softmax(-d) over the neighbours, sorted by distance first
  (one public implementation weights the unsorted distances, pairing weights wrongly)."""
  return jax.nn.softmax(-jnp.sort(distances, axis=-1), axis=-1)


def vinn_action(distances: jax.Array, indices: jax.Array, actions: jax.Array) -> jax.Array:
  """[Q, A] distance-weighted mean of the neighbours' actions (VINN, k = 5 in MimicTouch)."""
  order = jnp.argsort(distances, axis=-1)
  d = jnp.take_along_axis(distances, order, axis=-1)
  i = jnp.take_along_axis(indices, order, axis=-1)
  return jnp.einsum("qk,qka->qa", vinn_weights(d), actions[i])


def random_of_k(rng: jax.Array, indices: jax.Array) -> jax.Array:
  """[Q] one of each query's K neighbours, uniformly (TaMeSo-bot, k = 3)."""
  pick = jax.random.randint(rng, indices.shape[:1], 0, indices.shape[1])
  return jnp.take_along_axis(indices, pick[:, None], axis=1)[:, 0]


def max_pairwise_distance(x: jax.Array, chunk: int = 4096) -> jax.Array:
  """[] largest L2 distance between two rows of `x` [M, D], chunked (O(M^2) work)."""
  _check_database(x, "features")
  m = x.shape[0]
  chunk = min(chunk, m)
  pad = (-m) % chunk
  padded = jnp.pad(x, ((0, pad), (0, 0)))

  def body(best, c):
    block = jax.lax.dynamic_slice_in_dim(padded, c * chunk, chunk)
    d = jnp.sqrt(jnp.maximum(jnp.sum(block ** 2, 1)[:, None] - 2 * block @ x.T
                             + jnp.sum(x ** 2, 1)[None], 0.0))
    valid = (c * chunk + jnp.arange(chunk)) < m
    return jnp.maximum(best, jnp.max(jnp.where(valid[:, None], d, 0.0))), None

  best, _ = jax.lax.scan(body, jnp.zeros(()), jnp.arange(-(-m // chunk)))
  return best


def input_scales(inputs: Sequence[jax.Array]) -> jax.Array:
  """[J] MimicTouch's normalisation: 1 / (max pairwise distance) of each input in the
  database, so that every input's largest distance is 1 (seed 000, appendix D)."""
  scales = []
  for j, x in enumerate(inputs):
    span = max_pairwise_distance(x)
    if _is_concrete(span) and float(span) == 0.0:
      raise ValueError(f"input {j} is constant over the database; it cannot be normalised")
    scales.append(1.0 / span)
  return jnp.stack(scales)


def knn_aggregate(queries: Sequence[jax.Array], keys: Sequence[jax.Array], scales: jax.Array,
                  k: int, chunk: int = 65536) -> tuple[jax.Array, jax.Array]:
  """Top-k by the aggregate distance sum_j scales[j] |q_j - key_j| over J inputs.
  queries[j] [Q, D_j], keys[j] [M, D_j]; returns distances [Q, K], indices [Q, K]. As in
  `knn`, a query holding NaN in any input gets indices -1 and infinite distances under jit
  (eager calls raise)."""
  if len(queries) != len(keys) or len(keys) != scales.shape[0]:
    raise ValueError(f"{len(queries)} query inputs, {len(keys)} key inputs and "
                     f"{scales.shape[0]} scales must agree")
  for j, (q, key) in enumerate(zip(queries, keys)):
    _check_database(key, f"keys[{j}]")
    _check_queries(q, key, k)
  m = keys[0].shape[0]
  if any(key.shape[0] != m for key in keys):
    raise ValueError(f"every input needs the same number of rows, got {[x.shape[0] for x in keys]}")
  chunk = min(chunk, m)
  pad = (-m) % chunk
  padded = [jnp.pad(x, ((0, pad), (0, 0))) for x in keys]

  def dist(start, size):
    total = 0.0
    for j, (q, key) in enumerate(zip(queries, padded)):
      block = jax.lax.dynamic_slice_in_dim(key, start, size)
      sq = jnp.sum(q * q, 1)[:, None] - 2 * q @ block.T + jnp.sum(block * block, 1)[None]
      total = total + scales[j] * jnp.sqrt(jnp.maximum(sq, 0.0))
    return total

  _, idx = _chunked_topk(dist, queries[0].shape[0], m, k, chunk)
  exact = sum(scales[j] * jnp.sqrt(jnp.sum((q[:, None] - key[idx]) ** 2, -1))
              for j, (q, key) in enumerate(zip(queries, keys)))
  order = jnp.argsort(exact, axis=1)
  exact, idx = jnp.take_along_axis(exact, order, 1), jnp.take_along_axis(idx, order, 1)
  finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(q), axis=1) for q in queries]), axis=0)
  return jnp.where(finite[:, None], exact, jnp.inf), jnp.where(finite[:, None], idx, -1)
