"""The tactile memory sharded over devices: each device holds a slice of the keys, finds
its own top-k with `retrieval.knn`, and the candidates are merged across devices. The
result equals the single-device `knn` (indices exactly; distances are computed the same
way, from the differences).

  mesh = jax.make_mesh((jax.device_count(),), ("data",))
  memory = shard_keys(keys, mesh)              # [M, D] -> rows spread over "data"
  distances, indices = sharded_knn(queries, memory, k=5)

Shapes: Q queries, M keys, D features, S devices on the mesh axis.
"""

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from models import retrieval

PAD_VALUE = 1e15   # padding rows: farther than any real key, never in a top-k before one


@struct.dataclass
class ShardedKeys:
  keys: jax.Array                                   # [S * per_shard, D], rows sharded
  num_keys: int = struct.field(pytree_node=False)   # M, the real rows
  mesh: Mesh = struct.field(pytree_node=False)
  axis: str = struct.field(pytree_node=False, default="data")


def shard_keys(keys, mesh: Mesh, axis: str = "data") -> ShardedKeys:
  """Pad `keys` [M, D] to a multiple of the axis size and spread its rows over `axis`."""
  keys = jnp.asarray(keys)
  retrieval._check_database(keys)
  shards = mesh.shape[axis]
  m = keys.shape[0]
  per = -(-m // shards)
  padded = jnp.pad(keys, ((0, per * shards - m), (0, 0)), constant_values=PAD_VALUE)
  placed = jax.device_put(padded, NamedSharding(mesh, P(axis, None)))
  return ShardedKeys(keys=placed, num_keys=m, mesh=mesh, axis=axis)


def sharded_knn(queries: jax.Array, memory: ShardedKeys, k: int, chunk: int = 65536
                ) -> tuple[jax.Array, jax.Array]:
  """Exact L2 top-k over sharded keys: distances [Q, k] ascending and global indices
  [Q, k], replicated on every device. Same errors as `retrieval.knn`."""
  m, axis = memory.num_keys, memory.axis
  if queries.ndim != 2 or queries.shape[1] != memory.keys.shape[1]:
    raise ValueError(f"queries must be [Q, {memory.keys.shape[1]}], got shape {queries.shape}")
  if not 1 <= k <= m:
    raise ValueError(f"k must be in [1, {m}] (the database size), got {k}")
  if retrieval._is_concrete(queries) and not np.isfinite(np.asarray(queries)).all():
    raise ValueError("queries hold NaN or inf")
  per = memory.keys.shape[0] // memory.mesh.shape[axis]
  local_k = min(k, per)

  def local(q, shard):
    real_rows = jnp.clip(m - jax.lax.axis_index(axis) * per, 0, per)
    d, i = retrieval.knn(q, shard, local_k, chunk, num_keys=real_rows)
    global_i = i + jax.lax.axis_index(axis) * per
    real = (i >= 0) & (global_i < m)
    d = jnp.where(real, d, jnp.inf)
    all_d = jax.lax.all_gather(d, axis, axis=1, tiled=True)          # [Q, S * local_k]
    all_i = jax.lax.all_gather(jnp.where(real, global_i, -1), axis, axis=1, tiled=True)
    neg, pick = jax.lax.top_k(-all_d, k)
    return -neg, jnp.take_along_axis(all_i, pick, axis=1)

  run = jax.shard_map(local, mesh=memory.mesh, in_specs=(P(), P(axis, None)),
                      out_specs=(P(), P()), check_vma=False)
  return run(queries, memory.keys)
