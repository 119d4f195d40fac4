"""Pytree operations used by envs, experts, rollouts and evaluators."""

import jax
import jax.numpy as jnp


def tree_where(pred: jax.Array, on_true, on_false):
  """Leaf-wise `jnp.where(pred, on_true, on_false)` of two pytrees of one structure.
  `pred` has the leading (batch) shape of the leaves, e.g. [] or [B]; it is broadcast
  over each leaf's trailing dimensions."""
  def select(a, b):
    return jnp.where(jnp.reshape(pred, jnp.shape(pred) + (1,) * (jnp.ndim(a) - jnp.ndim(pred))),
                     a, b)
  return jax.tree.map(select, on_true, on_false)
