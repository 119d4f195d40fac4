"""Sinkhorn and the expert-aligned OT reward against hand-computed cases."""

import itertools

import jax.numpy as jnp
import numpy as np

from models import optimal_transport as ot


def test_sinkhorn_two_by_two_matches_the_closed_form():
  # C = [[0, c], [c, 0]], uniform marginals: P is proportional to K = exp(-C / eps),
  # so P = [[a, b], [b, a]] with a = 0.5 / (1 + e), b = 0.5 e / (1 + e), e = exp(-c / eps)
  c, eps = 1.0, 0.5
  cost = jnp.array([[0.0, c], [c, 0.0]])
  plan = np.asarray(ot.sinkhorn(cost, jnp.full(2, 0.5), jnp.full(2, 0.5), eps, 50))
  e = np.exp(-c / eps)
  a, b = 0.5 / (1 + e), 0.5 * e / (1 + e)
  np.testing.assert_allclose(plan, [[a, b], [b, a]], atol=1e-6)


def test_sinkhorn_marginals_and_small_epsilon_limit_is_the_best_permutation():
  rng = np.random.default_rng(0)
  x, y = rng.normal(size=(4, 2)), rng.normal(size=(4, 2))
  cost = ot.pairwise_cost(jnp.asarray(x), jnp.asarray(y))
  plan = np.asarray(ot.sinkhorn(cost, jnp.full(4, 0.25), jnp.full(4, 0.25), 0.005, 2000))
  np.testing.assert_allclose(plan.sum(1), 0.25, atol=1e-4)
  np.testing.assert_allclose(plan.sum(0), 0.25, atol=1e-4)
  costs = np.linalg.norm(x[:, None] - y[None], axis=-1)
  best = min(itertools.permutations(range(4)), key=lambda p: sum(costs[i, p[i]] for i in range(4)))
  expected = np.zeros((4, 4))
  expected[np.arange(4), best] = 0.25
  np.testing.assert_allclose(plan, expected, atol=2e-3)


def test_ot_step_reward_hand_computed():
  # agent [0, 1], expert [0, 1] in 1-D, eps 0.5: cost [[0, 1], [1, 0]]; the newest step's
  # row of the plan is [b, a]; reward = -2 * (b * 1 + a * 0)
  agent = jnp.array([[0.0], [1.0]])
  expert = jnp.array([[0.0], [1.0]])
  r = float(ot.ot_step_reward(agent, jnp.array([True, True]), expert, epsilon=0.5, iterations=50))
  e = np.exp(-1.0 / 0.5)
  b = 0.5 * e / (1 + e)
  np.testing.assert_allclose(r, -2 * b, atol=1e-6)


def test_ot_step_reward_ignores_invalid_steps_and_is_zero_on_a_perfect_match():
  expert = jnp.array([[0.0], [2.0], [2.0]])
  agent = jnp.array([[5.0], [0.0], [2.0]])       # the first step is padding
  valid = jnp.array([False, True, True])
  r = float(ot.ot_step_reward(agent, valid, expert, epsilon=0.01, iterations=500))
  # mass 1/2 on each valid agent step; the expert's two 2.0 steps absorb the newest one
  # (cost 0), its 0.0 step goes to the older agent step: the newest row costs ~0
  assert abs(r) < 1e-3
  far = float(ot.ot_step_reward(agent.at[-1].set(10.0), valid, expert, epsilon=0.01,
                                iterations=500))
  assert far < -5.0
