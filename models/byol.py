"""BYOL (tactile images) and BYOL-A (log-mel audio), MimicTouch's encoders (seed 000,
appendix C), in Flax Linen, trained from scratch (no weights can be downloaded here).

Online network: encoder f (a ResNet) -> 2048-d representation y -> projector g -> z ->
predictor q. Target network: f and g with exponential-moving-average params. Loss: the
symmetrised 2 - 2 cos(q(z), sg(z')) between the two views.

Normalisation layers are GroupNorm rather than BatchNorm, so that params stay one plain
pytree (no mutable batch statistics) and compose with orbax, jit and vmap.

Shapes: B batch; images [B, H, W, C]; spectrograms [B, T, F] (frames x 64 mel).
"""

from typing import Sequence

import jax
import jax.numpy as jnp
from flax import linen as nn
from flax import struct
from ml_collections import config_dict


def default_config() -> config_dict.ConfigDict:
  return config_dict.create(
      stage_widths=(64, 128, 256, 512), blocks_per_stage=2, feature_dim=2048,
      projector_hidden=4096, projection_dim=256, ema_decay=0.99)


class ResidualBlock(nn.Module):
  width: int
  stride: int

  @nn.compact
  def __call__(self, x):
    y = nn.Conv(self.width, (3, 3), strides=self.stride, use_bias=False)(x)
    y = nn.relu(nn.GroupNorm(num_groups=min(32, self.width // 4))(y))
    y = nn.Conv(self.width, (3, 3), use_bias=False)(y)
    y = nn.GroupNorm(num_groups=min(32, self.width // 4))(y)
    if x.shape[-1] != self.width or self.stride != 1:
      x = nn.Conv(self.width, (1, 1), strides=self.stride, use_bias=False)(x)
    return nn.relu(x + y)


class ResNetEncoder(nn.Module):
  """[B, H, W, C] -> [B, feature_dim] representation y."""
  stage_widths: Sequence[int] = (64, 128, 256, 512)
  blocks_per_stage: int = 2
  feature_dim: int = 2048

  @nn.compact
  def __call__(self, x):
    x = nn.Conv(self.stage_widths[0], (3, 3), use_bias=False)(x)
    x = nn.relu(nn.GroupNorm(num_groups=min(32, self.stage_widths[0] // 4))(x))
    for s, width in enumerate(self.stage_widths):
      for b in range(self.blocks_per_stage):
        x = ResidualBlock(width, 2 if (b == 0 and s > 0) else 1)(x)
    # mean + max pooling over space (BYOL-A pools time and frequency this way)
    pooled = jnp.concatenate([jnp.mean(x, axis=(1, 2)), jnp.max(x, axis=(1, 2))], axis=-1)
    return nn.Dense(self.feature_dim)(pooled)


class MLP(nn.Module):
  hidden: int
  out: int

  @nn.compact
  def __call__(self, x):
    x = nn.relu(nn.LayerNorm()(nn.Dense(self.hidden)(x)))
    return nn.Dense(self.out)(x)


class BYOLNetwork(nn.Module):
  """Encoder + projector (+ predictor): returns (y [B, 2048], z [B, P], q(z) [B, P])."""
  stage_widths: Sequence[int] = (64, 128, 256, 512)
  blocks_per_stage: int = 2
  feature_dim: int = 2048
  projector_hidden: int = 4096
  projection_dim: int = 256

  def setup(self):
    self.encoder = ResNetEncoder(self.stage_widths, self.blocks_per_stage, self.feature_dim)
    self.projector = MLP(self.projector_hidden, self.projection_dim)
    self.predictor = MLP(self.projector_hidden, self.projection_dim)

  def __call__(self, x):
    y = self.encoder(x)
    z = self.projector(y)
    return y, z, self.predictor(z)

  def represent(self, x):
    return self.encoder(x)


def from_config(cfg) -> BYOLNetwork:
  return BYOLNetwork(tuple(cfg.stage_widths), cfg.blocks_per_stage, cfg.feature_dim,
                     cfg.projector_hidden, cfg.projection_dim)


def _normalize(x, eps=1e-8):
  return x / jnp.sqrt(jnp.sum(x * x, axis=-1, keepdims=True) + eps)


def regression_loss(prediction: jax.Array, target: jax.Array) -> jax.Array:
  """[B] BYOL's 2 - 2 cos(prediction, target); the target gets no gradient."""
  target = jax.lax.stop_gradient(target)
  return 2.0 - 2.0 * jnp.sum(_normalize(prediction) * _normalize(target), axis=-1)


def byol_loss(model: BYOLNetwork, online, target, view1, view2) -> jax.Array:
  """[] symmetrised BYOL loss of two augmented views [B, ...]."""
  _, _, p1 = model.apply(online, view1)
  _, _, p2 = model.apply(online, view2)
  _, z1, _ = model.apply(target, view1)
  _, z2, _ = model.apply(target, view2)
  return jnp.mean(regression_loss(p1, z2) + regression_loss(p2, z1))


def ema_update(target, online, decay: float):
  """Target params <- decay * target + (1 - decay) * online."""
  return jax.tree.map(lambda t, o: decay * t + (1.0 - decay) * o, target, online)


# -- augmentations ---------------------------------------------------------------------

def gaussian_blur(rng: jax.Array, image: jax.Array, max_sigma: float = 1.0) -> jax.Array:
  """[H, W, C] blurred by a separable Gaussian of sigma ~ U(0.1, max_sigma) pixels."""
  sigma = jax.random.uniform(rng, (), minval=0.1, maxval=max_sigma)
  taps = jnp.arange(-3, 4, dtype=jnp.float32)
  kernel = jnp.exp(-0.5 * (taps / sigma) ** 2)
  kernel = kernel / jnp.sum(kernel)
  pad = jnp.pad(image, ((3, 3), (3, 3), (0, 0)), mode="edge")
  rows = sum(kernel[i] * pad[i:i + image.shape[0], :, :] for i in range(7))
  return sum(kernel[i] * rows[:, i:i + image.shape[1], :] for i in range(7))


def centre_resized_crop(rng: jax.Array, image: jax.Array, min_scale: float = 0.8) -> jax.Array:
  """[H, W, C]: a centred crop of side share ~ U(min_scale, 1), resized back to H x W."""
  h, w, c = image.shape
  share = jax.random.uniform(rng, (), minval=min_scale, maxval=1.0)
  # sample the crop by scaling the coordinates about the centre (a smooth, jittable crop)
  ys = (jnp.arange(h) - (h - 1) / 2) * share + (h - 1) / 2
  xs = (jnp.arange(w) - (w - 1) / 2) * share + (w - 1) / 2
  grid = jnp.stack(jnp.meshgrid(ys, xs, indexing="ij"))
  return jnp.stack([jax.scipy.ndimage.map_coordinates(image[..., k], list(grid), order=1)
                    for k in range(c)], axis=-1)


def tactile_views(rng: jax.Array, images: jax.Array) -> tuple[jax.Array, jax.Array]:
  """Two views [B, H, W, C] of tactile images: Gaussian blur and a small centre crop only."""
  def view(key, image):
    k_blur, k_crop = jax.random.split(key)
    return gaussian_blur(k_blur, centre_resized_crop(k_crop, image))
  k1, k2 = jax.random.split(rng)
  b = images.shape[0]
  return (jax.vmap(view)(jax.random.split(k1, b), images),
          jax.vmap(view)(jax.random.split(k2, b), images))


def log_mixup_exp(rng: jax.Array, x: jax.Array, others: jax.Array,
                  max_ratio: float = 0.4) -> jax.Array:
  """BYOL-A's mixup in the linear domain: log((1 - l) exp(x) + l exp(other)), l ~ U(0, 0.4);
  `others` [B, T, F] are the partners (another batch sample)."""
  lam = jax.random.uniform(rng, (x.shape[0], 1, 1), maxval=max_ratio)
  return jnp.log((1.0 - lam) * jnp.exp(x) + lam * jnp.exp(others))


def random_resize_crop(rng: jax.Array, spec: jax.Array, scale=(0.6, 1.5)) -> jax.Array:
  """[T, F] BYOL-A random resize crop: a crop of random size (time and frequency scaled
  independently by U(scale)) at a random place, resized back to T x F."""
  t, f = spec.shape
  k = jax.random.split(rng, 4)
  st = jax.random.uniform(k[0], (), minval=scale[0], maxval=scale[1])
  sf = jax.random.uniform(k[1], (), minval=scale[0], maxval=min(scale[1], 1.0))
  ct = jax.random.uniform(k[2], (), minval=0.0, maxval=t - 1.0)
  cf = jax.random.uniform(k[3], (), minval=0.0, maxval=f - 1.0)
  ts = ct + (jnp.arange(t) - (t - 1) / 2) * st
  fs = cf + (jnp.arange(f) - (f - 1) / 2) * sf
  grid = jnp.meshgrid(ts, fs, indexing="ij")
  return jax.scipy.ndimage.map_coordinates(spec, list(grid), order=1, mode="nearest")


@struct.dataclass
class AudioStats:
  mean: jax.Array   # [] dataset mean of log-mel (pre-normalisation)
  std: jax.Array    # []


def audio_views(rng: jax.Array, specs: jax.Array, stats: AudioStats) -> tuple[jax.Array, jax.Array]:
  """Two BYOL-A views [B, T, F, 1]: pre-normalise, log-mixup-exp, random resize crop,
  then normalise each view again."""
  x = (specs - stats.mean) / stats.std
  k1, k2, k3, k4, k5 = jax.random.split(rng, 5)
  partners = jnp.roll(x, 1, axis=0)

  def view(k_mix, k_crop):
    v = log_mixup_exp(k_mix, x, partners)
    v = jax.vmap(random_resize_crop)(jax.random.split(k_crop, x.shape[0]), v)
    v = ((v - jnp.mean(v, axis=(1, 2), keepdims=True))
         / (jnp.std(v, axis=(1, 2), keepdims=True) + 1e-6))
    return v[..., None]

  return view(k1, k2), view(k3, k4)
