"""models/error_estimators.py, conv3d_ts.py and cnn_lstm.py (seed 002): the tokenizer against
NumPy slicing, every model's shapes and param tree, the loss by hand, config errors, and a few
Adam steps that learn a tiny regression."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from models import conv3d_ts
from models import error_estimators as ee

B, T, H, W, C = 2, 16, 4, 6, 6
SHAPE = (T, H, W, C)
# N_D x N_H x N_W = 4 x 1 x 2 tokens of 8: D_T = 16, D_S = 32
TINY_CONV3D = dict(kernel=(4, 4, 3), embed_channels=8, heads=2, ffn_dim=16, mlp_hidden=16)
TINY_CNN_LSTM = dict(cnn_channels=(4,), feature_dim=8, lstm_hidden=8, mlp_hidden=8)


def tiny_config(name):
  config = ee.default_config(name)
  config.update(TINY_CONV3D if name in ee.CONV3D_ENCODERS else TINY_CNN_LSTM)
  if name == "cnn_lstm_ae":
    config.decoder_channels = 4
  return config


def clip(seed, shape=(B, *SHAPE)):
  return np.random.default_rng(seed).uniform(-1, 1, shape).astype(np.float32)


def param_count(params):
  return sum(int(np.prod(leaf.shape)) for leaf in jax.tree.leaves(params))


@pytest.fixture(scope="module")
def built():
  """name -> (module, params, prediction, aux, intermediates) of each tiny model on one clip."""
  x = clip(0)
  out = {}
  for name in ee.MODELS:
    module = ee.build(name, tiny_config(name), SHAPE)
    params = jax.jit(module.init)(jax.random.key(0), x)["params"]
    (prediction, aux), state = jax.jit(
        lambda p, x, module=module: module.apply({"params": p}, x, mutable=["intermediates"]))(
            params, x)
    out[name] = (module, params, prediction, aux, state.get("intermediates", {}))
  return out


@pytest.mark.parametrize("kernel", [(4, 4, 3), (5, 4, 6), (3, 1, 1), (16, 4, 6), (7, 3, 4),
                                    (1, 1, 1)])
def test_token_count_is_the_floor_of_each_axis(kernel):
  n_d, n_h, n_w = T // kernel[0], H // kernel[1], W // kernel[2]
  x = jax.ShapeDtypeStruct((B, *SHAPE), jnp.float32)
  patches = jax.eval_shape(lambda x: conv3d_ts.tokenize_patches(x, kernel), x)
  assert patches.shape == (B, n_d * n_h * n_w, int(np.prod(kernel)) * C)
  tokenizer = conv3d_ts.Tokenizer3D(kernel, 5)
  tokens = jax.eval_shape(lambda x: tokenizer.init_with_output(jax.random.key(0), x)[0], x)
  assert tokens.shape == (B, n_d, n_h, n_w, 5)


def test_patches_hold_the_slices_of_a_hand_built_array():
  kernel = (5, 3, 4)  # 16, 4, 6 divide by none of these: the tails are dropped
  x = np.arange(B * T * H * W * C, dtype=np.float32).reshape(B, *SHAPE)
  d, h, w = kernel
  want = [x[:, i * d:(i + 1) * d, j * h:(j + 1) * h, k * w:(k + 1) * w].reshape(B, -1)
          for i in range(T // d) for j in range(H // h) for k in range(W // w)]
  got = np.asarray(conv3d_ts.tokenize_patches(jnp.asarray(x), kernel))
  np.testing.assert_array_equal(got, np.stack(want, axis=1))


def test_the_tokenizer_is_patches_times_its_kernel_plus_bias():
  kernel, channels = (4, 2, 3), 5
  x = clip(1)
  tokenizer = conv3d_ts.Tokenizer3D(kernel, channels)
  params = tokenizer.init(jax.random.key(1), x)["params"]
  params["conv"]["bias"] = jnp.asarray(np.random.default_rng(2).normal(size=channels),
                                       jnp.float32)
  tokens = np.asarray(tokenizer.apply({"params": params}, x))
  patches = np.asarray(conv3d_ts.tokenize_patches(jnp.asarray(x), kernel))
  want = (patches @ np.asarray(params["conv"]["kernel"]).reshape(-1, channels)
          + np.asarray(params["conv"]["bias"]))
  np.testing.assert_allclose(tokens.reshape(B, -1, channels), want, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("name", ee.MODELS)
def test_every_model_predicts_a_finite_error_per_clip(built, name):
  _, _, prediction, aux, _ = built[name]
  chex.assert_shape(prediction, (B, 2))
  chex.assert_shape(aux, ())
  chex.assert_tree_all_finite((prediction, aux))
  assert (float(aux) > 0.0) == (name == "cnn_lstm_ae")


def test_ablation_flags_remove_their_encoders(built):
  common = {"tokenizer", "head_hidden", "head_output"}
  encoders = {"conv3d_ts": {"temporal_encoder", "spatial_encoder"}, "conv3d": set(),
              "conv3d_temporal": {"temporal_encoder"}, "conv3d_spatial": {"spatial_encoder"}}
  for name, extra in encoders.items():
    assert set(built[name][1]) == common | extra, name
  params = built["conv3d_ts"][1]
  position = lambda encoder: params[encoder]["position"]["embedding"].shape
  assert position("temporal_encoder") == (4, 16)  # [N_D, N_H * N_W * N_C]
  assert position("spatial_encoder") == (2, 32)   # [N_H * N_W, N_D * N_C]
  # the head sees every token: N_D * N_H * N_W * N_C = 64 features
  for name in encoders:
    assert built[name][1]["head_hidden"]["kernel"].shape == (64, 16), name
  assert set(built["cnn_lstm"][1]) == {"frame_encoder", "lstm", "head_hidden", "head_output"}
  assert set(built["cnn_lstm_ae"][1]) == set(built["cnn_lstm"][1]) | {
      "frame_decoder", "delstm", "delstm_output"}


def test_the_autoencoder_reconstructs_frames_and_features(built):
  _, _, _, aux, intermediates = built["cnn_lstm_ae"]
  (frames,) = intermediates["frame_reconstruction"]
  (features,) = intermediates["feature_reconstruction"]
  chex.assert_shape(frames, (B, *SHAPE))
  chex.assert_shape(features, (B, T, TINY_CNN_LSTM["feature_dim"]))
  assert float(aux) > 0.0


@pytest.mark.parametrize("frame", [(3, 5, 6), (5, 7, 2), (1, 1, 3)])
def test_the_autoencoder_reconstructs_frames_of_any_size(frame):
  module = ee.build("cnn_lstm_ae", tiny_config("cnn_lstm_ae"), (T, *frame))
  x = jax.ShapeDtypeStruct((B, T, *frame), jnp.float32)
  _, state = jax.eval_shape(lambda x: module.init_with_output(
      jax.random.key(0), x, mutable=["params", "intermediates"]), x)
  (frames,) = state["intermediates"]["frame_reconstruction"]
  assert frames.shape == (B, T, *frame)


def test_default_configs_trace_at_the_seeds_input():
  """Param counts at [1, 750, 4, 6, 6] (abstract: nothing compiles)."""
  x = jax.ShapeDtypeStruct((1, 750, 4, 6, 6), jnp.float32)
  counts = {}
  for name in ee.MODELS:
    module = ee.build(name, ee.default_config(name), x.shape[1:])
    (prediction, aux), variables = jax.eval_shape(
        lambda x, module=module: module.init_with_output(jax.random.key(0), x), x)
    assert prediction.shape == (1, 2) and aux.shape == ()
    counts[name] = param_count(variables["params"])
  assert counts["conv3d"] < counts["conv3d_temporal"] < counts["conv3d_spatial"] \
      < counts["conv3d_ts"]
  assert counts["cnn_lstm"] < counts["cnn_lstm_ae"]


def test_loss_is_the_mean_squared_error_in_mm2_plus_aux():
  prediction = jnp.array([[1.0, 2.0], [3.0, 4.0]])
  target = jnp.array([[0.0, 0.0], [1.0, 1.0]])
  total, mse = ee.loss(prediction, jnp.float32(0.25), target)
  assert float(mse) == pytest.approx((1 + 4 + 4 + 9) / 4)
  assert float(total) == pytest.approx(4.5 + 0.25)


@pytest.mark.parametrize("name, change, shape, field", [
    ("conv3d_ts", {"kernel": (20, 4, 3)}, SHAPE, r"kernel\[0\] \(d=20\).*T=16"),
    ("conv3d_ts", {"kernel": (4, 4, 7)}, SHAPE, r"kernel\[2\] \(w=7\).*W=6"),
    ("conv3d_ts", {"heads": 3}, SHAPE, r"heads \(3\).*temporal.*= 16"),
    ("conv3d_spatial", {"heads": 3}, SHAPE, r"heads \(3\).*spatial.*= 32"),
    ("conv3d_ts", {"kernel": (4, 0, 3)}, None, "kernel must be three positive"),
    ("conv3d_ts", {"dropout": 1.0}, None, "dropout"),
    ("conv3d", {"temporal": True}, None, "conv3d needs temporal=False"),
    ("cnn_lstm", {"lstm_hidden": 0}, None, "lstm_hidden"),
    ("cnn_lstm_ae", {"reconstruction_weight": -1.0}, None, "reconstruction_weight"),
    ("cnn_lstm", {}, (T, H, W), "input_shape"),
])
def test_bad_configs_name_their_field(name, change, shape, field):
  config = tiny_config(name)
  config.update(change)
  with pytest.raises(ValueError, match=field):
    ee.build(name, config, shape)


def test_unknown_names_and_keys_are_refused():
  with pytest.raises(ValueError, match="valid models: conv3d_ts, conv3d, .*cnn_lstm_ae"):
    ee.default_config("conv4d")
  with pytest.raises(ValueError, match="valid models"):
    ee.build("lstm", tiny_config("cnn_lstm"))
  config = tiny_config("cnn_lstm")
  config.kernel = (4, 4, 3)
  with pytest.raises(ValueError, match="unknown config key 'kernel'"):
    ee.build("cnn_lstm", config)
  with pytest.raises(ValueError, match="reconstruction_weight"):
    ee.build("cnn_lstm", tiny_config("cnn_lstm_ae"))


# conv3d_ts's update compiles for ~12 s on 2 cores: a training test, so slow
@pytest.mark.parametrize("name", [pytest.param("conv3d_ts", marks=pytest.mark.slow), "cnn_lstm"])
def test_adam_learns_a_linear_function_of_the_clip_mean(built, name):
  rng = np.random.default_rng(3)
  level = rng.uniform(-0.8, 0.8, (16, 1, 1, 1, 1)).astype(np.float32)
  x = np.clip(level + 0.2 * rng.normal(size=(16, *SHAPE)), -1, 1).astype(np.float32)
  mean = x.mean(axis=(1, 2, 3, 4))
  target = np.stack([4.0 * mean + 1.0, -2.0 * mean], axis=1)
  module, params = built[name][:2]
  optimizer = optax.adam(3e-3)

  def objective(params, rng, deterministic):
    prediction, aux = module.apply({"params": params}, x, deterministic,
                                   rngs={"dropout": rng})
    return ee.loss(prediction, aux, target)[0]

  @jax.jit
  def train(params):
    def step(carry, rng):
      params, opt_state = carry
      grads = jax.grad(objective)(params, rng, False)
      updates, opt_state = optimizer.update(grads, opt_state, params)
      return (optax.apply_updates(params, updates), opt_state), None
    (params, _), _ = jax.lax.scan(step, (params, optimizer.init(params)),
                                  jax.random.split(jax.random.key(4), 60))
    return params

  key = jax.random.key(0)
  before = float(jax.jit(objective, static_argnums=2)(params, key, True))
  after = float(jax.jit(objective, static_argnums=2)(train(params), key, True))
  assert after < 0.3 * before, (before, after)
