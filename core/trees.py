"""Pytree operations used by envs, experts, rollouts and evaluators."""

from typing import Callable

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


def scan_batch(init: Callable, step: Callable, xs, length: int, inputs=None):
  """(final carries [B, ...], outputs [T, B, ...]) of B independent sequences of `length`
  steps: `init(x)` is one sequence's first carry from its x (xs: a pytree [B, ...], e.g.
  keys or first states), `step(carry) -> (carry, output)` one step of one sequence, or
  `step(carry, input)` with per-step `inputs` (a pytree [B, T, ...]).

  The same as a vmap of a per-sequence lax.scan, but it scans a vmapped step. Batching a
  scan re-traces its body until the batching of every carry leaf settles, and a leaf
  that starts unbatched (a zero counter, a constant metric) costs one more pass each
  time, nested scans (an env step's physics substeps) inside every one of them: a peg
  expert's rollout traced in 12-14 s that way and in 8 s this way."""
  carry = jax.vmap(init)(xs)
  if inputs is None:
    return jax.lax.scan(lambda c, _: jax.vmap(step)(c), carry, None, length=length)
  time_major = jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), inputs)
  return jax.lax.scan(jax.vmap(step), carry, time_major, length=length)
