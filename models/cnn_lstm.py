"""Seed 002's baselines (Section IV.D), in Flax Linen: CNN-LSTM and CNN-LSTM-AE error
estimators, (dY, dZ) in mm from a tactile clip.

- CNN-LSTM: a small 2-D CNN over each frame [H, W, C] (SAME 3 x 3 convolutions, no pooling:
  a 4 x 6 pad has little to pool) then a Dense layer to a feature vector; an LSTM over the
  T features; its last hidden state through a two-layer MLP to [B, 2].
- CNN-LSTM-AE: the same, plus two decoders trained jointly with the regression (seed 002:
  "a de-convolution decoder and de-LSTM decoder is added separately after the CNN and LSTM
  part to reconstruct the corresponding inputs"):
  - the deconvolution decoder maps each frame's feature through a Dense layer to an
    [H, W, channels] map, then stride-1 SAME ConvTransposes to [H, W, C]: the frame's shape
    for any H and W, which strided deconvolutions would only give for some;
  - the de-LSTM decoder is an LSTM started from the encoder LSTM's final state, fed that
    final hidden state at every step (an LSTM autoencoder's repeated code), whose outputs a
    Dense layer maps to the T CNN features, in forward order.
  aux_loss = reconstruction_weight * (MSE(frames) + MSE(features)). The feature target is
  held fixed (stop_gradient): otherwise the CNN could shrink its features towards zero to
  make them trivial to reconstruct.

The seed gives no sizes for its baselines; the widths here are our choice (default_config).

Both modules return (prediction [B, 2], aux_loss []); CNN-LSTM's aux_loss is 0. CNN-LSTM-AE
sows its reconstructions as intermediates "frame_reconstruction" [B, T, H, W, C] and
"feature_reconstruction" [B, T, F].

Shapes: B batch, T time, H taxel rows, W taxel columns, C channels, F feature width,
D LSTM width.
"""

from typing import Sequence

import jax
import jax.numpy as jnp
from flax import linen as nn
from ml_collections import config_dict

from core import dotted


def default_config() -> config_dict.ConfigDict:
  """CNN-LSTM's sizes (our choice; seed 002 gives none)."""
  return config_dict.create(
      cnn_channels=(32, 64),  # one 3 x 3 SAME convolution (ReLU) per entry, per frame
      kernel_size=3,
      feature_dim=128,        # F, each frame's feature
      lstm_hidden=128,        # D
      mlp_hidden=64,          # the head's hidden width
      dropout=0.1,            # on the last hidden state, before the head
  )


def default_ae_config() -> config_dict.ConfigDict:
  """CNN-LSTM-AE: CNN-LSTM's sizes plus its decoders'."""
  config = default_config()
  config.decoder_channels = 32        # the deconvolution decoder's map width
  config.reconstruction_weight = 1.0  # aux_loss's weight against the regression MSE
  return config


def validate(config: config_dict.ConfigDict, input_shape: Sequence[int] | None = None) -> None:
  """Raise ValueError naming the first bad field; CNN-LSTM-AE configs carry its decoder's
  fields. `input_shape` (T, H, W, C) of one clip, if given, must be four positive sizes."""
  autoencoder = "reconstruction_weight" in config
  dotted.check_known(dotted.flatten(config),
                     default_ae_config() if autoencoder else default_config())
  channels = tuple(config.cnn_channels)
  if not channels or not all(isinstance(c, int) and c >= 1 for c in channels):
    raise ValueError(f"cnn_channels must be positive integers per layer, got {channels!r}")
  fields = ("kernel_size", "feature_dim", "lstm_hidden", "mlp_hidden")
  for field in fields + (("decoder_channels",) if autoencoder else ()):
    value = config[field]
    if not (isinstance(value, int) and value >= 1):
      raise ValueError(f"{field} must be a positive integer, got {value!r}")
  if not 0.0 <= config.dropout < 1.0:
    raise ValueError(f"dropout must be in [0, 1), got {config.dropout}")
  if autoencoder and not config.reconstruction_weight >= 0.0:
    raise ValueError(f"reconstruction_weight must be >= 0, got {config.reconstruction_weight}")
  if input_shape is not None and (len(input_shape) != 4
                                  or not all(int(n) >= 1 for n in input_shape)):
    raise ValueError(f"input_shape must be four positive sizes (T, H, W, C), "
                     f"got {tuple(input_shape)}")


class FrameEncoder(nn.Module):
  """[B, T, F] features of the frames of x [B, T, H, W, C], each frame on its own."""
  channels: tuple[int, ...]
  kernel_size: int
  feature_dim: int

  @nn.compact
  def __call__(self, x: jax.Array) -> jax.Array:
    b, t = x.shape[:2]
    y = x.reshape(b * t, *x.shape[2:])
    for i, c in enumerate(self.channels):
      y = nn.relu(nn.Conv(c, (self.kernel_size,) * 2, padding="SAME", name=f"conv{i}")(y))
    return nn.Dense(self.feature_dim, name="feature")(y.reshape(b, t, -1))


class FrameDecoder(nn.Module):
  """[B, T, H, W, C] frames of features [B, T, F]: Dense to [H, W, channels], then stride-1
  SAME ConvTransposes (ReLU between) to C channels."""
  frame_shape: tuple[int, int, int]
  channels: int
  kernel_size: int

  @nn.compact
  def __call__(self, features: jax.Array) -> jax.Array:
    b, t, _ = features.shape
    h, w, c = self.frame_shape
    y = nn.relu(nn.Dense(h * w * self.channels, name="project")(features))
    y = y.reshape(b * t, h, w, self.channels)
    kernel = (self.kernel_size,) * 2
    y = nn.relu(nn.ConvTranspose(self.channels, kernel, padding="SAME", name="deconv0")(y))
    y = nn.ConvTranspose(c, kernel, padding="SAME", name="deconv1")(y)
    return y.reshape(b, t, h, w, c)


class CNNLSTM(nn.Module):
  """(prediction [B, 2] of (dY, dZ) in mm, aux_loss [] = 0) from x [B, T, H, W, C]."""
  cnn_channels: tuple[int, ...]
  kernel_size: int
  feature_dim: int
  lstm_hidden: int
  mlp_hidden: int
  dropout: float

  def encode(self, x: jax.Array):
    """(features [B, T, F], final LSTM carry (c, h), each [B, D]) of x."""
    features = FrameEncoder(self.cnn_channels, self.kernel_size, self.feature_dim,
                            name="frame_encoder")(x)
    carry, _ = nn.RNN(nn.OptimizedLSTMCell(self.lstm_hidden, name="lstm"),
                      return_carry=True)(features)
    return features, carry

  def regress(self, hidden: jax.Array, deterministic: bool) -> jax.Array:
    """[B, 2] from the last hidden state [B, D]."""
    y = nn.Dropout(self.dropout)(hidden, deterministic=deterministic)
    y = nn.relu(nn.Dense(self.mlp_hidden, name="head_hidden")(y))
    return nn.Dense(2, name="head_output")(y)

  @nn.compact
  def __call__(self, x: jax.Array, deterministic: bool = True) -> tuple[jax.Array, jax.Array]:
    _, (_, hidden) = self.encode(x)
    return self.regress(hidden, deterministic), jnp.zeros((), x.dtype)


class CNNLSTMAE(CNNLSTM):
  """(prediction [B, 2] of (dY, dZ) in mm, aux_loss [] the weighted reconstruction MSE)
  from x [B, T, H, W, C]; the reconstructions are sown (module docstring)."""
  decoder_channels: int = 32
  reconstruction_weight: float = 1.0

  @nn.compact
  def __call__(self, x: jax.Array, deterministic: bool = True) -> tuple[jax.Array, jax.Array]:
    features, carry = self.encode(x)
    hidden = carry[1]
    frames = FrameDecoder(x.shape[2:], self.decoder_channels, self.kernel_size,
                          name="frame_decoder")(features)
    repeated = jnp.broadcast_to(hidden[:, None], (*features.shape[:2], hidden.shape[-1]))
    decoded = nn.RNN(nn.OptimizedLSTMCell(self.lstm_hidden, name="delstm"))(
        repeated, initial_carry=carry)
    feature_rec = nn.Dense(self.feature_dim, name="delstm_output")(decoded)
    self.sow("intermediates", "frame_reconstruction", frames)
    self.sow("intermediates", "feature_reconstruction", feature_rec)
    reconstruction = (jnp.mean((frames - x) ** 2)
                      + jnp.mean((feature_rec - jax.lax.stop_gradient(features)) ** 2))
    return self.regress(hidden, deterministic), self.reconstruction_weight * reconstruction


def from_config(config: config_dict.ConfigDict) -> CNNLSTM:
  """CNNLSTM, or CNNLSTMAE for a config with reconstruction_weight (a validated config)."""
  kw = dict(cnn_channels=tuple(config.cnn_channels), kernel_size=config.kernel_size,
            feature_dim=config.feature_dim, lstm_hidden=config.lstm_hidden,
            mlp_hidden=config.mlp_hidden, dropout=config.dropout)
  if "reconstruction_weight" in config:
    return CNNLSTMAE(decoder_channels=config.decoder_channels,
                     reconstruction_weight=config.reconstruction_weight, **kw)
  return CNNLSTM(**kw)
