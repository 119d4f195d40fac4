"""The one place that reads MJX's private `Data._impl` (mujoco-mjx 3.17.0, pinned in
pyproject.toml). MJX-JAX keeps contacts and constraint forces there; the public
`data.contact` is deprecated. tests/test_mjx_internals.py checks these fields against the
pinned version, so an upgrade that moves them fails there, not deep inside an env step."""

import jax
from mujoco import mjx

PINNED_MJX_VERSION = "3.17.0"


def contacts(data: mjx.Data):
  """The contact struct of `data` (fields such as dist [C], geom [C, 2], frame [C, 3, 3],
  efc_address [C])."""
  return data._impl.contact


def efc_force(data: mjx.Data) -> jax.Array:
  """[E] constraint forces of `data`'s constraint rows."""
  return data._impl.efc_force


def contact_slots(data: mjx.Data) -> int:
  """How many contact slots MJX allocates for `data`'s model."""
  return int(data._impl.ncon)


def collision_pairs(mj_model) -> int:
  """How many geom pairs MJX's collision driver checks every step for `mj_model` (its
  `<pair>`s and the contype/conaffinity-filtered body pairs), before its own culling."""
  from mujoco.mjx._src import collision_driver  # noqa: PLC0415 (private, pinned above)
  return sum(1 for _ in collision_driver.geom_pairs(mj_model))
