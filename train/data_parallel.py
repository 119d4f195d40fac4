"""Data parallelism for the Flax trainers with `jax.sharding`: one mesh axis "data" over
every device, params and optimizer state replicated, batches split along their first
axis. The jitted train step is unchanged: XLA partitions it and all-reduces the
gradients. On one device this is a no-op, so one config serves 1 to N devices.

Multi-host: call `jax.distributed.initialize()` before anything else (see README); the
mesh then spans every process's devices and each process feeds its own batch slice.
"""

import jax
from jax.sharding import AxisType, Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

AXIS = "data"


def data_mesh() -> Mesh:
  # Auto axes: XLA propagates shardings through unannotated code (dropout masks, say);
  # jax's default Explicit axes would demand annotations everywhere
  return jax.make_mesh((jax.device_count(),), (AXIS,), axis_types=(AxisType.Auto,))


def check_batch(batch_size: int, mesh: Mesh, field: str = "batch_size") -> None:
  n = mesh.shape[AXIS]
  if batch_size % n:
    raise ValueError(f"{field} ({batch_size}) must be a multiple of the device count ({n})")


def replicate(tree, mesh: Mesh):
  """Every leaf of `tree` on every device of `mesh`."""
  return jax.device_put(tree, NamedSharding(mesh, P()))


def shard_batch(tree, mesh: Mesh):
  """Every leaf of `tree` split along its first axis over the mesh."""
  return jax.device_put(tree, NamedSharding(mesh, P(AXIS)))
