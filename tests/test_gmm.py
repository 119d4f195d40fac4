"""models/gmm.py against SciPy and NumPy: the mixture's log-density (with a mode of
near-zero weight and a std at the 1e-4 clip), the tanh-squashed density by a change of
variables and by integrating to 1, sampling statistics, vmap against a loop, and the
head's std floor and masked sequence NLL."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import special, stats

from models import gmm


def key(seed):
  return jax.random.key(seed, impl="unsafe_rbg")


def scipy_log_prob(logits, means, stds, x):
  """log sum_k w_k prod_a N(x_a; mu_ka, s_ka^2), float64."""
  log_w = np.asarray(logits, np.float64) - special.logsumexp(np.asarray(logits, np.float64))
  component = stats.norm.logpdf(np.asarray(x, np.float64)[None], np.asarray(means, np.float64),
                                np.asarray(stds, np.float64)).sum(-1)
  return special.logsumexp(log_w + component)


@pytest.fixture(scope="module")
def mixture():
  """K = 3, A = 2: the second mode has logit -30 and a std at the 1e-4 clip in one axis."""
  logits = np.array([0.3, -30.0, 1.0], np.float32)
  means = np.array([[0.2, -0.4], [3.0, 2.5], [-0.6, 0.3]], np.float32)
  stds = np.array([[0.3, 0.5], [gmm.MIN_STD, 0.2], [0.4, 0.25]], np.float32)
  return logits, means, stds


def test_log_prob_matches_scipy_including_a_negligible_narrow_mode(mixture):
  logits, means, stds = mixture
  xs = np.array([[0.1, -0.2], [-1.0, 0.8], [2.5, -2.0],
                 [3.0 + 3e-5, 2.4],      # on the near-zero-weight mode, inside its clip std
                 [3.0, 2.5]], np.float32)
  got = jax.jit(jax.vmap(gmm.gmm_log_prob, (None, None, None, 0)))(logits, means, stds, xs)
  want = [scipy_log_prob(logits, means, stds, x) for x in xs]
  np.testing.assert_allclose(np.asarray(got), want, rtol=2e-5, atol=1e-4)
  # on the narrow mode its term dominates despite the weight e^-30 (the others are far)
  assert want[-1] > scipy_log_prob(logits[[0, 2]], means[[0, 2]], stds[[0, 2]], xs[-1]) + 5
  grads = jax.grad(gmm.gmm_log_prob, argnums=(0, 1, 2))(logits, means, stds, xs[2])
  chex.assert_tree_all_finite(grads)


def test_tanh_log_prob_is_the_change_of_variables(mixture):
  logits, means, stds = mixture
  ys = np.array([[0.1, -0.2], [-0.9, 0.7], [0.999, -0.5]], np.float32)
  got = jax.vmap(gmm.tanh_gmm_log_prob, (None, None, None, 0))(logits, means, stds, ys)
  y64 = ys.astype(np.float64)
  want = [scipy_log_prob(logits, means, stds, np.arctanh(y)) - np.log(1 - y ** 2).sum()
          for y in y64]
  np.testing.assert_allclose(np.asarray(got), want, rtol=1e-4, atol=1e-3)


def test_tanh_log_prob_stays_finite_at_plus_minus_one_by_the_clip(mixture):
  logits, means, stds = mixture
  edge = np.array([1.0, -1.0], np.float32)
  got = float(gmm.tanh_gmm_log_prob(logits, means, stds, edge))
  one, eps = np.float32(1.0), np.float32(gmm.TANH_EPS)
  clipped = np.array([one - eps, -one + eps], np.float32).astype(np.float64)   # fp32's clip
  want = scipy_log_prob(logits, means, stds, np.arctanh(clipped)) - np.log(1 - clipped ** 2).sum()
  assert np.isfinite(got)
  np.testing.assert_allclose(got, want, rtol=1e-4)
  chex.assert_tree_all_finite(jax.grad(gmm.tanh_gmm_log_prob, argnums=1)(
      logits, means, stds, edge))


def test_squashed_density_integrates_to_one():
  logits = jnp.array([0.0, -0.7])
  means = jnp.array([[-0.8], [1.2]])
  stds = jnp.array([[0.4], [0.6]])
  y = jnp.linspace(-1.0, 1.0, 400_001)[1:-1, None]
  density = jnp.exp(jax.jit(jax.vmap(gmm.tanh_gmm_log_prob, (None, None, None, 0)))(
      logits, means, stds, y))
  integral = float(jnp.sum(density) * (y[1, 0] - y[0, 0]))
  np.testing.assert_allclose(integral, 1.0, atol=2e-3)


def test_sample_mean_and_mode(mixture):
  logits, means, stds = mixture
  n = 40_000
  samples = jax.jit(jax.vmap(gmm.gmm_sample, (0, None, None, None)))(
      jax.random.split(key(0), n), logits, means, stds)
  w = np.exp(logits - special.logsumexp(logits))
  mean = w @ means
  var = w @ (stds ** 2 + means ** 2) - mean ** 2
  assert np.all(np.abs(np.asarray(samples).mean(0) - mean) < 4 * np.sqrt(var / n))
  np.testing.assert_allclose(np.asarray(samples).var(0), var, rtol=0.05)
  squashed = gmm.gmm_sample(key(1), logits, means, stds, squash=True)
  np.testing.assert_allclose(squashed, np.tanh(gmm.gmm_sample(key(1), logits, means, stds)))
  np.testing.assert_array_equal(gmm.gmm_mode(logits, means, stds), means[2])
  np.testing.assert_allclose(gmm.gmm_mode(logits, means, stds, squash=True), np.tanh(means[2]),
                             rtol=1e-6)


def test_vmap_over_a_batch_equals_a_loop():
  rng = np.random.default_rng(3)
  b, k, a = 4, 5, 3
  logits = rng.normal(size=(b, k)).astype(np.float32)
  means = rng.normal(size=(b, k, a)).astype(np.float32)
  stds = rng.uniform(0.1, 1.0, (b, k, a)).astype(np.float32)
  ys = rng.uniform(-0.95, 0.95, (b, a)).astype(np.float32)
  batched = jax.jit(jax.vmap(gmm.tanh_gmm_log_prob))(logits, means, stds, ys)
  one = jax.jit(gmm.tanh_gmm_log_prob)
  loop = [one(logits[i], means[i], stds[i], ys[i]) for i in range(b)]
  np.testing.assert_allclose(np.asarray(batched), np.asarray(loop), rtol=1e-6, atol=1e-6)


def test_head_shapes_and_std_floor():
  head = gmm.GMMHead(action_dim=3, num_modes=4, hidden_sizes=(8, 8))
  x = jnp.ones((2, 5, 6))
  out, params = jax.jit(head.init_with_output)(key(0), x)
  chex.assert_shape(out.logits, (2, 5, 4))
  chex.assert_shape([out.means, out.stds], (2, 5, 4, 3))
  assert float(out.stds.min()) > gmm.MIN_STD
  np.testing.assert_allclose(gmm.std_from_raw(jnp.array([-100.0, 0.0])),
                             [gmm.MIN_STD, np.log(2.0) + gmm.MIN_STD], rtol=1e-6)
  assert gmm.GMMHead(action_dim=1).num_modes == 5 and gmm.MIN_STD == 1e-4


def test_sequence_nll_averages_valid_steps_only():
  rng = np.random.default_rng(4)
  b, t, k, a = 2, 3, 2, 2
  mixture = gmm.GMM(rng.normal(size=(b, t, k)).astype(np.float32),
                    rng.normal(size=(b, t, k, a)).astype(np.float32),
                    rng.uniform(0.2, 1.0, (b, t, k, a)).astype(np.float32))
  actions = rng.uniform(-0.9, 0.9, (b, t, a)).astype(np.float32)
  pad = np.array([[False, False, True], [False, True, True]])
  got = float(gmm.sequence_nll(mixture, actions, pad))
  want = -np.mean([gmm.tanh_gmm_log_prob(mixture.logits[i, j], mixture.means[i, j],
                                         mixture.stds[i, j], actions[i, j])
                   for i in range(b) for j in range(t) if not pad[i, j]])
  np.testing.assert_allclose(got, want, rtol=1e-5)
  full = float(gmm.sequence_nll(mixture, actions))
  np.testing.assert_allclose(full, float(gmm.sequence_nll(mixture, actions, np.zeros_like(pad))),
                             rtol=1e-6)
