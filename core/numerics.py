"""Numerics that stay differentiable where the textbook form is not."""

import jax
import jax.numpy as jnp

_TINY = 1e-20


def safe_norm(x: jax.Array, axis: int = -1) -> jax.Array:
  """Euclidean norm whose gradient is finite (zero) at x = 0."""
  return jnp.sqrt(jnp.sum(x * x, axis=axis) + _TINY)
