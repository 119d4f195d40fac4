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


def _assert_exact_top_k(queries, keys, d, i, k):
  """Every returned neighbour is among the k nearest by float64 brute force (ties within
  float32 resolution count either way), none twice, with its distance, ascending."""
  q64, k64 = queries.astype(np.float64), keys.astype(np.float64)
  true = np.sqrt(((q64[:, None] - k64[None]) ** 2).sum(-1))            # [Q, M]
  kth = np.sort(true, axis=1)[:, k - 1]
  got = np.take_along_axis(true, np.asarray(i), 1)
  assert (np.asarray(i) >= 0).all()
  assert (got <= kth[:, None] * (1 + 1e-6)).all(), np.argwhere(got > kth[:, None] * (1 + 1e-6))
  assert all(len(set(row)) == k for row in np.asarray(i).tolist())
  np.testing.assert_allclose(np.asarray(d), got, rtol=2e-6)
  assert (np.diff(np.asarray(d), axis=1) >= 0).all()


def _trajectory_memory(rng, steps=3000, dim=64, step=1e-3, offset=20.0):
  """Keys [steps, dim]: one random walk of tiny steps, far from the origin, so that
  neighbouring keys are near-ties; queries [64, dim] next to points of it."""
  walk = offset + np.cumsum(step * rng.normal(size=(steps, dim)), axis=0)
  near = walk[rng.integers(0, steps, 64)] + 0.5 * step * rng.normal(size=(64, dim))
  return near.astype(np.float32), walk.astype(np.float32)


@pytest.fixture(scope="module")
def near_ties():
  return _trajectory_memory(np.random.default_rng(7))


@pytest.mark.parametrize("k", [1, 5])
def test_knn_exact_on_near_ties_of_one_trajectory(near_ties, k):
  """Consecutive steps of a trajectory: the float32 expansion |q|^2 - 2 q.k + |k|^2 far
  from the origin cannot tell them apart, and the bf16 matmul (a TPU's default) even less;
  the certificate sends the queries it cannot vouch for to the second pass."""
  queries, keys = near_ties
  run = jax.jit(lambda q, x, matmul: retrieval.knn_with_stats(q, x, k, chunk=512, group=4,
                                                              extra_groups=1, matmul=matmul),
                static_argnums=2)
  for matmul in ("f32", "bf16"):
    d, i, uncertified = run(queries, keys, matmul)
    _assert_exact_top_k(queries, keys, d, i, k)
    if matmul == "bf16":
      assert int(uncertified) > 0      # the second pass did run


@pytest.mark.parametrize("k", [1, 5])
def test_knn_with_the_fused_selection_kernel_interpreted(near_ties, k):
  """selection="pallas": the GPU kernel's group minima (interpreted here, on the CPU), on
  Gaussian keys with sizes off its blocks, on the near-tie trajectory, and on 26,000 keys,
  whose 1625 group minima take `_smallest`'s two-stage top-k at k = 1 (at k = 5 its unit
  test covers it)."""
  rng = np.random.default_rng(11)
  gaussian = (rng.normal(size=(37, 40)).astype(np.float32),
              rng.normal(size=(1000, 40)).astype(np.float32))
  many = (rng.normal(size=(20, 32)).astype(np.float32),
          rng.normal(size=(26_000, 32)).astype(np.float32))
  run = jax.jit(lambda q, x: retrieval.knn_with_stats(q, x, k, group=16, selection="pallas"))
  for queries, keys in (gaussian, (near_ties[0][:32], near_ties[1][:1024]), many):
    d, i, _ = run(queries, keys)
    _assert_exact_top_k(queries, keys, d, i, k)


@pytest.mark.parametrize("n", [7, 200, 203])
def test_smallest_equals_a_full_sort_with_ties_and_padding(n):
  """`_smallest` (two small top-ks on long rows, one on short) gives exactly the sorted
  row's first entries, with columns holding them, on rows full of ties (few distinct
  values) and some inf; 200 and 203 columns in blocks of 4 take the two-stage path."""
  rng = np.random.default_rng(n)
  values = rng.integers(0, 12, size=(64, n)).astype(np.float32)
  values[rng.random(values.shape) < 0.1] = np.inf
  values[0] = np.inf                                      # a row of padding only
  for count in (1, 3, 5):
    got, cols = jax.jit(retrieval._smallest, static_argnums=(1, 2))(values, count, 4)
    np.testing.assert_array_equal(got, np.sort(values, axis=1)[:, :count])
    cols = np.asarray(cols)
    assert cols.min() >= 0
    inside = cols < n
    np.testing.assert_array_equal(
        np.take_along_axis(values, np.minimum(cols, n - 1), 1)[inside], np.asarray(got)[inside])
    assert np.isinf(np.asarray(got)[~inside]).all()       # a padding column only for inf
    assert all(len(set(row)) == count for row in cols)      # no column twice


@pytest.mark.parametrize("matmul", ["f32", "bf16"])
def test_knn_exact_ties_across_groups_reach_the_brute_force_pass(matmul):
  """Each query's nearest key appears twice, in groups far apart, and one group is kept:
  no bound can certify the tie, in the first pass or the float32 one, so the answer comes
  from the brute force on the differences."""
  rng = np.random.default_rng(9)
  keys = rng.normal(size=(512, 16)).astype(np.float32)
  keys[400:410] = keys[:10]                      # groups 0-1 and 100-102 of 4 keys
  queries = keys[:10] + 1e-3 * rng.normal(size=(10, 16)).astype(np.float32)
  d, i, uncertified = jax.jit(lambda q, x: retrieval.knn_with_stats(
      q, x, 1, group=4, extra_groups=0, matmul=matmul))(queries, keys)
  assert int(uncertified) == 10
  _assert_exact_top_k(queries, keys, d, i, 1)
  assert set(np.asarray(i)[:, 0] % 400) == set(range(10))


def test_knn_certifies_gaussian_queries_without_the_brute_force_pass():
  rng = np.random.default_rng(3)
  keys = rng.normal(size=(4000, 64)).astype(np.float32)
  queries = rng.normal(size=(128, 64)).astype(np.float32)
  d, i, uncertified = jax.jit(lambda q, x: retrieval.knn_with_stats(q, x, 5, chunk=1024))(
      queries, keys)
  assert int(uncertified) == 0
  _assert_exact_top_k(queries, keys, d, i, 5)


def test_knn_ignores_rows_past_num_keys():
  rng = np.random.default_rng(4)
  keys = rng.normal(size=(300, 16)).astype(np.float32)
  padded = np.concatenate([keys, np.zeros((40, 16), np.float32)])   # zeros would be nearest
  queries = 0.01 * rng.normal(size=(20, 16)).astype(np.float32)
  d, i = jax.jit(lambda q, x, n: retrieval.knn(q, x, 4, chunk=64, num_keys=n))(
      queries, padded, 300)
  _assert_exact_top_k(queries, keys, d, i, 4)
  d, i = jax.jit(lambda q, x, n: retrieval.knn(q, x, 4, chunk=64, num_keys=n))(
      queries, padded, 2)
  assert (np.asarray(i)[:, 2:] == -1).all() and np.isinf(np.asarray(d)[:, 2:]).all()
  _assert_exact_top_k(queries, keys[:2], np.asarray(d)[:, :2], np.asarray(i)[:, :2], 2)


@pytest.mark.parametrize("matmul,unit", [("f32", 0.0), ("bf16", 2.0 ** -8)])
def test_selection_matmul_within_the_rounding_bound_knn_assumes(matmul, unit):
  """knn's certificate rests on this bound of the selection matmul's error, per element
  (D + 2) u32 + 2 u_in + u_in^2 times sum |q_i k_i|; a matmul rounder than assumed (for
  instance a backend's DEFAULT turning to TF32) fails it."""
  rng = np.random.default_rng(5)
  q = rng.normal(size=(64, 256)).astype(np.float32)
  x = (3.0 + rng.normal(size=(500, 256))).astype(np.float32)
  got = np.asarray(retrieval.distance_matmul(jnp.asarray(q), jnp.asarray(x), matmul),
                   np.float64)
  exact = q.astype(np.float64) @ x.astype(np.float64).T
  scale = np.abs(q).astype(np.float64) @ np.abs(x).astype(np.float64).T
  bound = ((256 + 2) * 2.0 ** -24 + 2 * unit + unit ** 2) * scale
  assert (np.abs(got - exact) <= bound).all()
  if matmul == "f32":   # and far inside it: float32 products, float32 sums
    assert np.max(np.abs(got - exact) / scale) < 1e-5


def test_knn_rejects_an_unknown_matmul_or_selection():
  with pytest.raises(ValueError, match="matmul"):
    retrieval.knn(jnp.ones((2, 4)), jnp.ones((5, 4)), 1, matmul="fp8")
  with pytest.raises(ValueError, match="selection"):
    retrieval.knn(jnp.ones((2, 4)), jnp.ones((5, 4)), 1, selection="faiss")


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


def test_fused_selection_kernel_lowers_to_triton_for_a_gpu():
  """The kernel runs interpreted in these tests; this lowers it for CUDA (Triton IR, on
  the CPU) at the benchmark's sizes, so an op Triton cannot take fails here, not first on a
  GPU."""
  from jax import export

  from models import knn_kernel
  shapes = [jax.ShapeDtypeStruct(s, jnp.float32)
            for s in ((4096, 256), (4096,), (1 << 20, 256), (1 << 20,))]
  lowered = export.export(
      jax.jit(lambda q, qs, x, xs: knn_kernel.group_minima(q, qs, x, xs, 32)),
      platforms=["cuda"],
      disabled_checks=[export.DisabledSafetyCheck.custom_call("__gpu$xla.gpu.triton")],
  )(*shapes)
  assert "__gpu$xla.gpu.triton" in lowered.mlir_module()
