"""Nearest-neighbour retrieval in JAX: exact two-stage kNN (`knn`), VINN weighting (MimicTouch),
TaMeSo-bot's random choice among the top k and MimicTouch's per-input normalisation. The
frozen memory that acts with them inside a jitted env step is
`models.retrieval_prior.RetrievalPrior`.

Shapes: Q queries, M database keys, D features, K neighbours, A action dims.
"""

from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from models import knn_kernel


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


# rounding unit of the selection matmul's inputs, by the `matmul` argument of `knn`
_INPUT_ROUNDING = {"f32": 0.0, "tf32": 2.0 ** -10, "bf16": 2.0 ** -8}
_F32_UNIT = 2.0 ** -24


def selection_matmul(platform: str | None = None) -> str:
  """The fastest matmul whose rounding `knn` can bound on `platform` (default: JAX's
  default backend): TF32 tensor cores on an NVIDIA GPU, bf16 on a TPU, float32 elsewhere."""
  platform = platform or jax.default_backend()
  return {"gpu": "tf32", "cuda": "tf32", "tpu": "bf16"}.get(platform, "f32")


def _dot_keys(q: jax.Array, block: jax.Array, matmul: str) -> jax.Array:
  """[Q, C] q @ block.T in the selection precision, accumulated in float32."""
  if matmul == "tf32":
    return jnp.dot(q, block.T, precision="TF32_TF32_F32", preferred_element_type=jnp.float32)
  if matmul == "bf16":
    return jnp.dot(q.astype(jnp.bfloat16), block.astype(jnp.bfloat16).T,
                   preferred_element_type=jnp.float32)
  # float32: a CPU's DEFAULT is full float32 and faster than HIGHEST's code path there
  # (tests/test_retrieval.py checks the bound); elsewhere ask for it
  precision = None if jax.default_backend() == "cpu" else jax.lax.Precision.HIGHEST
  return jnp.dot(q, block.T, precision=precision)


def _pallas_group_minima(q_centred, q_sq, keys, key_sq, group: int, block_q: int = 128,
                         block_k: int = 128, block_d: int = 32) -> jax.Array:
  """[Q, M / G] `knn_kernel.group_minima` on inputs padded to its blocks (padding queries
  dropped, padding features zero, padding keys at infinity)."""
  num_queries, dim = q_centred.shape
  block_k = max(block_k, group)
  pad_q, pad_d = (-num_queries) % block_q, (-dim) % block_d
  pad_k = (-keys.shape[0]) % block_k
  minima = knn_kernel.group_minima(
      jnp.pad(q_centred, ((0, pad_q), (0, pad_d))), jnp.pad(q_sq, (0, pad_q)),
      jnp.pad(keys, ((0, pad_k), (0, pad_d))),
      jnp.pad(key_sq, (0, pad_k), constant_values=jnp.inf), group, block_q, block_k, block_d,
      interpret=jax.default_backend() != "gpu")
  return minima[:num_queries, :keys.shape[0] // group]


def _smallest(values: jax.Array, count: int, block: int = 32) -> tuple[jax.Array, jax.Array]:
  """The `count` smallest entries of each row of `values` [Q, N], ascending [Q, count], and
  their columns [Q, count]. Long rows take two small top-ks in place of one over N: one
  over the minima of `block`-column blocks, then one over the chosen blocks' columns (on
  an H200 everything after the selection kernel, this top-k over 31250 columns first,
  took 3.7-8 ms against the kernel's 12). The values are exactly a full top-k's: each of
  the `count` smallest lies in a block whose minimum is among the `count` smallest block
  minima (ties may name other columns of the same value). Columns past N (padding) hold
  inf."""
  num_queries, n = values.shape
  if n < 8 * block * count:
    neg, cols = jax.lax.top_k(-values, count)
    return -neg, cols
  blocks = jnp.pad(values, ((0, 0), (0, (-n) % block)), constant_values=jnp.inf)
  blocks = blocks.reshape(num_queries, -1, block)                    # [Q, N / block, block]
  _, chosen = jax.lax.top_k(-jnp.min(blocks, axis=2), count)         # [Q, count]
  candidates = jnp.take_along_axis(blocks, chosen[:, :, None], axis=1)
  neg, pick = jax.lax.top_k(-candidates.reshape(num_queries, -1), count)
  cols = jnp.take_along_axis(chosen, pick // block, axis=1) * block + pick % block
  return -neg, cols


def _resolve_matmul(matmul: str) -> str:
  if matmul == "auto":
    return selection_matmul()
  if matmul not in _INPUT_ROUNDING:
    raise ValueError(f"matmul must be 'auto' or one of {tuple(_INPUT_ROUNDING)}, got {matmul!r}")
  return matmul


def distance_matmul(queries: jax.Array, keys: jax.Array, matmul: str = "auto") -> jax.Array:
  """[Q, M] queries @ keys.T in the precision `knn` selects with: the matmul that `knn`'s
  time is measured against (bench.retrieval)."""
  return _dot_keys(queries, keys, _resolve_matmul(matmul))


def _exact_topk(queries: jax.Array, keys: jax.Array, valid: jax.Array, k: int, block: int
                ) -> tuple[jax.Array, jax.Array]:
  """Squared distances [F, k] ascending and indices [F, k] by brute force on the
  differences, `block` keys at a time: `knn`'s path for queries its bound cannot certify."""
  m = keys.shape[0]
  block = min(block, m)
  padded = jnp.pad(keys, ((0, (-m) % block), (0, 0)))

  def sq_dist(start, size):
    rows = jax.lax.dynamic_slice_in_dim(padded, start, size)
    d = jnp.sum((queries[:, None] - rows[None]) ** 2, axis=-1)       # [F, size]
    return jnp.where((start + jnp.arange(size) < valid)[None], d, jnp.inf)

  return _chunked_topk(sq_dist, queries.shape[0], padded.shape[0], k, block)


class _Memory(NamedTuple):
  """`knn`'s keys as both of its passes read them, prepared once per call."""
  keys: jax.Array       # [M, D] as given: the exact distances come from these
  padded: jax.Array     # [M + pad, D] centred, zero past the real keys, a multiple of chunk
  key_sq: jax.Array     # [M + pad] squared norms of `padded`, inf past the real keys
  center: jax.Array     # [D]
  radius: jax.Array     # [] the largest centred key norm
  valid: jax.Array      # [] or int: how many leading rows are keys
  group: int
  chunk: int


def _prepare(keys, chunk, group, num_keys, selection) -> _Memory:
  cpu = jax.default_backend() == "cpu"
  if group is None:   # measured: a CPU pays for the re-ranked keys, a GPU for the top-k
    group = 8 if cpu else 32
  if group < 1:
    raise ValueError(f"group must be >= 1, got {group}")
  m = keys.shape[0]
  valid = m if num_keys is None else num_keys
  real = jnp.arange(m) < valid                                       # [M]
  # distances do not change under a shift; centring shrinks the rounding of the expansion
  if num_keys is None:
    center = jnp.mean(keys, axis=0)
    centred = keys - center
  else:
    center = jnp.sum(jnp.where(real[:, None], keys, 0.0), 0) / jnp.maximum(valid, 1)
    centred = jnp.where(real[:, None], keys - center, 0.0)
  group = min(group, m) if selection == "xla" else group
  if chunk is None:   # measured: a CPU's caches favour small blocks, a GPU's launches large
    chunk = 8192 if cpu else 65536
  chunk = max(group, min(chunk, -(-m // group) * group) // group * group)
  padded = jnp.pad(centred, ((0, (-m) % chunk), (0, 0)))
  key_sq = jnp.sum(padded * padded, axis=1)
  radius = jnp.sqrt(jnp.max(jnp.where(jnp.arange(padded.shape[0]) < valid, key_sq, 0.0)))
  key_sq = jnp.where(jnp.arange(padded.shape[0]) < valid, key_sq, jnp.inf)   # padding: never near
  return _Memory(keys, padded, key_sq, center, radius, valid, group, chunk)


def _select_certified(queries, memory: _Memory, k, extra_groups, matmul, selection):
  """The selection and exact stages of `knn`: squared distances [Q, k] and indices
  [Q, k], which queries [Q] the rounding bound could not certify, and which are finite
  [Q]."""
  if selection == "pallas":   # the kernel's dot is TF32 (exact float32 when interpreted)
    matmul = "tf32"
  keys, padded, key_sq, valid = memory.keys, memory.padded, memory.key_sq, memory.valid
  group, chunk = memory.group, memory.chunk
  m, dim = keys.shape
  q_centred = queries - memory.center
  q_sq = jnp.sum(q_centred * q_centred, axis=1, keepdims=True)
  num_groups = padded.shape[0] // group
  per_chunk = chunk // group
  selected = min(k + (max(4, k) if extra_groups is None else extra_groups), num_groups)
  kept = min(selected + 1, num_groups)       # one more: the nearest group left out

  def group_minima(start, size):
    block = jax.lax.dynamic_slice_in_dim(padded, start, size)
    block_sq = jax.lax.dynamic_slice_in_dim(key_sq, start, size)
    approx = q_sq - 2.0 * _dot_keys(q_centred, block, matmul) + block_sq[None]   # [Q, C]
    return jnp.min(approx.reshape(approx.shape[0], size // group, group), axis=-1)

  num_queries = queries.shape[0]

  def body(carry, c):
    best, best_g = carry
    minima = group_minima(c * chunk, chunk)                          # [Q, C / G]
    ids = c * per_chunk + jnp.arange(per_chunk)
    neg, pick = jax.lax.top_k(-jnp.concatenate([best, minima], 1), kept)
    merged_g = jnp.concatenate([best_g, jnp.broadcast_to(ids, minima.shape)], 1)
    return (-neg, jnp.take_along_axis(merged_g, pick, 1)), None

  if selection == "pallas":
    minima = _pallas_group_minima(q_centred, q_sq[:, 0], padded, key_sq, group)
    best, best_g = _smallest(minima, kept)                           # [Q, kept]
  else:
    init = (jnp.full((num_queries, kept), jnp.inf),
            jnp.full((num_queries, kept), -1, jnp.int32))
    (best, best_g), _ = jax.lax.scan(body, init, jnp.arange(padded.shape[0] // chunk))

  # exact squared distances of every key in the selected groups, from the raw inputs
  cand = (best_g[:, :selected, None] * group + jnp.arange(group)).reshape(num_queries, -1)
  rows = jnp.take(keys, jnp.clip(cand, 0, m - 1), axis=0)            # [Q, S * G, D]
  cand_sq = jnp.sum((queries[:, None] - rows) ** 2, axis=-1)
  cand_sq = jnp.where((cand >= 0) & (cand < valid), cand_sq, jnp.inf)   # -1: no group yet
  neg, pick = jax.lax.top_k(-cand_sq, k)
  exact_sq, idx = -neg, jnp.take_along_axis(cand, pick, 1)

  # Certificate. With r = |q - c| and R = max |k - c| (c the centre), the expansion's error
  # is at most bound (r + R)^2: the dot's 2 u_in + u_in^2 + D u of r R, doubled, is at most
  # (u_in + ...) (r + R)^2 / 2 since 2 r R <= (r + R)^2 / 2; the two norms' D u (r^2 + R^2);
  # the two sums' 2 u and the centring's 2 u of (r + R)^2 (u: float32's unit roundoff). So
  # a key of a group left out lies at least (its group's computed minimum) - slack away; if
  # that exceeds the k-th exact distance (rounded by at most (D + 2) u), none is nearer.
  u_in = _INPUT_ROUNDING[matmul]
  # (2.2 D, not 1.6 D: a tensor core may truncate its float32 sums, doubling their u)
  bound = 1.01 * (u_in + u_in ** 2 + (2.2 * dim + 5) * _F32_UNIT)
  slack = bound * (jnp.sqrt(q_sq[:, 0]) + memory.radius) ** 2
  left_out = best[:, selected] if kept > selected else jnp.full((num_queries,), jnp.inf)
  kth = exact_sq[:, -1] * (1.0 + (dim + 2) * _F32_UNIT)
  finite = jnp.all(jnp.isfinite(queries), axis=1)
  pending = finite & ~(left_out - slack >= kth)

  return exact_sq, idx, pending, finite


def _fallback_memory(memory: _Memory, fallback_batch: int) -> _Memory:
  """`memory` for the second pass's `fallback_batch` queries: the keys in far fewer,
  larger chunks ([F, chunk] distances at most 2^25 floats), since each chunk of the scan
  is a handful of small kernels whatever its size."""
  chunks = memory.padded.shape[0] // memory.chunk
  per_scan = max(1, min(chunks, 2 ** 25 // (fallback_batch * memory.chunk)))
  per_scan = max(j for j in range(1, per_scan + 1) if chunks % j == 0)
  return memory._replace(chunk=memory.chunk * per_scan)


def knn_with_stats(queries: jax.Array, keys: jax.Array, k: int, chunk: int | None = None,
                   group: int | None = None, extra_groups: int | None = None,
                   matmul: str = "auto", fallback_batch: int = 32,
                   num_keys: jax.Array | int | None = None, selection: str = "xla",
                   second_pass: bool = True) -> tuple[jax.Array, jax.Array, jax.Array]:
  """`knn`, and how many queries [] its rounding bound could not certify (those took the
  second pass). See `knn` for the arguments. `second_pass=False` skips it, so the
  uncertified queries' neighbours may be inexact: for timing the stages apart."""
  _check_database(keys)
  _check_queries(queries, keys, k)
  queries, keys = jnp.asarray(queries), jnp.asarray(keys)
  matmul = _resolve_matmul(matmul)
  if selection not in ("xla", "pallas"):
    raise ValueError(f"selection must be 'xla' or 'pallas', got {selection!r}")
  memory = _prepare(keys, chunk, group, num_keys, selection)
  exact_sq, idx, pending, finite = _select_certified(queries, memory, k, extra_groups, matmul,
                                                     selection)
  valid = memory.valid
  block = max(256, 2 ** 25 // (fallback_batch * keys.shape[1]))
  fallback_memory = _fallback_memory(memory, fallback_batch)

  def uncertified(state):
    return jnp.any(state[2])

  def refine(state):
    """Up to `fallback_batch` uncertified queries: the selection again in float32 (one
    matmul, the bound ~30x tighter than TF32's), then brute force on the differences for
    any it still cannot certify."""
    d_sq, ids, todo = state
    rows_f = jnp.nonzero(todo, size=fallback_batch, fill_value=0)[0]          # [F]
    take = todo[rows_f]
    q_f = queries[rows_f]
    if matmul == "f32" and selection == "xla":   # the first pass was this one already
      f_sq, f_ids = _exact_topk(q_f, keys, valid, k, block)
    else:
      f_sq, f_ids, still, _ = _select_certified(q_f, fallback_memory, k, extra_groups, "f32",
                                                "xla")
      b_sq, b_ids = jax.lax.cond(jnp.any(still & take),
                                 lambda: _exact_topk(q_f, keys, valid, k, block),
                                 lambda: (f_sq, f_ids))
      f_sq = jnp.where(still[:, None], b_sq, f_sq)
      f_ids = jnp.where(still[:, None], b_ids, f_ids)
    d_sq = d_sq.at[rows_f].set(jnp.where(take[:, None], f_sq, d_sq[rows_f]))
    ids = ids.at[rows_f].set(jnp.where(take[:, None], f_ids, ids[rows_f]))
    return d_sq, ids, todo.at[rows_f].set(False)

  if second_pass:
    exact_sq, idx, _ = jax.lax.while_loop(uncertified, refine, (exact_sq, idx, pending))
  dist = jnp.sqrt(exact_sq)
  keep = finite[:, None] & jnp.isfinite(dist)
  return (jnp.where(finite[:, None], dist, jnp.inf), jnp.where(keep, idx, -1),
          jnp.sum(pending))


def knn(queries: jax.Array, keys: jax.Array, k: int, chunk: int | None = None,
        group: int | None = None,
        extra_groups: int | None = None, matmul: str = "auto", fallback_batch: int = 32,
        num_keys: jax.Array | int | None = None, selection: str = "xla"
        ) -> tuple[jax.Array, jax.Array]:
  """Exact L2 top-k: distances [Q, K] ascending and indices [Q, K] into `keys` [M, D].

  Two stages. Selection: one matmul pass over the keys, `chunk` at a time (default 8192
  on a CPU, 65536 elsewhere; `group` 8 on a CPU, 32 elsewhere), in the fastest
  precision whose rounding can be bounded (`matmul`: "auto" is TF32 on a GPU, bf16 on a
  TPU, float32 elsewhere), keeping only the minimum of each `group` consecutive keys, so
  no per-key top-k runs over the [Q, M] distances. The k + `extra_groups` groups with the
  smallest minima hold the k nearest keys up to rounding. Exact stage: those groups' keys
  get their distances from the differences, in float32. A query is certified when the
  nearest group left out cannot hold a nearer key even at the bound of the selection's
  rounding; the rest (near-ties, such as consecutive steps of a trajectory, under a coarse
  matmul) go through a second pass, `fallback_batch` at a time: the selection in float32,
  then brute force on the differences for what that cannot certify either, so the result
  is exact either way.

  `selection="pallas"` computes the group minima in one GPU kernel (`models.knn_kernel`,
  TF32; `group` a power of two >= 16) that never writes the [Q, M] distances; elsewhere it
  runs interpreted, for tests.

  `num_keys` (may be traced): only the first `num_keys` rows are keys; the rest is padding.
  Queries holding NaN get indices -1 and infinite distances under jit (eager calls raise),
  so a NaN is never retrieved; so does any neighbour slot past the real keys.
  """
  dist, idx, _ = knn_with_stats(queries, keys, k, chunk, group, extra_groups, matmul,
                                fallback_batch, num_keys, selection)
  return dist, idx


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
