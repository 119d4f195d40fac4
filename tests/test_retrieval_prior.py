"""The frozen retrieval prior against a NumPy brute force."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from models import retrieval_prior


def test_prior_is_vinn_over_the_summed_scaled_distances():
  rng = np.random.default_rng(0)
  steps = {"pose": rng.normal(size=(40, 3)), "tactile": rng.normal(size=(40, 2, 9, 3)),
           "ft": rng.normal(size=(40, 6)), "action": rng.uniform(-1, 1, size=(40, 6))}
  prior = retrieval_prior.RetrievalPrior.create(steps, ("pose", "tactile", "ft"), k=5)
  query = {"pose": rng.normal(size=3), "tactile": rng.normal(size=(2, 9, 3)),
           "ft": rng.normal(size=6)}
  action, nearest = prior.act({k: jnp.asarray(v) for k, v in query.items()}, jax.random.PRNGKey(0))
  # NumPy brute force: per-input max pairwise distance -> scale; summed distances; top 5
  flat = {k: v.reshape(40, -1) for k, v in steps.items()}
  scale = {k: 1 / max(np.linalg.norm(flat[k][i] - flat[k][j]) for i in range(40) for j in range(40))
           for k in ("pose", "tactile", "ft")}
  dist = sum(scale[k] * np.linalg.norm(flat[k] - query[k].reshape(1, -1), axis=1)
             for k in ("pose", "tactile", "ft"))
  top = np.argsort(dist)[:5]
  w = np.exp(-dist[top]) / np.exp(-dist[top]).sum()
  np.testing.assert_allclose(action, w @ steps["action"][top], rtol=1e-4, atol=1e-5)
  np.testing.assert_allclose(nearest, dist[top[0]], rtol=1e-4)


def test_prior_errors_name_the_problem():
  steps = {"pose": np.zeros((4, 3)) + np.arange(4)[:, None], "action": np.zeros((4, 6))}
  with pytest.raises(ValueError, match="audio"):
    retrieval_prior.RetrievalPrior.create(steps, ("pose", "audio"))
  with pytest.raises(ValueError, match="k must be"):
    retrieval_prior.RetrievalPrior.create(steps, ("pose",), k=9)
  with pytest.raises(ValueError, match="modality"):
    retrieval_prior.inputs_for("vision")
