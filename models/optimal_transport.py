"""Entropic optimal transport (Sinkhorn, log domain) and the expert-aligned reward of
optimal-transport imitation (MimicTouch appendix E.1; ROT/FISH-style rewards).

The reward of a step is minus the transport cost that the plan between the agent's
recent trajectory and a demonstration's assigns to that step. Shapes: W agent steps,
V demonstration steps, F features.
"""

import jax
import jax.numpy as jnp

from core.numerics import safe_norm


def pairwise_cost(x: jax.Array, y: jax.Array) -> jax.Array:
  """[W, V] Euclidean distances between rows of x [W, F] and y [V, F] (safe at 0)."""
  return safe_norm(x[:, None] - y[None])


def sinkhorn(cost: jax.Array, a: jax.Array, b: jax.Array, epsilon: float,
             iterations: int) -> jax.Array:
  """Entropic OT plan [W, V] between marginals a [W] and b [V] (each summing to 1) for
  `cost` [W, V]: argmin <P, C> - epsilon H(P), by `iterations` log-domain Sinkhorn
  updates. Zero-mass rows or columns get zero plan."""
  log_a = jnp.where(a > 0, jnp.log(jnp.where(a > 0, a, 1.0)), -jnp.inf)
  log_b = jnp.where(b > 0, jnp.log(jnp.where(b > 0, b, 1.0)), -jnp.inf)
  log_k = -cost / epsilon

  def lse(x, axis):
    m = jnp.max(x, axis=axis, keepdims=True)
    m = jnp.where(jnp.isfinite(m), m, 0.0)
    return jnp.squeeze(m, axis) + jnp.log(jnp.sum(jnp.exp(x - m), axis=axis))

  def body(carry, _):
    f, g = carry
    f = jnp.where(a > 0, log_a - lse(log_k + g[None], axis=1), -jnp.inf)
    g = jnp.where(b > 0, log_b - lse(log_k + f[:, None], axis=0), -jnp.inf)
    return (f, g), None

  f0, g0 = jnp.zeros_like(a), jnp.zeros_like(b)
  (f, g), _ = jax.lax.scan(body, (f0, g0), None, length=iterations)
  return jnp.exp(f[:, None] + log_k + g[None])


def ot_step_reward(agent: jax.Array, agent_valid: jax.Array, expert: jax.Array,
                   epsilon: float = 0.05, iterations: int = 50) -> jax.Array:
  """[] reward of the newest agent step: minus its row of the transport cost.

  agent [W, F], oldest first, the newest step last; agent_valid [W] marks real steps
  (early in an episode the window is not yet full); expert [V, F] a demonstration
  segment. Mass is uniform over the valid agent steps and over the expert steps, and the
  newest step's cost row is scaled by the number of valid steps, so that a perfect
  match scores 0 and each step's reward is on the scale of one feature distance.
  """
  a = agent_valid.astype(jnp.float32)
  count = jnp.maximum(jnp.sum(a), 1.0)
  a = a / count
  b = jnp.full((expert.shape[0],), 1.0 / expert.shape[0])
  cost = pairwise_cost(agent, expert)
  plan = sinkhorn(cost, a, b, epsilon, iterations)
  return -count * jnp.sum(plan[-1] * cost[-1])
