"""Seed 004's baselines (Section IV-D), with VTTB's inputs, GMM-MLP head and loss
(models/vttb.py), so that a job swaps them by name (models/vttb_registry.py). All read
both modalities, as the seed trains them ("We train all the baselines with both visual
and tactile image inputs"), and each returns (GMM with [B, T, ...] params, aux dict).

- BC (Pomerleau 1989; robomimic's BC): each step from its own frame only. Per-modality
  ResNet18 features, global-average-pooled, concatenated with proprio, then the head's MLP.
- BC-RNN (robomimic's BC-RNN): the same per-step features through a 2-layer LSTM
  (seed: "a 2-layer LSTM here"; width rnn.hidden, robomimic's 400) over the history, the
  head on every step's output. Padded frames leave the LSTM state unchanged.
- BC-ViT (Dosovitskiy et al. 2021): one standard causal pre-norm encoder (`layers`) over
  both modalities' patch tokens, proprio and aggregation tokens of every step; VTTB without
  the cross-attention encoders. Its patch tokens are VTTB's (ResNet18 features in a 5 x 6
  grid) rather than ViT's linear pixel patches, so the comparison isolates the fusion.
- BC-VTT (Chen et al. 2022, "Visuo-Tactile Transformers for Multimodal Representation
  Learning"): BC-ViT plus a learned contact token and alignment token per step. The
  contact token's output predicts whether the tool touches (binary cross-entropy on the
  batch's "contact" [B, T], where the batch has it); the alignment token's predicts whether
  the tactile frames belong to the depth frames they are shown with: the loss adds a
  second pass with the tactile history rolled by T // 2 steps as the misaligned class.
  Simplified from VTT: no attention compression (its token pooling), no pixel patches (the
  ResNet tokens as above), no pose-prediction objective, and negatives only from a shift
  in time; the head reads the aggregation token, which attends the two.

Shapes: B batch, T history, F features, D width, K modes, A action dim.
"""

from typing import Mapping

import jax
import jax.numpy as jnp
from flax import linen as nn

from models import vttb

BOTH = ("depth", "tactile")


class GlobalFeatures(nn.Module):
  """[B, T, H, W, C] images -> [B, T, F]: ResNet18 per frame, global average pool."""
  sizes: vttb.ModelSizes

  @nn.compact
  def __call__(self, images: jax.Array) -> jax.Array:
    net = vttb.backbone(self.sizes, "backbone")
    return vttb.frames_of(images.astype(self.sizes.dtype),
                          lambda x: jnp.mean(net(x), axis=(1, 2)))


def step_features(sizes: vttb.ModelSizes, batch: Mapping[str, jax.Array]) -> jax.Array:
  """[B, T, F] per-step features: both modalities' pooled ResNet18 features and proprio
  (call inside a compact method)."""
  features = [GlobalFeatures(sizes, name=f"{m}_features")(batch[m]) for m in BOTH]
  return jnp.concatenate(features + [batch["proprio"].astype(sizes.dtype)], axis=-1)


class BC(nn.Module):
  """(batch) -> (GMM, {}): the head on each step's own features."""
  sizes: vttb.ModelSizes

  @nn.compact
  def __call__(self, batch: Mapping[str, jax.Array], deterministic: bool = True):
    del deterministic   # no dropout
    return vttb.head(self.sizes)(step_features(self.sizes, batch)), {}


class MaskedLSTMStep(nn.Module):
  """One LSTM step that keeps its state on padded steps: ((c, h) [B, D] each, (x [B, F],
  is_pad [B])) -> ((c, h), h)."""
  hidden: int
  dtype: jnp.dtype = jnp.float32

  @nn.compact
  def __call__(self, carry, inputs):
    x, is_pad = inputs
    new, _ = nn.OptimizedLSTMCell(self.hidden, dtype=self.dtype, name="cell")(carry, x)
    carry = jax.tree.map(lambda n, o: jnp.where(is_pad[:, None], o, n), new, carry)
    return carry, carry[1]


class BCRNN(nn.Module):
  """(batch) -> (GMM, {}): rnn_layers stacked LSTMs over the per-step features."""
  sizes: vttb.ModelSizes

  @nn.compact
  def __call__(self, batch: Mapping[str, jax.Array], deterministic: bool = True):
    del deterministic   # no dropout
    s = self.sizes
    x = step_features(s, batch)
    b, t = x.shape[:2]
    is_pad = batch.get("step_is_pad")
    is_pad = jnp.zeros((b, t), bool) if is_pad is None else is_pad
    lstm = nn.scan(MaskedLSTMStep, variable_broadcast="params", split_rngs={"params": False},
                   in_axes=1, out_axes=1)
    for i in range(s.rnn_layers):
      zeros = jnp.zeros((b, s.rnn_hidden), s.dtype)
      _, x = lstm(s.rnn_hidden, s.dtype, name=f"lstm{i}")((zeros, zeros), (x, is_pad))
    return vttb.head(s)(x), {}


class BCViT(nn.Module):
  """(batch) -> (GMM, {}): one causal encoder over every token of every step."""
  sizes: vttb.ModelSizes

  @nn.compact
  def __call__(self, batch: Mapping[str, jax.Array], deterministic: bool = True):
    s = self.sizes
    t = batch["proprio"].shape[1]
    groups = vttb.StepTokens(s, BOTH, name="step_tokens")(batch)
    tokens, frames = vttb.flatten_steps([groups[g] for g in (*BOTH, "proprio", "aggregate")])
    out = vttb.self_attend(s, s.layers, "encoder", tokens, frames, batch.get("step_is_pad"),
                           deterministic)
    return vttb.head(s)(out[:, -t:]), {}      # the last T tokens: aggregation, in step order


class BCVTT(nn.Module):
  """(batch) -> (GMM, aux): BC-ViT with contact and alignment tokens; aux holds their
  logits "contact_logit" and "alignment_logit", each [B, T] in fp32."""
  sizes: vttb.ModelSizes

  @nn.compact
  def __call__(self, batch: Mapping[str, jax.Array], deterministic: bool = True):
    s = self.sizes
    t = batch["proprio"].shape[1]
    groups = vttb.StepTokens(s, BOTH, extra_tokens=("contact", "alignment"),
                             name="step_tokens")(batch)
    order = (*BOTH, "proprio", "contact", "alignment", "aggregate")
    tokens, frames = vttb.flatten_steps([groups[g] for g in order])
    out = vttb.self_attend(s, s.layers, "encoder", tokens, frames, batch.get("step_is_pad"),
                           deterministic)
    logit = lambda name, x: nn.Dense(1, dtype=s.dtype, name=name)(x)[..., 0].astype(
        jnp.float32)
    aux = {"contact_logit": logit("contact_head", out[:, -3 * t:-2 * t]),
           "alignment_logit": logit("alignment_head", out[:, -2 * t:-t])}
    return vttb.head(s)(out[:, -t:]), aux

