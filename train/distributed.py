"""Multi-host start-up: `jax.distributed.initialize()` when this process is one of several.

Detected launches:
- SLURM: `srun` with more than one task (SLURM_NTASKS > 1); JAX reads the rest from SLURM.
- Kubernetes indexed Jobs / any launcher: JAX_COORDINATOR_ADDRESS (host:port of process 0),
  JAX_NUM_PROCESSES and JAX_PROCESS_ID.
A single process (the default) initialises nothing. Call before any other JAX work.
"""

import os

import jax


def maybe_initialize() -> bool:
  """Initialise jax.distributed if launched as one of several processes; returns whether."""
  env = os.environ
  if "JAX_COORDINATOR_ADDRESS" in env:
    missing = [k for k in ("JAX_NUM_PROCESSES", "JAX_PROCESS_ID") if k not in env]
    if missing:
      raise ValueError(f"JAX_COORDINATOR_ADDRESS is set but {missing} are not")
    jax.distributed.initialize(coordinator_address=env["JAX_COORDINATOR_ADDRESS"],
                               num_processes=int(env["JAX_NUM_PROCESSES"]),
                               process_id=int(env["JAX_PROCESS_ID"]))
    return True
  if int(env.get("SLURM_NTASKS", "1")) > 1:
    jax.distributed.initialize()
    return True
  return False
