"""Seed 004's data augmentation (Section III-C.3), on arrays:
- `frame_subsets`: five subsets of each demonstration, one frame in every five
  consecutive frames ("to encourage larger robot movement per time step");
- image transforms of a history of frames: random shifts (robomimic's pixel shifting, seed
  ref. [38]: pad by `pad` pixels replicating the edge, crop back at a random offset), flips
  and rotations ("We also flip and rotate the image").

Every transform draws once per sequence (the batch's first axis) and applies the same
transform to all its frames, so the history's motion stays coherent; sequences draw
independently. Rotations turn by multiples of 90 degrees where the image is square and
by 180 degrees otherwise (a quarter turn would change H x W; 180 degrees keeps the image
whole with no resampling, where a small-angle rotation would invent corner pixels).

The transforms change the images only, as the seed's do: the actions are not mirrored
with a flip, so a flip asks the policy to act alike on mirrored scenes. Seed 004 gives no
probabilities; ours (default_config) keep flips and rotations rare for that reason. Depth
and tactile images are different cameras: pass them the same key for the same draws.

Shapes: B sequences, T frames (any number of middle axes share a draw), H x W x C image.
"""

import jax
import jax.numpy as jnp
import numpy as np
from ml_collections import config_dict

from core import dotted


def default_config() -> config_dict.ConfigDict:
  """Ours: the seed names the transforms but gives no magnitudes or probabilities."""
  return config_dict.create(
      shift_pad=4,        # pixels (DrQ's and robomimic's crop scale); 0 turns shifts off
      shift_prob=1.0,     # robomimic crops every sample
      hflip_prob=0.1,
      vflip_prob=0.1,
      rotate_prob=0.1,
  )


def validate_config(config: config_dict.ConfigDict) -> None:
  """Raise ValueError naming the first bad key, with its valid range."""
  dotted.check_known(dotted.flatten(config), default_config())
  pad = config.shift_pad
  if not (isinstance(pad, int) and not isinstance(pad, bool) and pad >= 0):
    raise ValueError(f"shift_pad must be an integer >= 0 (pixels), got {pad!r}")
  for field in ("shift_prob", "hflip_prob", "vflip_prob", "rotate_prob"):
    if not 0.0 <= config[field] <= 1.0:
      raise ValueError(f"{field} must be in [0, 1], got {config[field]}")


def frame_subsets(num_steps: int, stride: int = 5) -> list[np.ndarray]:
  """Frame indices of the subsets o, o + stride, o + 2 stride, ... for offsets o = 0 ..
  stride - 1 (seed 004: five subsets, stride 5); empty subsets (num_steps < stride) are
  left out, so together they hold every frame exactly once."""
  if stride < 1:
    raise ValueError(f"stride must be >= 1, got {stride}")
  return [np.arange(o, num_steps, stride) for o in range(min(stride, num_steps))]


def shift(images: jax.Array, offset: jax.Array, pad: int) -> jax.Array:
  """[..., H, W, C] images padded by `pad` pixels (edge replication) and cropped back to
  H x W at offset (row, column) [2] int, each in [0, 2 pad]; offset (pad, pad) is the
  identity."""
  h, w = images.shape[-3:-1]
  widths = [(0, 0)] * (images.ndim - 3) + [(pad, pad), (pad, pad), (0, 0)]
  padded = jnp.pad(images, widths, mode="edge")
  start = [0] * (images.ndim - 3) + [offset[0], offset[1], 0]
  return jax.lax.dynamic_slice(padded, start, images.shape[:-3] + (h, w, images.shape[-1]))


def flip(images: jax.Array, axis: str, do: jax.Array) -> jax.Array:
  """[..., H, W, C] mirrored left-right (axis "horizontal") or upside down ("vertical")
  where do [] is True."""
  flipped = jnp.flip(images, axis=-2 if axis == "horizontal" else -3)
  return jnp.where(do, flipped, images)


def rotate(images: jax.Array, quarter_turns: jax.Array) -> jax.Array:
  """[..., H, W, C] turned by quarter_turns [] int in 0..3 quarter turns in the image
  plane, in np.rot90's sense over axes (H, W). A non-square image keeps its shape only
  under even turns: it turns by 180 degrees where quarter_turns is 2 and stays as it is
  otherwise."""
  if images.shape[-3] == images.shape[-2]:
    turns = [lambda x, k=k: jnp.rot90(x, k, axes=(-3, -2)) for k in range(4)]
    return jax.lax.switch(quarter_turns, turns, images)
  return jnp.where(quarter_turns == 2, jnp.rot90(images, 2, axes=(-3, -2)), images)


def random_shift(key: jax.Array, images: jax.Array, pad: int, prob: float = 1.0) -> jax.Array:
  """[B, ..., H, W, C] with one random shift per sequence (each offset uniform in
  [0, 2 pad]), applied with probability prob."""
  b = images.shape[0]
  k_offset, k_apply = jax.random.split(key)
  offsets = jax.random.randint(k_offset, (b, 2), 0, 2 * pad + 1)
  offsets = jnp.where(jax.random.bernoulli(k_apply, prob, (b, 1)), offsets, pad)
  return jax.vmap(lambda x, o: shift(x, o, pad))(images, offsets)


def random_flip(key: jax.Array, images: jax.Array, axis: str, prob: float) -> jax.Array:
  """[B, ..., H, W, C] with each sequence flipped along axis with probability prob."""
  do = jax.random.bernoulli(key, prob, images.shape[:1])
  return jax.vmap(lambda x, d: flip(x, axis, d))(images, do)


def random_rotate(key: jax.Array, images: jax.Array, prob: float) -> jax.Array:
  """[B, ..., H, W, C] with each sequence rotated with probability prob: by 90, 180 or
  270 degrees (uniform) if the image is square, else by 180 degrees."""
  b = images.shape[0]
  k_turns, k_apply = jax.random.split(key)
  if images.shape[-3] == images.shape[-2]:
    turns = jax.random.randint(k_turns, (b,), 1, 4)
  else:
    turns = jnp.full((b,), 2)
  turns = jnp.where(jax.random.bernoulli(k_apply, prob, (b,)), turns, 0)
  return jax.vmap(rotate)(images, turns)


def augment_sequence(key: jax.Array, images: jax.Array,
                     config: config_dict.ConfigDict) -> jax.Array:
  """[B, T, H, W, C] images after a random shift, horizontal and vertical flips and a
  rotation, each drawn once per sequence with the config's probabilities (validate the
  config first)."""
  k_shift, k_hflip, k_vflip, k_rotate = jax.random.split(key, 4)
  if config.shift_pad > 0:
    images = random_shift(k_shift, images, config.shift_pad, config.shift_prob)
  images = random_flip(k_hflip, images, "horizontal", config.hflip_prob)
  images = random_flip(k_vflip, images, "vertical", config.vflip_prob)
  return random_rotate(k_rotate, images, config.rotate_prob)
