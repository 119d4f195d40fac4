"""models/transformer.py against NumPy references: masked attention, sine embeddings, and
padding that no valid token can see."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from models import transformer


def np_softmax(x, axis=-1):
  e = np.exp(x - x.max(axis=axis, keepdims=True))
  return e / e.sum(axis=axis, keepdims=True)


@pytest.fixture(scope="module")
def attention_case():
  """A 2-head attention layer with its params, inputs and sown weights."""
  rng = np.random.default_rng(0)
  query = rng.normal(size=(2, 3, 8)).astype(np.float32)
  memory = rng.normal(size=(2, 5, 8)).astype(np.float32)
  pad = np.array([[False, False, True, False, True], [False, True, True, True, True]])
  module = transformer.MultiHeadAttention(heads=2)
  params = jax.jit(module.init)(jax.random.key(0, impl="unsafe_rbg"), query, memory, memory, pad)
  out, state = jax.jit(lambda p, q, m, k: module.apply(p, q, m, m, k, mutable=["intermediates"]))(
      params, query, memory, pad)
  weights = state["intermediates"]["attention_weights"][0]
  return params["params"], query, memory, pad, np.asarray(out), np.asarray(weights)


def test_attention_weights_and_output_match_a_numpy_softmax(attention_case):
  params, query, memory, pad, out, weights = attention_case
  project = lambda name, x: (np.einsum("bkd,dhe->bkhe", x, np.asarray(params[name]["kernel"]))
                             + np.asarray(params[name]["bias"]))
  q, k, v = project("query", query), project("key", memory), project("value", memory)
  logits = np.einsum("bqhe,bkhe->bhqk", q, k) / math.sqrt(q.shape[-1])
  logits = np.where(pad[:, None, None, :], -np.inf, logits)
  want = np_softmax(logits)
  np.testing.assert_allclose(weights, want, rtol=1e-5, atol=1e-6)
  assert np.all(weights[np.broadcast_to(pad[:, None, None, :], weights.shape)] == 0.0)
  mixed = np.einsum("bhqk,bkhe->bqhe", want, v)
  want_out = (np.einsum("bqhe,hed->bqd", mixed, np.asarray(params["out"]["kernel"]))
              + np.asarray(params["out"]["bias"]))
  np.testing.assert_allclose(out, want_out, rtol=1e-4, atol=1e-5)


def test_attention_weights_of_an_all_padded_row_stay_finite():
  logits_q = jnp.ones((1, 2, 1, 4))
  weights = transformer.attention_weights(logits_q, logits_q, jnp.ones((1, 2), bool))
  np.testing.assert_allclose(np.asarray(weights), 0.5)


def test_padded_tokens_change_no_valid_output():
  """Encoder (post- and pre-norm) and decoder memory: padded values are invisible."""
  rng = np.random.default_rng(1)
  x = rng.normal(size=(2, 6, 8)).astype(np.float32)
  pos = rng.normal(size=(1, 6, 8)).astype(np.float32)
  queries = rng.normal(size=(2, 3, 8)).astype(np.float32)
  pad = np.zeros((2, 6), bool)
  pad[0, 4:], pad[1, 1] = True, True
  noise = np.where(pad[..., None], 100.0 * rng.normal(size=x.shape), 0.0).astype(np.float32)
  post, pre = (transformer.Encoder(1, 2, 16, dropout=0.0, pre_norm=p, final_norm=p)
               for p in (False, True))
  decoder = transformer.Decoder(1, 2, 16, dropout=0.0)

  @jax.jit
  def outputs(key):
    """Clean and noisy outputs of the three modules, in one compiled program."""
    params = [post.init(key, x, pos, pad), pre.init(key, x, pos, pad),
              decoder.init(key, queries, x, None, pos, pad)]
    run = lambda x: (post.apply(params[0], x, pos, pad), pre.apply(params[1], x, pos, pad),
                     decoder.apply(params[2], queries, x, None, pos, pad))
    return run(x), run(x + noise)

  clean, noisy = outputs(jax.random.key(2, impl="unsafe_rbg"))
  for a, b in zip(clean[:2], noisy[:2]):
    np.testing.assert_allclose(np.asarray(a)[~pad], np.asarray(b)[~pad], rtol=1e-5, atol=1e-5)
  np.testing.assert_allclose(np.asarray(clean[2]), np.asarray(noisy[2]), rtol=1e-5, atol=1e-5)


def test_sine_embedding_2d_matches_detr_formula_pixel_by_pixel():
  h, w, dim, temperature = 3, 5, 8, 10000.0
  got = transformer.sine_embedding_2d(h, w, dim, temperature)
  half = dim // 2
  want = np.zeros((h, w, dim))
  for r in range(h):
    for c in range(w):
      y = (r + 1) / (h + 1e-6) * 2 * math.pi
      x = (c + 1) / (w + 1e-6) * 2 * math.pi
      for j in range(half):
        f = math.sin if j % 2 == 0 else math.cos
        want[r, c, j] = f(y / temperature ** (2 * (j // 2) / half))
        want[r, c, half + j] = f(x / temperature ** (2 * (j // 2) / half))
  assert got.shape == (h, w, dim)
  np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-6)


def test_sine_embedding_1d_matches_the_transformer_table():
  got = transformer.sine_embedding_1d(4, 6)
  want = np.array([[f(p / 10000 ** (2 * (j // 2) / 6)) for j, f in
                    enumerate([math.sin, math.cos] * 3)] for p in range(4)])
  np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-7)


def test_sine_embedding_2d_needs_dim_divisible_by_4():
  with pytest.raises(ValueError, match="divisible by 4, got 6"):
    transformer.sine_embedding_2d(2, 2, 6)


def test_learned_embedding_is_a_float32_table():
  table = jax.eval_shape(transformer.LearnedEmbedding(7, 4).init_with_output,
                         jax.random.key(0))[0]
  assert table.shape == (7, 4) and table.dtype == jnp.float32
