"""The masked trajectory encoder: embedding formula, masking, query invariance, learning."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from models import masked_trajectory_encoder as mte

SMALL = dict(content_dim=24, spatial_dim=8, layers=1, heads=2, ffn_dim=32, dropout=0.0)


def _window(rng, b=4, h=5):
  ks = jax.random.split(rng, 5)
  return mte.TrajectoryWindow(
      taxels=jax.random.normal(ks[0], (b, h, 9, 3)), action=jax.random.normal(ks[1], (b, h, 6)),
      ft=jax.random.normal(ks[2], (b, h, 6)), arm=jax.random.normal(ks[3], (b, h, 7)),
      gripper=jax.random.normal(ks[4], (b, h, 7)))


@pytest.fixture(scope="module")
def model_and_params():
  model = mte.MaskedTrajectoryEncoder(**SMALL)
  window = _window(jax.random.PRNGKey(0))
  params = model.init(jax.random.PRNGKey(1), window, mte.query_mask(4, 5))
  return model, params, window


def test_spatial_embedding_hand_computed():
  emb = mte.spatial_embedding(8)
  assert emb.shape == (10, 8)
  # taxel 5 is row 1, col 2; dims 0-3 embed the row, 4-7 the column
  np.testing.assert_allclose(emb[5, :4], [np.sin(1), np.cos(1), np.sin(0.01), np.cos(0.01)],
                             rtol=1e-6)
  np.testing.assert_allclose(emb[5, 4:], [np.sin(2), np.cos(2), np.sin(0.02), np.cos(0.02)],
                             rtol=1e-6)
  np.testing.assert_array_equal(emb[9], emb[4])   # the action token sits at the centre


def test_shapes_and_seed_defaults(model_and_params):
  cfg = mte.default_config()
  assert cfg.content_dim + cfg.spatial_dim == 256
  assert (cfg.layers, cfg.heads, cfg.ffn_dim, cfg.dropout, cfg.window) == (4, 8, 512, 0.1, 15)
  model, params, window = model_and_params
  tokens, (taxels, action) = model.apply(params, window, mte.query_mask(4, 5))
  chex.assert_shape(tokens, (4, 5, 10, 32))
  chex.assert_shape(taxels, (4, 5, 9, 3))
  chex.assert_shape(action, (4, 5, 6))
  chex.assert_shape(mte.represent(model, params, window), (4, 32))


def test_masking_ratio_in_range():
  mask, ratio = mte.random_mask(jax.random.PRNGKey(3), 2000, 15, 0.6)
  ratio, share = np.asarray(ratio), np.asarray(mask).mean(axis=(1, 2))
  assert ratio.min() >= 0 and ratio.max() < 0.6
  np.testing.assert_allclose(share, np.floor(ratio * 150) / 150, atol=1e-6)
  assert abs(ratio.mean() - 0.3) < 0.02          # U(0, 0.6)


def test_current_action_is_masked_at_query_time(model_and_params):
  model, params, window = model_and_params
  mask = np.asarray(mte.query_mask(4, 5))
  assert mask.sum() == 4 and mask[:, -1, -1].all()
  changed = window.replace(action=window.action.at[:, -1].add(5.0))
  np.testing.assert_allclose(mte.represent(model, params, window),
                             mte.represent(model, params, changed), atol=1e-6)
  older = window.replace(action=window.action.at[:, 0].add(5.0))
  assert np.abs(np.asarray(mte.represent(model, params, older)
                           - mte.represent(model, params, window))).max() > 1e-3


def test_loss_counts_only_masked_tokens():
  window = _window(jax.random.PRNGKey(4), b=1, h=1)
  recon = (window.taxels + 1.0, window.action)      # every taxel off by 1 per component
  mask = jnp.zeros((1, 1, 10), bool).at[0, 0, 0].set(True)
  np.testing.assert_allclose(mte.reconstruction_loss(window, mask, recon), 1.0, rtol=1e-6)
  only_action = jnp.zeros((1, 1, 10), bool).at[0, 0, 9].set(True)
  assert float(mte.reconstruction_loss(window, only_action, recon)) == 0.0


def test_loss_decreases_on_a_tiny_dataset(model_and_params):
  model, params, window = model_and_params
  opt = optax.adam(1e-3)
  state = opt.init(params)

  @jax.jit
  def step(params, state, rng):
    mask, _ = mte.random_mask(rng, 4, 5, 0.6)
    def loss_fn(p):
      _, recon = model.apply(p, window, mask, deterministic=True)
      return mte.reconstruction_loss(window, mask, recon)
    loss, grads = jax.value_and_grad(loss_fn)(params)
    updates, state = opt.update(grads, state)
    return optax.apply_updates(params, updates), state, loss

  losses = []
  for i in range(150):
    params, state, loss = step(params, state, jax.random.PRNGKey(i))
    losses.append(float(loss))
  assert np.mean(losses[-20:]) < 0.7 * np.mean(losses[:20])
