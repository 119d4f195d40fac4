"""The Conv3D-Temporal-Spatial transformer (Conv3D-TS, seed 002, Section III.C and Fig. 4),
which estimates the insertion error (dY, dZ) in mm from a tactile clip, in Flax Linen.

- Tokenizer: a 3-D convolution whose kernel (d, h, w) equals its stride, VALID padding, with
  N_C output channels: ViT's patch embedding extended to time. Non-overlapping patches
  give N_D x N_H x N_W tokens, N_D = floor(T / d), N_H = floor(H / h), N_W = floor(W / w);
  the rows, columns and steps that do not fill a patch are dropped.
- Temporal encoder: one token per temporal patch, [B, N_D, N_H * N_W * N_C], plus a learned
  temporal position P_T, then L encoder layers.
- Spatial encoder: one token per spatial patch, [B, N_H * N_W, N_D * N_C] (its features the
  N_D x N_C values of that position), plus a learned spatial position P_S, then L layers.
- Head: the flattened tokens through a two-layer MLP to [B, 2].

Encoder layers are pre-norm (LayerNorm before each block) with a GELU MLP (seed 002,
III.C), followed by a final LayerNorm as ViT's pre-norm encoder has. Positions are added
once to the encoder's input, as the seed's Z + P and ViT do (not at every layer as DETR).

Ablations (seed 002, Table II) are config flags: `temporal` and `spatial` switch either
encoder off; with both off, the conv tokens go flattened into the MLP ("Conv3D").

The seed's sizes besides the kernel and L are in its code, which we do not have; the widths
here are our choice (default_config).

The module returns (prediction [B, 2], aux_loss []) with aux_loss = 0, the interface every
model of models/error_estimators.py shares.

Shapes: B batch, T time, H taxel rows, W taxel columns, C channels (pads x force axes),
N_D x N_H x N_W tokens of N_C channels, D_T = N_H * N_W * N_C, D_S = N_D * N_C.
"""

from typing import Sequence

import jax
import jax.numpy as jnp
from flax import linen as nn
from ml_collections import config_dict

from core import dotted
from models import transformer

# ViT's position-embedding init (Dosovitskiy et al. 2021): N(0, 0.02^2).
POSITION_STDDEV = 0.02


def default_config() -> config_dict.ConfigDict:
  """Seed 002's best kernel and L = 1. At input [750, 4, 6, 6]: N_D = 5 tokens of
  D_T = 64 for the temporal encoder, 1 token of D_S = 320 for the spatial encoder."""
  return config_dict.create(
      kernel=(150, 4, 6),     # (d, h, w): seed 002 Fig. 6, depth 150 over the whole 4 x 6 pad
      embed_channels=64,      # N_C
      heads=4,                # must divide D_T (temporal) and D_S (spatial)
      ffn_dim=256,            # both encoders' MLP width
      layers=1,               # L per encoder, seed 002 III.C
      dropout=0.1,
      mlp_hidden=128,         # the head's hidden width
      temporal=True,          # Table II ablations: the temporal encoder on/off
      spatial=True,           # ... and the spatial encoder
  )


def token_grid(kernel: Sequence[int], input_shape: Sequence[int]) -> tuple[int, int, int]:
  """(N_D, N_H, N_W) tokens of a (d, h, w) kernel over an input (T, H, W, C)."""
  return tuple(int(n) // int(k) for n, k in zip(input_shape[:3], kernel))


def validate(config: config_dict.ConfigDict, input_shape: Sequence[int] | None = None) -> None:
  """Raise ValueError naming the first bad field. With `input_shape` (T, H, W, C) of one
  clip, also check the kernel against the input and heads against both encoders' widths."""
  dotted.check_known(dotted.flatten(config), default_config())
  kernel = tuple(config.kernel)
  if len(kernel) != 3 or not all(isinstance(k, int) and k >= 1 for k in kernel):
    raise ValueError(f"kernel must be three positive integers (d, h, w), got {kernel!r}")
  for field in ("embed_channels", "heads", "ffn_dim", "layers", "mlp_hidden"):
    value = config[field]
    if not (isinstance(value, int) and value >= 1):
      raise ValueError(f"{field} must be a positive integer, got {value!r}")
  if not 0.0 <= config.dropout < 1.0:
    raise ValueError(f"dropout must be in [0, 1), got {config.dropout}")
  for field in ("temporal", "spatial"):
    if not isinstance(config[field], bool):
      raise ValueError(f"{field} must be a bool, got {config[field]!r}")
  if input_shape is None:
    return
  if len(input_shape) != 4:
    raise ValueError(f"input_shape must be (T, H, W, C) of one clip, got {tuple(input_shape)}")
  for axis, (name, k, n) in enumerate(zip("dhw", kernel, input_shape)):
    if k > n:
      raise ValueError(f"kernel[{axis}] ({name}={k}) is larger than the input's "
                       f"{'THW'[axis]}={n}; kernel={kernel}, input_shape={tuple(input_shape)}")
  n_d, n_h, n_w = token_grid(kernel, input_shape)
  widths = {"temporal": ("D_T = N_H * N_W * embed_channels", n_h * n_w * config.embed_channels),
            "spatial": ("D_S = N_D * embed_channels", n_d * config.embed_channels)}
  for encoder, (formula, width) in widths.items():
    if config[encoder] and width % config.heads:
      raise ValueError(f"heads ({config.heads}) must divide the {encoder} encoder's width "
                       f"{formula} = {width}")


def tokenize_patches(x: jax.Array, kernel: Sequence[int]) -> jax.Array:
  """[B, N_D * N_H * N_W, d * h * w * C] the raw contents of the non-overlapping patches of
  x [B, T, H, W, C]: tokens in (N_D, N_H, N_W) row-major order, each patch flattened in
  (d, h, w, C) order, the order of a Flax Conv kernel [d, h, w, C, N_C]. So the tokenizer's
  output, reshaped to [B, N, N_C], is this @ kernel.reshape(-1, N_C) + bias."""
  d, h, w = kernel
  b, *_, c = x.shape
  n_d, n_h, n_w = token_grid(kernel, x.shape[1:])
  x = x[:, :n_d * d, :n_h * h, :n_w * w]
  x = x.reshape(b, n_d, d, n_h, h, n_w, w, c).transpose(0, 1, 3, 5, 2, 4, 6, 7)
  return x.reshape(b, n_d * n_h * n_w, d * h * w * c)


class Tokenizer3D(nn.Module):
  """[B, N_D, N_H, N_W, N_C] from x [B, T, H, W, C]: a 3-D conv, kernel = stride, VALID."""
  kernel: tuple[int, int, int]
  channels: int

  @nn.compact
  def __call__(self, x: jax.Array) -> jax.Array:
    return nn.Conv(self.channels, self.kernel, strides=self.kernel, padding="VALID",
                   name="conv")(x)


class FactorisedEncoder(nn.Module):
  """[B, S, D] -> [B, S, D]: a learned position [S, D] added, then `layers` pre-norm GELU
  encoder layers and a final LayerNorm."""
  layers: int
  heads: int
  ffn_dim: int
  dropout: float

  @nn.compact
  def __call__(self, x: jax.Array, deterministic: bool = True) -> jax.Array:
    _, s, d = x.shape
    x = x + transformer.LearnedEmbedding(s, d, stddev=POSITION_STDDEV, name="position")()
    return transformer.Encoder(self.layers, self.heads, self.ffn_dim, self.dropout,
                               pre_norm=True, final_norm=True, activation="gelu",
                               name="encoder")(x, deterministic=deterministic)


class Conv3DTS(nn.Module):
  """(prediction [B, 2] of (dY, dZ) in mm, aux_loss [] = 0) from x [B, T, H, W, C]."""
  kernel: tuple[int, int, int]
  embed_channels: int
  heads: int
  ffn_dim: int
  layers: int
  dropout: float
  mlp_hidden: int
  temporal: bool = True
  spatial: bool = True

  @nn.compact
  def __call__(self, x: jax.Array, deterministic: bool = True) -> tuple[jax.Array, jax.Array]:
    z = Tokenizer3D(self.kernel, self.embed_channels, name="tokenizer")(x)
    b, n_d, n_h, n_w, n_c = z.shape
    encoder = lambda name: FactorisedEncoder(self.layers, self.heads, self.ffn_dim,
                                             self.dropout, name=name)
    z = z.reshape(b, n_d, n_h * n_w * n_c)
    if self.temporal:
      z = encoder("temporal_encoder")(z, deterministic)
    if self.spatial:
      # seed 002 III.C: the temporal output's second axis split into positions and channels
      z = z.reshape(b, n_d, n_h * n_w, n_c).transpose(0, 2, 1, 3).reshape(b, n_h * n_w, -1)
      z = encoder("spatial_encoder")(z, deterministic)
    y = nn.gelu(nn.Dense(self.mlp_hidden, name="head_hidden")(z.reshape(b, -1)))
    y = nn.Dropout(self.dropout)(y, deterministic=deterministic)
    return nn.Dense(2, name="head_output")(y), jnp.zeros((), x.dtype)


def from_config(config: config_dict.ConfigDict) -> Conv3DTS:
  """The module of a (validated) config."""
  return Conv3DTS(kernel=tuple(config.kernel), embed_channels=config.embed_channels,
                  heads=config.heads, ffn_dim=config.ffn_dim, layers=config.layers,
                  dropout=config.dropout, mlp_hidden=config.mlp_hidden,
                  temporal=config.temporal, spatial=config.spatial)
