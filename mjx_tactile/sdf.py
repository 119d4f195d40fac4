"""Signed distances of MuJoCo primitives, as C MuJoCo's tactile sensor evaluates them.

The formulas are MuJoCo's own (engine_collision_sdf.c, `geomDistance`), not the textbook
ones: the inside of a box uses a unit gradient that rotates from radial to the face
normals, and the ellipsoid uses the first-order bound k0 (k0 - 1) / k1. All norms are
safe at zero so that `jax.grad` through a taxel lying exactly on a centre or an axis is
finite.
"""

import jax
import jax.numpy as jnp
import mujoco

from core.numerics import safe_norm


def plane(x: jax.Array, size: jax.Array) -> jax.Array:
  del size
  return x[..., 2]


def sphere(x: jax.Array, size: jax.Array) -> jax.Array:
  return safe_norm(x) - size[0]


def capsule(x: jax.Array, size: jax.Array) -> jax.Array:
  z = x[..., 2] - jnp.clip(x[..., 2], -size[1], size[1])
  return safe_norm(jnp.stack([x[..., 0], x[..., 1], z], axis=-1)) - size[0]


def cylinder(x: jax.Array, size: jax.Array) -> jax.Array:
  radial = safe_norm(x[..., :2]) - size[0]
  axial = jnp.abs(x[..., 2]) - size[1]
  a = jnp.stack([radial, axial], axis=-1)
  return jnp.minimum(jnp.max(a, axis=-1), 0.0) + safe_norm(jnp.maximum(a, 0.0))


def box(x: jax.Array, size: jax.Array) -> jax.Array:
  a = jnp.abs(x) - size
  outside = jnp.any(a >= 0, axis=-1)
  dist_outside = safe_norm(jnp.maximum(a, 0.0)) + jnp.minimum(jnp.max(a, axis=-1), 0.0)
  # Inside: MuJoCo's radialField3d. a < 0 on this branch; guard the other one so that
  # neither branch divides by zero (a NaN in an unused where-branch poisons the gradient).
  a_in = jnp.where(outside[..., None], -1.0, a)
  field = -size / a_in
  field = field / safe_norm(field)[..., None]
  t = -a_in / jnp.abs(field)
  dist_inside = -jnp.min(t, axis=-1)
  return jnp.where(outside, dist_outside, dist_inside)


def ellipsoid(x: jax.Array, size: jax.Array) -> jax.Array:
  a = x / size
  k0 = safe_norm(a)
  k1 = safe_norm(a / size)
  return k0 * (k0 - 1.0) / k1


DISTANCE_BY_GEOM_TYPE = {
    int(mujoco.mjtGeom.mjGEOM_PLANE): plane,
    int(mujoco.mjtGeom.mjGEOM_SPHERE): sphere,
    int(mujoco.mjtGeom.mjGEOM_CAPSULE): capsule,
    int(mujoco.mjtGeom.mjGEOM_ELLIPSOID): ellipsoid,
    int(mujoco.mjtGeom.mjGEOM_CYLINDER): cylinder,
    int(mujoco.mjtGeom.mjGEOM_BOX): box,
}
