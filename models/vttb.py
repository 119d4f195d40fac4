"""VTTB (seed 004, Gu and Demiris, Fig. 2 and Section III-B): a visuo-tactile
cross-attention transformer with a GMM-MLP head, in Flax Linen.

Per step t of a history of T frames:
- depth and tactile images each pass their own ResNet18 (models/resnet.py); the feature
  map is average-pooled adaptively (PyTorch's AdaptiveAvgPool2d bins, so any image size
  works) to a 5 x 6 grid of patches (seed: "split both visual and tactile images into
  5 x 6 patches"), projected linearly to D, plus a learned 1-D position per patch;
- proprioception [P] is projected linearly to one token, and one learned aggregation
  token is added per step;
- every token of frame t gets the sinusoidal temporal position of t (Section III-B.1).
Fusion (Section III-B.2):
- two pre-norm cross-attention encoders (transformer.CrossEncoder): depth queries attend
  to tactile keys and values, and tactile to depth; the source is the other modality's
  input tokens at every layer, as the seed's K_B, V_B = LN(Z_B^0);
- the two streams, proprio and aggregation tokens are concatenated into a standard
  pre-norm transformer encoder (ViT's: GELU, final LayerNorm);
- each step's aggregation token goes through the GMM-MLP head (models/gmm.py), so the
  output is one mixture per step: logits [B, T, K], means and stds [B, T, K, A].
Time is causal: every attention block masks keys of frames later than the query's, so
the prediction of step t depends on frames <= t only; padded frames (step_is_pad) are
masked as keys everywhere and left out of the loss (gmm.sequence_nll, averaged over the T
predictions: Section III-C.4).

Ablations (Section IV-C): modalities "depth" (No Tactile) or "tactile" (No Depth) drop the
other modality's tokens, and the remaining one passes a standard pre-norm self-attention
encoder of cross_layers layers in place of the cross-attention pair ("our cross-attention
transformer encoder is the same as a standard transformer encoder").

Not given by the seed, ours: the feed-forward width 4 D and GELU (ViT), dropout 0.1, the
cross encoders' depth (the seed's L of its cross-attention equations, 6 by default, as the
global encoder's), GroupNorm in the ResNet (models/resnet.py says why).

Inputs (a dict; the data pipeline and the live policy scale them, the model does not):
- "depth" [B, T, H, W, 1] float, depth over the camera's far clip, in [0, 1];
- "tactile" [B, T, h, w, 1] float, current minus first pad frame (seed 004, III-C.1),
  scaled to [-1, 1];
- "proprio" [B, T, P] float, P = 7: end-effector position and quaternion relative to the
  start pose (seed 004, III-C.1);
- "step_is_pad" [B, T] bool (optional; True = padded frame);
- "actions" [B, T, A] in [-1, 1] (training only; seed 004, III-C.2).

Shapes: B batch, T history, N patches per image, S tokens, K modes, A action dim, P proprio
dim, D width, H x W an image.
"""

import dataclasses
from typing import Any, Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import linen as nn
from ml_collections import config_dict

from core import dotted
from models import gmm, resnet, transformer

COMPUTE_DTYPES = {"float32": jnp.float32, "bfloat16": jnp.bfloat16}
MODALITIES = {"depth+tactile": ("depth", "tactile"), "depth": ("depth",),
              "tactile": ("tactile",)}


def default_config() -> config_dict.ConfigDict:
  """Seed 004's sizes (Section III-C.4) for VTTB and, in `rnn` and `vtt`, its baselines."""
  return config_dict.create(
      modalities="depth+tactile",    # or "depth" (No Tactile), "tactile" (No Depth)
      action_dim=6,                  # delta translation and axis-angle delta rotation
      proprio_dim=7,                 # end-effector position and quaternion
      history=10,                    # T
      patch_grid=(5, 6),             # rows x columns of patches per image
      dim=384,                       # D
      heads=6,
      layers=6,                      # the standard (global) encoder
      cross_layers=6,                # each cross-attention encoder
      ffn_dim=1536,                  # 4 D, ViT's ratio
      dropout=0.1,
      activation="gelu",
      backbone=config_dict.create(width=64, stage_sizes=(2, 2, 2, 2), group_size=16),
      head=config_dict.create(hidden_sizes=(1024, 1024), num_modes=5, min_std=gmm.MIN_STD),
      compute_dtype="float32",       # or "bfloat16"; params stay float32
      rnn=config_dict.create(hidden=400, layers=2),   # BC-RNN (robomimic's width)
      # BC-VTT's auxiliary losses: contact (where the batch has "contact") and alignment
      vtt=config_dict.create(contact_weight=0.1, alignment_weight=0.1),
  )


def _require(ok: bool, message: str) -> None:
  if not ok:
    raise ValueError(message)


def _positive_int(value) -> bool:
  return isinstance(value, int) and not isinstance(value, bool) and value >= 1


def validate_config(config: config_dict.ConfigDict) -> None:
  """Raise ValueError naming the first bad key, with its valid range or values."""
  dotted.check_known(dotted.flatten(config), default_config())
  _require(config.modalities in MODALITIES,
           f"modalities must be one of {', '.join(MODALITIES)}, got {config.modalities!r}")
  for field in ("action_dim", "proprio_dim", "history", "dim", "heads", "layers", "ffn_dim"):
    _require(_positive_int(config[field]),
             f"{field} must be a positive integer, got {config[field]!r}")
  _require(isinstance(config.cross_layers, int) and config.cross_layers >= 0,
           f"cross_layers must be an integer >= 0, got {config.cross_layers!r}")
  grid = tuple(config.patch_grid)
  _require(len(grid) == 2 and all(_positive_int(g) for g in grid),
           f"patch_grid must be two positive integers (rows, columns), got {grid!r}")
  _require(config.dim % config.heads == 0,
           f"dim ({config.dim}) must be divisible by heads ({config.heads})")
  _require(0.0 <= config.dropout < 1.0, f"dropout must be in [0, 1), got {config.dropout}")
  _require(config.activation in transformer.ACTIVATIONS,
           f"activation must be one of {', '.join(transformer.ACTIVATIONS)}, "
           f"got {config.activation!r}")
  _require(config.compute_dtype in COMPUTE_DTYPES,
           f"compute_dtype must be one of {', '.join(COMPUTE_DTYPES)}, "
           f"got {config.compute_dtype!r}")
  for field in ("width", "group_size"):
    _require(_positive_int(config.backbone[field]),
             f"backbone.{field} must be a positive integer, got {config.backbone[field]!r}")
  stages = tuple(config.backbone.stage_sizes)
  _require(len(stages) >= 1 and all(_positive_int(s) for s in stages),
           f"backbone.stage_sizes must be positive integers per stage, got {stages!r}")
  hidden = tuple(config.head.hidden_sizes)
  _require(all(_positive_int(h) for h in hidden),
           f"head.hidden_sizes must be positive integers, got {hidden!r}")
  _require(_positive_int(config.head.num_modes),
           f"head.num_modes must be a positive integer, got {config.head.num_modes!r}")
  _require(0.0 < config.head.min_std < 1.0,
           f"head.min_std must be in (0, 1), got {config.head.min_std}")
  for field in ("hidden", "layers"):
    _require(_positive_int(config.rnn[field]),
             f"rnn.{field} must be a positive integer, got {config.rnn[field]!r}")
  for field in ("contact_weight", "alignment_weight"):
    _require(config.vtt[field] >= 0.0, f"vtt.{field} must be >= 0, got {config.vtt[field]}")
  _require(config.vtt.alignment_weight == 0.0 or config.history >= 2,
           f"vtt.alignment_weight > 0 needs history >= 2 (misaligned pairs shift the "
           f"tactile frames in time), got history={config.history}")


def check_batch(config: config_dict.ConfigDict, batch: Mapping[str, Any],
                modalities: Sequence[str] = ("depth", "tactile")) -> None:
  """Raise ValueError where the batch's keys or shapes (the layout in the module
  docstring) do not fit the config; `modalities` are the image keys the model reads."""
  for key in (*modalities, "proprio"):
    _require(key in batch, f"batch lacks {key!r}; it holds: {', '.join(sorted(batch))}")
  b, t = batch["proprio"].shape[:2]
  _require(batch["proprio"].shape == (b, t, config.proprio_dim),
           f"proprio must be [B, T, proprio_dim={config.proprio_dim}], "
           f"got {batch['proprio'].shape}")
  _require(t == config.history, f"batch has T = {t} steps, history is {config.history}")
  for key in modalities:
    shape = batch[key].shape
    _require(len(shape) == 5 and shape[:2] == (b, t),
             f"{key} must be [B={b}, T={t}, H, W, C], got {shape}")
  if "actions" in batch:
    _require(batch["actions"].shape == (b, t, config.action_dim),
             f"actions must be [B, T, action_dim={config.action_dim}], "
             f"got {batch['actions'].shape}")
  if "step_is_pad" in batch:
    _require(batch["step_is_pad"].shape == (b, t),
             f"step_is_pad must be [B, T] = {(b, t)}, got {batch['step_is_pad'].shape}")


@dataclasses.dataclass(frozen=True)
class ModelSizes:
  """The config's numbers as hashable module fields, shared by VTTB and its baselines."""
  action_dim: int
  dim: int
  heads: int
  layers: int
  cross_layers: int
  ffn_dim: int
  dropout: float
  activation: str
  patch_grid: tuple[int, int]
  backbone_width: int
  backbone_stage_sizes: tuple[int, ...]
  backbone_group_size: int
  head_hidden_sizes: tuple[int, ...]
  num_modes: int
  min_std: float
  rnn_hidden: int
  rnn_layers: int
  dtype: Any = jnp.float32


def model_sizes(config: config_dict.ConfigDict) -> ModelSizes:
  """ModelSizes of a (validated) config."""
  return ModelSizes(
      action_dim=config.action_dim, dim=config.dim, heads=config.heads,
      layers=config.layers, cross_layers=config.cross_layers, ffn_dim=config.ffn_dim,
      dropout=float(config.dropout), activation=config.activation,
      patch_grid=tuple(config.patch_grid), backbone_width=config.backbone.width,
      backbone_stage_sizes=tuple(config.backbone.stage_sizes),
      backbone_group_size=config.backbone.group_size,
      head_hidden_sizes=tuple(config.head.hidden_sizes), num_modes=config.head.num_modes,
      min_std=float(config.head.min_std), rnn_hidden=config.rnn.hidden,
      rnn_layers=config.rnn.layers, dtype=COMPUTE_DTYPES[config.compute_dtype])


def adaptive_pool_matrix(size: int, bins: int) -> np.ndarray:
  """[bins, size] averaging weights of PyTorch's adaptive pooling: bin i averages
  indices floor(i size / bins) .. ceil((i + 1) size / bins) - 1 (bins may exceed size)."""
  weights = np.zeros((bins, size), np.float32)
  for i in range(bins):
    start, stop = (i * size) // bins, -(-((i + 1) * size) // bins)
    weights[i, start:stop] = 1.0 / (stop - start)
  return weights


def adaptive_average_pool(x: jax.Array, grid: tuple[int, int]) -> jax.Array:
  """[N, h, w, C] -> [N, rows, cols, C], grid = (rows, cols)."""
  rows = jnp.asarray(adaptive_pool_matrix(x.shape[1], grid[0]), x.dtype)
  cols = jnp.asarray(adaptive_pool_matrix(x.shape[2], grid[1]), x.dtype)
  return jnp.einsum("rh,qw,nhwc->nrqc", rows, cols, x)


def backbone(sizes: ModelSizes, name: str) -> resnet.ResNet18:
  return resnet.ResNet18(sizes.backbone_width, sizes.backbone_stage_sizes,
                         sizes.backbone_group_size, dtype=sizes.dtype, name=name)


def head(sizes: ModelSizes) -> gmm.GMMHead:
  return gmm.GMMHead(sizes.action_dim, sizes.num_modes, sizes.head_hidden_sizes,
                     sizes.min_std, dtype=sizes.dtype, name="gmm_head")


def frames_of(images: jax.Array, fn) -> jax.Array:
  """fn applied to every frame of images [B, T, ...]: [B, T, ...fn's output]."""
  b, t = images.shape[:2]
  out = fn(images.reshape(b * t, *images.shape[2:]))
  return out.reshape(b, t, *out.shape[1:])


class PatchTokens(nn.Module):
  """[B, T, H, W, C] images -> [B, T, N, D] tokens, N = rows x cols: ResNet18 per frame,
  adaptive average pooling to patch_grid, a linear projection and a learned 1-D position
  per patch (seed 004, Section III-B.1)."""
  sizes: ModelSizes

  @nn.compact
  def __call__(self, images: jax.Array) -> jax.Array:
    s = self.sizes
    features = frames_of(images.astype(s.dtype),
                         lambda x: adaptive_average_pool(backbone(s, "backbone")(x),
                                                         s.patch_grid))
    b, t, rows, cols, c = features.shape
    tokens = nn.Dense(s.dim, dtype=s.dtype, name="proj")(
        features.reshape(b, t, rows * cols, c))
    pos = transformer.LearnedEmbedding(rows * cols, s.dim, stddev=0.02, name="patch_pos")()
    return tokens + pos.astype(s.dtype)


class StepTokens(nn.Module):
  """Token groups per step, each [B, T, n, D] with frame t's temporal sine position: the
  images of `modalities` (n = N), "proprio" (n = 1) and "aggregate" (n = 1) plus one more
  learned token per name in `extra_tokens` (BC-VTT's contact and alignment tokens)."""
  sizes: ModelSizes
  modalities: tuple[str, ...]
  extra_tokens: tuple[str, ...] = ()

  @nn.compact
  def __call__(self, batch: Mapping[str, jax.Array]) -> dict[str, jax.Array]:
    s = self.sizes
    b, t = batch["proprio"].shape[:2]
    groups = {m: PatchTokens(s, name=f"{m}_tokens")(batch[m]) for m in self.modalities}
    groups["proprio"] = nn.Dense(s.dim, dtype=s.dtype, name="proprio_proj")(
        batch["proprio"].astype(s.dtype))[:, :, None]
    for name in ("aggregate", *self.extra_tokens):
      token = transformer.LearnedEmbedding(1, s.dim, stddev=0.02, name=f"{name}_token")()
      groups[name] = jnp.broadcast_to(token.astype(s.dtype), (b, t, 1, s.dim))
    time = jnp.asarray(transformer.sine_embedding_1d(t, s.dim), s.dtype)[None, :, None]
    return {name: tokens + time for name, tokens in groups.items()}


def flatten_steps(groups: Sequence[jax.Array]) -> tuple[jax.Array, np.ndarray]:
  """Tokens [B, S, D] of groups [B, T, n_i, D] laid end to end, and frames [S]: the step
  each token belongs to."""
  tokens, frames = [], []
  for g in groups:
    b, t, n, d = g.shape
    tokens.append(g.reshape(b, t * n, d))
    frames.append(np.repeat(np.arange(t), n))
  return jnp.concatenate(tokens, axis=1), np.concatenate(frames)


def causal_mask(query_frames: np.ndarray, key_frames: np.ndarray) -> jax.Array:
  """[1, Q, K] True where the key's frame is later than the query's (blocked)."""
  return jnp.asarray(key_frames[None, :] > query_frames[:, None])[None]


def key_padding(step_is_pad: jax.Array | None, key_frames: np.ndarray) -> jax.Array | None:
  """[B, K] True for keys of padded frames, from step_is_pad [B, T]; None without it."""
  return None if step_is_pad is None else step_is_pad[:, key_frames]


def encoder(sizes: ModelSizes, layers: int, name: str) -> transformer.Encoder:
  """A standard pre-norm (ViT) encoder with a final LayerNorm."""
  return transformer.Encoder(layers, sizes.heads, sizes.ffn_dim, sizes.dropout, pre_norm=True,
                             final_norm=True, activation=sizes.activation, dtype=sizes.dtype,
                             name=name)


def self_attend(sizes: ModelSizes, layers: int, name: str, tokens: jax.Array,
                frames: np.ndarray, step_is_pad: jax.Array | None,
                deterministic: bool) -> jax.Array:
  """[B, S, D] tokens after a causal standard encoder (call inside a compact method)."""
  return encoder(sizes, layers, name)(tokens, None, key_padding(step_is_pad, frames),
                                      deterministic, causal_mask(frames, frames))


class VTTB(nn.Module):
  """(batch) -> (GMM with [B, T, ...] params, aux {}): the module docstring's model."""
  sizes: ModelSizes
  modalities: tuple[str, ...] = ("depth", "tactile")

  @nn.compact
  def __call__(self, batch: Mapping[str, jax.Array], deterministic: bool = True):
    s = self.sizes
    pad = batch.get("step_is_pad")
    t = batch["proprio"].shape[1]
    groups = StepTokens(s, self.modalities, name="step_tokens")(batch)
    if len(self.modalities) == 2:
      depth, depth_frames = flatten_steps([groups["depth"]])
      tactile, tactile_frames = flatten_steps([groups["tactile"]])
      cross = lambda name: transformer.CrossEncoder(
          s.cross_layers, s.heads, s.ffn_dim, s.dropout, activation=s.activation,
          dtype=s.dtype, name=name)
      # each stream's source is the other modality's input tokens (seed's Z_B^0)
      depth, tactile = (
          cross("depth_from_tactile")(depth, tactile, key_padding(pad, tactile_frames),
                                      causal_mask(depth_frames, tactile_frames),
                                      deterministic),
          cross("tactile_from_depth")(tactile, depth, key_padding(pad, depth_frames),
                                      causal_mask(tactile_frames, depth_frames),
                                      deterministic))
      streams = [(depth, depth_frames), (tactile, tactile_frames)]
    else:
      tokens, frames = flatten_steps([groups[self.modalities[0]]])
      streams = [(self_attend(s, s.cross_layers, "modality_encoder", tokens, frames, pad,
                              deterministic), frames)]
    rest, rest_frames = flatten_steps([groups["proprio"], groups["aggregate"]])
    tokens = jnp.concatenate([x for x, _ in streams] + [rest], axis=1)
    frames = np.concatenate([f for _, f in streams] + [rest_frames])
    out = self_attend(s, s.layers, "encoder", tokens, frames, pad, deterministic)
    return head(s)(out[:, -t:]), {}       # the last T tokens: aggregation, in step order
