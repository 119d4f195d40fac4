"""Retrieval against NumPy brute force and the papers' formulas."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from models import retrieval, retrieval_prior


def _brute(queries, keys, k):
  d = np.sqrt(((queries[:, None] - keys[None]) ** 2).sum(-1))
  idx = np.argsort(d, axis=1, kind="stable")[:, :k]
  return np.take_along_axis(d, idx, 1), idx


@pytest.mark.parametrize("m,chunk", [(1000, 128), (777, 1000), (300, 64)])
def test_knn_equals_numpy_brute_force(m, chunk):
  rng = np.random.default_rng(m)
  keys = rng.normal(size=(m, 32)).astype(np.float32)
  queries = rng.normal(size=(50, 32)).astype(np.float32)
  d, i = jax.jit(lambda q, x: retrieval.knn(q, x, 7, chunk=chunk))(queries, keys)
  d_ref, i_ref = _brute(queries.astype(np.float64), keys.astype(np.float64), 7)
  np.testing.assert_array_equal(np.asarray(i), i_ref)
  np.testing.assert_allclose(np.asarray(d), d_ref, rtol=1e-5)


def test_knn_under_vmap_over_databases():
  rng = np.random.default_rng(0)
  keys = rng.normal(size=(3, 200, 8)).astype(np.float32)
  queries = rng.normal(size=(3, 10, 8)).astype(np.float32)
  _, i = jax.vmap(lambda q, x: retrieval.knn(q, x, 3, chunk=64))(queries, keys)
  for b in range(3):
    np.testing.assert_array_equal(np.asarray(i[b]), _brute(queries[b], keys[b], 3)[1])


def test_vinn_weights_formula_and_sorting():
  d = jnp.array([[0.3, 0.1, 0.2]])
  w = np.asarray(retrieval.vinn_weights(d))
  e = np.exp(-np.array([0.1, 0.2, 0.3]))
  np.testing.assert_allclose(w[0], e / e.sum(), rtol=1e-6)
  actions = jnp.array([[1.0], [2.0], [3.0]])
  # unsorted neighbour lists must weight each action by its own distance
  a = retrieval.vinn_action(d, jnp.array([[2, 0, 1]]), actions)
  expected = (e[0] * 1.0 + e[1] * 2.0 + e[2] * 3.0) / e.sum()
  np.testing.assert_allclose(np.asarray(a)[0, 0], expected, rtol=1e-6)


def test_random_of_k_is_uniform_over_the_neighbours():
  idx = jnp.tile(jnp.array([[4, 9, 7]]), (30000, 1))
  picks = np.asarray(retrieval.random_of_k(jax.random.PRNGKey(0), idx))
  counts = np.array([(picks == v).sum() for v in (4, 9, 7)])
  assert set(np.unique(picks)) == {4, 7, 9}
  np.testing.assert_allclose(counts / 30000, 1 / 3, atol=0.01)


def test_per_input_normalisation_and_aggregate_distance():
  rng = np.random.default_rng(1)
  a = rng.normal(size=(120, 4)).astype(np.float32) * 100.0   # large scale
  b = rng.normal(size=(120, 2)).astype(np.float32) * 0.01    # small scale
  scales = np.asarray(retrieval.input_scales([jnp.asarray(a), jnp.asarray(b)]))
  span = lambda x: np.sqrt(((x[:, None] - x[None]) ** 2).sum(-1)).max()
  np.testing.assert_allclose(scales, [1 / span(a), 1 / span(b)], rtol=1e-4)
  qa, qb = a[:5] + 1.0, b[:5] + 0.001
  d, i = retrieval.knn_aggregate([jnp.asarray(qa), jnp.asarray(qb)],
                                 [jnp.asarray(a), jnp.asarray(b)],
                                 jnp.asarray(scales), k=4, chunk=32)
  agg = (scales[0] * np.sqrt(((qa[:, None] - a[None]) ** 2).sum(-1))
         + scales[1] * np.sqrt(((qb[:, None] - b[None]) ** 2).sum(-1)))
  ref = np.argsort(agg, axis=1)[:, :4]
  np.testing.assert_array_equal(np.asarray(i), ref)
  np.testing.assert_allclose(np.asarray(d), np.take_along_axis(agg, ref, 1), rtol=1e-4)


def test_a_one_input_memory_is_a_knn_policy_inside_jit():
  rng = np.random.default_rng(2)
  keys = rng.normal(size=(64, 6)).astype(np.float32)
  actions = rng.normal(size=(64, 3)).astype(np.float32)
  policy = retrieval_prior.RetrievalPrior.create({"x": keys, "action": actions}, ("x",), k=1)
  act_all = jax.jit(jax.vmap(lambda p, q, r: p.act({"x": q}, r), in_axes=(None, 0, None)))
  act, dist = act_all(policy, jnp.asarray(keys[:4] + 1e-4), jax.random.PRNGKey(0))
  np.testing.assert_allclose(np.asarray(act), actions[:4], rtol=1e-5)   # k = 1: own action
  assert np.all(np.asarray(dist) < 1e-3)
  tameso = retrieval_prior.RetrievalPrior.create({"x": keys, "action": actions}, ("x",), k=3,
                                                 mode="random_of_k")
  a, _ = act_all(tameso, jnp.asarray(keys[:2]), jax.random.PRNGKey(1))
  nearest = _brute(keys[:2], keys, 3)[1]
  for q in range(2):
    assert any(np.allclose(a[q], actions[j]) for j in nearest[q])


def test_a_nan_query_retrieves_no_stored_action_in_either_mode():
  rng = np.random.default_rng(3)
  keys = rng.normal(size=(16, 4)).astype(np.float32)
  actions = rng.uniform(0.5, 1.0, size=(16, 2)).astype(np.float32)   # no stored action is 0
  nan_query = jnp.asarray(keys[0]).at[1].set(jnp.nan)
  for mode in ("vinn", "random_of_k"):
    policy = retrieval_prior.RetrievalPrior.create({"x": keys, "action": actions}, ("x",), k=3,
                                                   mode=mode)
    action, dist = jax.jit(lambda p, q: p.act({"x": q}, jax.random.PRNGKey(0)))(policy, nan_query)
    np.testing.assert_array_equal(np.asarray(action), [0.0, 0.0])
    assert np.isinf(float(dist))
  d, i = jax.jit(lambda q: retrieval.knn_aggregate([q], [jnp.asarray(keys)], jnp.ones(1), 2))(
      nan_query[None])
  assert np.all(np.asarray(i) == -1) and np.all(np.isinf(np.asarray(d)))


def test_bad_input_is_refused():
  keys = jnp.ones((10, 4)).at[:, 0].set(jnp.arange(10.0))
  with pytest.raises(ValueError, match="query dimension 3 does not match the database's 4"):
    retrieval.knn(jnp.ones((2, 3)), keys, 1)
  with pytest.raises(ValueError, match="empty"):
    retrieval.knn(jnp.ones((2, 4)), jnp.ones((0, 4)), 1)
  with pytest.raises(ValueError, match=r"k must be in \[1, 10\]"):
    retrieval.knn(jnp.ones((2, 4)), keys, 11)
  with pytest.raises(ValueError, match="NaN"):
    retrieval.knn(jnp.ones((2, 4)), keys.at[3, 1].set(jnp.nan), 1)
  with pytest.raises(ValueError, match="queries hold NaN"):
    retrieval.knn(jnp.full((2, 4), jnp.nan), keys, 1)
  # under jit a NaN query is never retrieved: index -1, infinite distance
  d, i = jax.jit(lambda q: retrieval.knn(q, keys, 2))(jnp.ones((2, 4)).at[1, 0].set(jnp.nan))
  assert np.all(np.asarray(i[1]) == -1) and np.all(np.isinf(np.asarray(d[1])))
  assert np.all(np.asarray(i[0]) >= 0)
  with pytest.raises(ValueError, match="actions must be"):
    retrieval_prior.RetrievalPrior.create({"x": keys, "action": jnp.ones((9, 2))}, ("x",))
