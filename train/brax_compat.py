"""One compat shim for brax 0.14.2 under jax >= 0.10.

brax 0.14.2 (the newest on PyPI) calls `jax.device_put_replicated`, which jax 0.10
removed, so `brax.training.agents.ppo.train` fails with AttributeError. `install()` puts
back the drop-in that JAX's pmap migration guide gives: stack one copy per device and
place the stack with a sharding over those devices. Delete this module once brax ships
its own fix (google/brax issue 671).
"""

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec


def device_put_replicated(x, devices):
  """Every leaf of `x` as [len(devices), ...], one replica on each device."""
  sharding = NamedSharding(Mesh(np.asarray(devices), ("replica",)), PartitionSpec("replica"))
  return jax.tree.map(
      lambda v: jax.device_put(jnp.stack([jnp.asarray(v)] * len(devices)), sharding), x)


def install() -> None:
  """Give `jax` its removed `device_put_replicated` back, if it lacks one."""
  if not hasattr(jax, "device_put_replicated"):
    jax.device_put_replicated = device_put_replicated
