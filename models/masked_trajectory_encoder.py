"""TaMeSo-bot's masked trajectory encoder (seed 001, section 2), in Flax Linen.

Per timestep: 9 taxel tokens (3-D force each) and 1 action token (6-D delta pose), each
projected to d_e = 248 and hard-concatenated with an 8-dimensional fixed sinusoidal 2-D
embedding of its place on the 3x3 grid (the action token sits at the centre): d = 256.
F/T, arm-pose and gripper-pose embeddings are soft-added with weights w_ft, w_arm,
w_grip, and a fixed sinusoidal time embedding tells the H steps apart. A bidirectional
encoder (4 layers, 8 heads, FFN 512, dropout 0.1) runs over the H x 10 tokens.

Training masks a random share of tokens, drawn from U(0, 0.6) per sample, and
reconstructs the masked taxels and actions (MSE). At query time only the current action
token is masked, and the representation is the mean over tokens and time.

Shapes: B batch, H window, N = 9 taxels, D = 256.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
from flax import linen as nn
from flax import struct
from ml_collections import config_dict

GRID = 3
TOKENS_PER_STEP = GRID * GRID + 1


def default_config() -> config_dict.ConfigDict:
  return config_dict.create(
      content_dim=248, spatial_dim=8, layers=4, heads=8, ffn_dim=512, dropout=0.1,
      window=15, w_ft=1.0, w_arm=1.0, w_grip=1.0, max_mask_ratio=0.6)


def sinusoid(positions: np.ndarray, dim: int) -> np.ndarray:
  """[P, dim] fixed sinusoidal embedding of scalar positions [P]."""
  freqs = np.exp(-math.log(10000.0) * np.arange(0, dim, 2) / dim)
  angles = positions[:, None] * freqs[None]
  out = np.zeros((len(positions), dim))
  out[:, 0::2] = np.sin(angles)
  out[:, 1::2] = np.cos(angles)
  return out


def spatial_embedding(dim: int = 8) -> np.ndarray:
  """[10, dim] 2-D sinusoidal embedding: rows then columns (dim/2 each) of the 3x3 grid,
  taxels in row-major order, then the action token at the centre (1, 1)."""
  rows, cols = np.divmod(np.arange(GRID * GRID), GRID)
  rows, cols = np.append(rows, 1), np.append(cols, 1)
  return np.concatenate([sinusoid(rows.astype(float), dim // 2),
                         sinusoid(cols.astype(float), dim // 2)], axis=1).astype(np.float32)


@struct.dataclass
class TrajectoryWindow:
  taxels: jax.Array    # [B, H, 9, 3] taxel forces, N
  action: jax.Array    # [B, H, 6] delta poses
  ft: jax.Array        # [B, H, 6] wrist force/torque
  arm: jax.Array       # [B, H, 7] arm (hand) pose
  gripper: jax.Array   # [B, H, 7] gripper pose


class EncoderBlock(nn.Module):
  heads: int
  ffn_dim: int
  dropout: float

  @nn.compact
  def __call__(self, x, deterministic: bool):
    y = nn.LayerNorm()(x)
    y = nn.MultiHeadDotProductAttention(num_heads=self.heads, dropout_rate=self.dropout,
                                        deterministic=deterministic)(y, y)
    x = x + nn.Dropout(self.dropout)(y, deterministic=deterministic)
    y = nn.LayerNorm()(x)
    y = nn.Dense(self.ffn_dim)(y)
    y = nn.gelu(y)
    y = nn.Dense(x.shape[-1])(y)
    return x + nn.Dropout(self.dropout)(y, deterministic=deterministic)


class MaskedTrajectoryEncoder(nn.Module):
  content_dim: int = 248
  spatial_dim: int = 8
  layers: int = 4
  heads: int = 8
  ffn_dim: int = 512
  dropout: float = 0.1
  w_ft: float = 1.0
  w_arm: float = 1.0
  w_grip: float = 1.0

  @nn.compact
  def __call__(self, window: TrajectoryWindow, mask: jax.Array, deterministic: bool = True):
    """Encoded tokens [B, H, 10, D] and reconstructions (taxels [B, H, 9, 3], action
    [B, H, 6]). `mask` [B, H, 10] is True where a token's content is hidden."""
    b, h = window.action.shape[:2]
    d = self.content_dim + self.spatial_dim
    taxel = nn.Dense(self.content_dim, name="taxel_proj")(window.taxels)        # [B, H, 9, de]
    action = nn.Dense(self.content_dim, name="action_proj")(window.action)[:, :, None]
    content = jnp.concatenate([taxel, action], axis=2)                            # [B, H, 10, de]
    mask_token = self.param("mask_token", nn.initializers.normal(0.02), (self.content_dim,))
    content = jnp.where(mask[..., None], mask_token, content)
    spatial = jnp.broadcast_to(jnp.asarray(spatial_embedding(self.spatial_dim)),
                               (b, h, TOKENS_PER_STEP, self.spatial_dim))
    x = jnp.concatenate([content, spatial], axis=-1)                             # [B, H, 10, d]
    aux = (self.w_ft * nn.Dense(d, name="ft_proj")(window.ft)
           + self.w_arm * nn.Dense(d, name="arm_proj")(window.arm)
           + self.w_grip * nn.Dense(d, name="grip_proj")(window.gripper))        # [B, H, d]
    time = jnp.asarray(sinusoid(np.arange(h, dtype=float), d), jnp.float32)
    x = x + (aux + time[None])[:, :, None]
    x = x.reshape(b, h * TOKENS_PER_STEP, d)
    for i in range(self.layers):
      x = EncoderBlock(self.heads, self.ffn_dim, self.dropout, name=f"block{i}")(x, deterministic)
    x = nn.LayerNorm()(x).reshape(b, h, TOKENS_PER_STEP, d)
    recon_taxels = nn.Dense(3, name="taxel_head")(x[:, :, :GRID * GRID])
    recon_action = nn.Dense(6, name="action_head")(x[:, :, GRID * GRID])
    return x, (recon_taxels, recon_action)


def from_config(cfg: config_dict.ConfigDict) -> MaskedTrajectoryEncoder:
  return MaskedTrajectoryEncoder(
      content_dim=cfg.content_dim, spatial_dim=cfg.spatial_dim, layers=cfg.layers,
      heads=cfg.heads, ffn_dim=cfg.ffn_dim, dropout=cfg.dropout, w_ft=cfg.w_ft,
      w_arm=cfg.w_arm, w_grip=cfg.w_grip)


def random_mask(rng: jax.Array, batch: int, window: int,
                max_ratio: float) -> tuple[jax.Array, jax.Array]:
  """Mask [B, H, 10] hiding a share r ~ U(0, max_ratio) of each sample's tokens, and r [B]."""
  k_ratio, k_tokens = jax.random.split(rng)
  ratio = jax.random.uniform(k_ratio, (batch,), maxval=max_ratio)
  scores = jax.random.uniform(k_tokens, (batch, window * TOKENS_PER_STEP))
  count = jnp.floor(ratio * window * TOKENS_PER_STEP)
  rank = jnp.argsort(jnp.argsort(scores, axis=1), axis=1)
  mask = rank < count[:, None]
  return mask.reshape(batch, window, TOKENS_PER_STEP), ratio


def query_mask(batch: int, window: int) -> jax.Array:
  """[B, H, 10] hiding only the current (last) action token, unknown at execution."""
  return jnp.zeros((batch, window, TOKENS_PER_STEP), bool).at[:, -1, -1].set(True)


def reconstruction_loss(window: TrajectoryWindow, mask: jax.Array, recon) -> jax.Array:
  """[] mean squared error over the masked taxel and action tokens (0 if none is masked)."""
  recon_taxels, recon_action = recon
  err_taxels = jnp.sum((recon_taxels - window.taxels) ** 2, -1)   # [B, H, 9]
  err_action = jnp.sum((recon_action - window.action) ** 2, -1)   # [B, H]
  err = jnp.concatenate([err_taxels, err_action[..., None]], axis=-1)
  dims = jnp.array([3.0] * (GRID * GRID) + [6.0])
  return jnp.sum(err * mask) / jnp.maximum(jnp.sum(mask * dims), 1.0)


def represent(model: MaskedTrajectoryEncoder, params, window: TrajectoryWindow) -> jax.Array:
  """[B, D] query representation: current action masked, mean over tokens and time."""
  b, h = window.action.shape[:2]
  tokens, _ = model.apply(params, window, query_mask(b, h), deterministic=True)
  return jnp.mean(tokens, axis=(1, 2))
