"""Transformer blocks shared by the policies of models/ (ACT, Conv3D-TS and VTTB):
multi-head attention with key padding and attention masks, DETR-style encoder and decoder
layers (post-norm as ACT builds them, or pre-norm), a pre-norm cross-attention encoder
(one modality's queries attending another's keys and values, seed 004 Section III-B.2), a
feed-forward block, fixed 1-D and 2-D sine position embeddings and learned embeddings.

Position embeddings are added to queries and keys but not to values, at every layer, as
DETR and ACT do (Carion et al. 2020; Zhao et al. 2023). Masks follow PyTorch's boolean
`key_padding_mask` [B, K] and `attn_mask` [B or 1, Q, K]: True marks a key that no query
(key_padding_mask) or that query (attention_mask) may attend to.

Every module takes `dtype` (compute) and `param_dtype` (storage), so that bf16 compute
keeps fp32 params; attention logits and softmax are always computed in fp32.

Shapes: B batch, Q queries, K keys, T tokens, D model width, H heads, D_h = D / H.
"""

import math
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import linen as nn

ACTIVATIONS: dict[str, Callable[[jax.Array], jax.Array]] = {"relu": nn.relu, "gelu": nn.gelu}

# ACT's transformer resets every matrix with Xavier-uniform (DETR's _reset_parameters).
xavier = nn.initializers.xavier_uniform()


def sine_embedding_1d(positions: int, dim: int, temperature: float = 10000.0) -> np.ndarray:
  """[P, D] fixed sinusoidal table (Vaswani et al. 2017) for positions 0..P-1: channel j
  holds sin (j even) or cos (j odd) of p / temperature^(2 floor(j/2) / D)."""
  j = np.arange(dim)
  angles = np.arange(positions)[:, None] / temperature ** (2 * (j // 2) / dim)[None]
  return np.where(j % 2 == 0, np.sin(angles), np.cos(angles)).astype(np.float32)


def sine_embedding_2d(height: int, width: int, dim: int,
                      temperature: float = 10000.0) -> np.ndarray:
  """[H, W, D] DETR's normalised 2-D sine embedding of a feature map (ACT's
  ACTSinusoidalPositionEmbedding2d): the first D/2 channels encode the row, the last D/2
  the column. Coordinates 1..H (1..W) are scaled to (0, 2 pi]; within each half, channel
  j holds sin (j even) or cos (j odd) of coordinate / temperature^(2 floor(j/2) / (D/2))."""
  if dim % 4:
    raise ValueError(f"a 2-D sine embedding needs dim divisible by 4, got {dim}")
  half = dim // 2
  eps = 1e-6
  rows = np.arange(1, height + 1) / (height + eps) * 2 * math.pi
  cols = np.arange(1, width + 1) / (width + eps) * 2 * math.pi
  j = np.arange(half)
  freqs = temperature ** (2 * (j // 2) / half)

  def encode(coords):
    angles = coords[:, None] / freqs[None]
    return np.where(j % 2 == 0, np.sin(angles), np.cos(angles))

  row = np.broadcast_to(encode(rows)[:, None], (height, width, half))
  col = np.broadcast_to(encode(cols)[None], (height, width, half))
  return np.concatenate([row, col], axis=-1).astype(np.float32)


class LearnedEmbedding(nn.Module):
  """[count, D] learned table, initialised N(0, stddev^2) (torch.nn.Embedding's default,
  which ACT uses for its queries and 1-D positions)."""
  count: int
  dim: int
  stddev: float = 1.0
  param_dtype: Any = jnp.float32

  @nn.compact
  def __call__(self) -> jax.Array:
    return self.param("embedding", nn.initializers.normal(self.stddev),
                      (self.count, self.dim), self.param_dtype)


def attention_weights(query: jax.Array, key: jax.Array,
                      key_padding_mask: jax.Array | None = None,
                      attention_mask: jax.Array | None = None) -> jax.Array:
  """[B, H, Q, K] softmax(q k^T / sqrt(D_h)) in fp32 of query [B, Q, H, D_h] and key
  [B, K, H, D_h]; key_padding_mask [B, K] (True = padded) gives those keys weight 0, and
  attention_mask [B or 1, Q, K] (True = blocked) gives key k weight 0 for query q."""
  scale = 1.0 / math.sqrt(query.shape[-1])
  logits = jnp.einsum("bqhd,bkhd->bhqk", query.astype(jnp.float32),
                      key.astype(jnp.float32)) * scale
  # finfo.min rather than -inf: a row with every key blocked stays finite (uniform)
  if key_padding_mask is not None:
    logits = jnp.where(key_padding_mask[:, None, None, :], jnp.finfo(jnp.float32).min, logits)
  if attention_mask is not None:
    logits = jnp.where(attention_mask[:, None], jnp.finfo(jnp.float32).min, logits)
  return jax.nn.softmax(logits, axis=-1)


class MultiHeadAttention(nn.Module):
  """Scaled dot-product attention over H heads with separate query, key and value inputs.
  The weights [B, H, Q, K] (before dropout) are sown as intermediates/attention_weights."""
  heads: int
  dropout: float = 0.0
  dtype: Any = jnp.float32
  param_dtype: Any = jnp.float32

  @nn.compact
  def __call__(self, query: jax.Array, key: jax.Array, value: jax.Array,
               key_padding_mask: jax.Array | None = None,
               deterministic: bool = True,
               attention_mask: jax.Array | None = None) -> jax.Array:
    """[B, Q, D] from query [B, Q, D], key and value [B, K, D], key_padding_mask [B, K]
    and attention_mask [B or 1, Q, K] (True = blocked)."""
    dim = query.shape[-1]
    if dim % self.heads:
      raise ValueError(f"attention width {dim} is not divisible by heads={self.heads}")
    project = lambda name, x: nn.DenseGeneral(
        (self.heads, dim // self.heads), kernel_init=xavier, dtype=self.dtype,
        param_dtype=self.param_dtype, name=name)(x)
    q, k, v = project("query", query), project("key", key), project("value", value)
    weights = attention_weights(q, k, key_padding_mask, attention_mask)
    self.sow("intermediates", "attention_weights", weights)
    weights = nn.Dropout(self.dropout)(weights, deterministic=deterministic)
    out = jnp.einsum("bhqk,bkhd->bqhd", weights.astype(self.dtype), v)
    return nn.DenseGeneral(dim, axis=(-2, -1), kernel_init=xavier, dtype=self.dtype,
                           param_dtype=self.param_dtype, name="out")(out)


class FeedForward(nn.Module):
  """[B, T, D] -> [B, T, D]: Dense(ffn_dim), activation, dropout, Dense(D)."""
  ffn_dim: int
  dropout: float = 0.0
  activation: str = "relu"
  dtype: Any = jnp.float32
  param_dtype: Any = jnp.float32

  @nn.compact
  def __call__(self, x: jax.Array, deterministic: bool = True) -> jax.Array:
    dense = lambda features, name: nn.Dense(features, kernel_init=xavier, dtype=self.dtype,
                                            param_dtype=self.param_dtype, name=name)
    y = ACTIVATIONS[self.activation](dense(self.ffn_dim, "hidden")(x))
    y = nn.Dropout(self.dropout)(y, deterministic=deterministic)
    return dense(x.shape[-1], "output")(y)


def _with_position(x: jax.Array, pos: jax.Array | None) -> jax.Array:
  return x if pos is None else x + pos.astype(x.dtype)


class EncoderLayer(nn.Module):
  """Self-attention and feed-forward, each with a residual: post-norm (LayerNorm after
  each residual, DETR and ACT's default) or pre-norm (LayerNorm before each block)."""
  heads: int
  ffn_dim: int
  dropout: float = 0.1
  pre_norm: bool = False
  activation: str = "relu"
  dtype: Any = jnp.float32
  param_dtype: Any = jnp.float32

  @nn.compact
  def __call__(self, x: jax.Array, pos: jax.Array | None = None,
               key_padding_mask: jax.Array | None = None,
               deterministic: bool = True,
               attention_mask: jax.Array | None = None) -> jax.Array:
    """[B, T, D] from x [B, T, D], pos [B or 1, T, D] added to queries and keys,
    key_padding_mask [B, T] (True = padded token), attention_mask [B or 1, T, T]
    (True = query t may not attend key t', e.g. a causal mask)."""
    kw = dict(dtype=self.dtype, param_dtype=self.param_dtype)
    norm = lambda name: nn.LayerNorm(name=name, **kw)
    drop = lambda y: nn.Dropout(self.dropout)(y, deterministic=deterministic)
    attention = MultiHeadAttention(self.heads, self.dropout, name="self_attention", **kw)
    ffn = FeedForward(self.ffn_dim, self.dropout, self.activation, name="ffn", **kw)
    if self.pre_norm:
      y = norm("norm1")(x)
      qk = _with_position(y, pos)
      x = x + drop(attention(qk, qk, y, key_padding_mask, deterministic, attention_mask))
      return x + drop(ffn(norm("norm2")(x), deterministic))
    qk = _with_position(x, pos)
    x = norm("norm1")(x + drop(attention(qk, qk, x, key_padding_mask, deterministic,
                                         attention_mask)))
    return norm("norm2")(x + drop(ffn(x, deterministic)))


class DecoderLayer(nn.Module):
  """Self-attention over the queries, cross-attention to the encoder's memory and
  feed-forward, each with a residual; post-norm or pre-norm as EncoderLayer."""
  heads: int
  ffn_dim: int
  dropout: float = 0.1
  pre_norm: bool = False
  activation: str = "relu"
  dtype: Any = jnp.float32
  param_dtype: Any = jnp.float32

  @nn.compact
  def __call__(self, x: jax.Array, memory: jax.Array, query_pos: jax.Array | None = None,
               memory_pos: jax.Array | None = None,
               memory_padding_mask: jax.Array | None = None,
               deterministic: bool = True) -> jax.Array:
    """[B, Q, D] from queries x [B, Q, D] and memory [B, K, D]; query_pos [B or 1, Q, D],
    memory_pos [B or 1, K, D]; memory_padding_mask [B, K] (True = padded)."""
    kw = dict(dtype=self.dtype, param_dtype=self.param_dtype)
    norm = lambda name: nn.LayerNorm(name=name, **kw)
    drop = lambda y: nn.Dropout(self.dropout)(y, deterministic=deterministic)
    self_attention = MultiHeadAttention(self.heads, self.dropout, name="self_attention", **kw)
    cross_attention = MultiHeadAttention(self.heads, self.dropout, name="cross_attention",
                                         **kw)
    ffn = FeedForward(self.ffn_dim, self.dropout, self.activation, name="ffn", **kw)
    memory_k = _with_position(memory, memory_pos)
    if self.pre_norm:
      y = norm("norm1")(x)
      qk = _with_position(y, query_pos)
      x = x + drop(self_attention(qk, qk, y, None, deterministic))
      y = norm("norm2")(x)
      x = x + drop(cross_attention(_with_position(y, query_pos), memory_k, memory,
                                   memory_padding_mask, deterministic))
      return x + drop(ffn(norm("norm3")(x), deterministic))
    qk = _with_position(x, query_pos)
    x = norm("norm1")(x + drop(self_attention(qk, qk, x, None, deterministic)))
    x = norm("norm2")(x + drop(cross_attention(_with_position(x, query_pos), memory_k, memory,
                                               memory_padding_mask, deterministic)))
    return norm("norm3")(x + drop(ffn(x, deterministic)))


class Encoder(nn.Module):
  """`layers` EncoderLayers, then a LayerNorm if final_norm (ACT: only with pre-norm)."""
  layers: int
  heads: int
  ffn_dim: int
  dropout: float = 0.1
  pre_norm: bool = False
  final_norm: bool = False
  activation: str = "relu"
  dtype: Any = jnp.float32
  param_dtype: Any = jnp.float32

  @nn.compact
  def __call__(self, x: jax.Array, pos: jax.Array | None = None,
               key_padding_mask: jax.Array | None = None,
               deterministic: bool = True,
               attention_mask: jax.Array | None = None) -> jax.Array:
    """[B, T, D]; arguments as EncoderLayer."""
    kw = dict(dtype=self.dtype, param_dtype=self.param_dtype)
    for i in range(self.layers):
      x = EncoderLayer(self.heads, self.ffn_dim, self.dropout, self.pre_norm, self.activation,
                       name=f"layer{i}", **kw)(x, pos, key_padding_mask, deterministic,
                                               attention_mask)
    return nn.LayerNorm(name="final_norm", **kw)(x) if self.final_norm else x


class CrossEncoderLayer(nn.Module):
  """Pre-norm cross-attention and feed-forward, each with a residual (seed 004, Section
  III-B.2; Tsai et al. 2019's crossmodal transformer):
    Z^ = MCA(LN(Z), LN(S), LN(S)) + Z;  Z' = MLP(LN(Z^)) + Z^,
  where the source S is the other modality's input tokens, the same at every layer."""
  heads: int
  ffn_dim: int
  dropout: float = 0.1
  activation: str = "gelu"
  dtype: Any = jnp.float32
  param_dtype: Any = jnp.float32

  @nn.compact
  def __call__(self, x: jax.Array, source: jax.Array,
               source_padding_mask: jax.Array | None = None,
               attention_mask: jax.Array | None = None,
               deterministic: bool = True) -> jax.Array:
    """[B, Q, D] from queries x [B, Q, D] and source [B, K, D]; source_padding_mask
    [B, K] (True = padded), attention_mask [B or 1, Q, K] (True = blocked)."""
    kw = dict(dtype=self.dtype, param_dtype=self.param_dtype)
    norm = lambda name: nn.LayerNorm(name=name, **kw)
    drop = lambda y: nn.Dropout(self.dropout)(y, deterministic=deterministic)
    source = norm("source_norm")(source)
    y = MultiHeadAttention(self.heads, self.dropout, name="cross_attention", **kw)(
        norm("norm1")(x), source, source, source_padding_mask, deterministic, attention_mask)
    x = x + drop(y)
    ffn = FeedForward(self.ffn_dim, self.dropout, self.activation, name="ffn", **kw)
    return x + drop(ffn(norm("norm2")(x), deterministic))


class CrossEncoder(nn.Module):
  """`layers` CrossEncoderLayers over one source, then a LayerNorm if final_norm."""
  layers: int
  heads: int
  ffn_dim: int
  dropout: float = 0.1
  final_norm: bool = False
  activation: str = "gelu"
  dtype: Any = jnp.float32
  param_dtype: Any = jnp.float32

  @nn.compact
  def __call__(self, x: jax.Array, source: jax.Array,
               source_padding_mask: jax.Array | None = None,
               attention_mask: jax.Array | None = None,
               deterministic: bool = True) -> jax.Array:
    """[B, Q, D]; arguments as CrossEncoderLayer."""
    kw = dict(dtype=self.dtype, param_dtype=self.param_dtype)
    for i in range(self.layers):
      x = CrossEncoderLayer(self.heads, self.ffn_dim, self.dropout, self.activation,
                            name=f"layer{i}", **kw)(x, source, source_padding_mask,
                                                    attention_mask, deterministic)
    return nn.LayerNorm(name="final_norm", **kw)(x) if self.final_norm else x


class Decoder(nn.Module):
  """`layers` DecoderLayers, then a LayerNorm if final_norm (DETR and ACT: always)."""
  layers: int
  heads: int
  ffn_dim: int
  dropout: float = 0.1
  pre_norm: bool = False
  final_norm: bool = True
  activation: str = "relu"
  dtype: Any = jnp.float32
  param_dtype: Any = jnp.float32

  @nn.compact
  def __call__(self, x: jax.Array, memory: jax.Array, query_pos: jax.Array | None = None,
               memory_pos: jax.Array | None = None,
               memory_padding_mask: jax.Array | None = None,
               deterministic: bool = True) -> jax.Array:
    """[B, Q, D]; arguments as DecoderLayer."""
    kw = dict(dtype=self.dtype, param_dtype=self.param_dtype)
    for i in range(self.layers):
      x = DecoderLayer(self.heads, self.ffn_dim, self.dropout, self.pre_norm, self.activation,
                       name=f"layer{i}", **kw)(x, memory, query_pos, memory_pos,
                                               memory_padding_mask, deterministic)
    return nn.LayerNorm(name="final_norm", **kw)(x) if self.final_norm else x
