"""mjx_tactile/datasets/augmentation.py against NumPy: the every-fifth-frame subsets,
shifts as slices of the edge-padded image, flips and rotations as np.flip and np.rot90,
one draw per sequence applied to all its frames, independent draws across the batch, and
config errors that name the key."""

import jax
import numpy as np
import pytest

from mjx_tactile.datasets import augmentation as aug

B, T, H, W, C = 6, 4, 5, 7, 2


def key(seed):
  return jax.random.key(seed, impl="unsafe_rbg")


@pytest.fixture(scope="module")
def images():
  return np.random.default_rng(0).random((B, T, H, W, C), dtype=np.float32)


@pytest.mark.parametrize("num_steps", [1, 4, 5, 23])
def test_frame_subsets_cover_every_frame_once(num_steps):
  subsets = aug.frame_subsets(num_steps)
  assert len(subsets) == min(5, num_steps)
  np.testing.assert_array_equal(np.sort(np.concatenate(subsets)), np.arange(num_steps))
  for o, subset in enumerate(subsets):
    np.testing.assert_array_equal(subset, np.arange(o, num_steps, 5))


def test_shift_is_a_slice_of_the_edge_padded_image(images):
  pad = 2
  padded = np.pad(images[0], [(0, 0), (pad, pad), (pad, pad), (0, 0)], mode="edge")
  shift = jax.jit(aug.shift, static_argnums=2)
  for dy, dx in [(0, 0), (pad, pad), (4, 1), (3, 4)]:
    got = shift(images[0], np.array([dy, dx]), pad)
    np.testing.assert_array_equal(got, padded[:, dy:dy + H, dx:dx + W])
  np.testing.assert_array_equal(shift(images[0], np.array([pad, pad]), pad), images[0])


def test_flips_and_rotations_match_numpy(images):
  x = images[0]
  np.testing.assert_array_equal(aug.flip(x, "horizontal", True), np.flip(x, axis=2))
  np.testing.assert_array_equal(aug.flip(x, "vertical", True), np.flip(x, axis=1))
  np.testing.assert_array_equal(aug.flip(x, "vertical", False), x)
  square = x[:, :, :H]
  for k in range(4):
    np.testing.assert_array_equal(aug.rotate(square, k), np.rot90(square, k, axes=(1, 2)))
  np.testing.assert_array_equal(aug.rotate(x, 2), np.rot90(x, 2, axes=(1, 2)))
  np.testing.assert_array_equal(aug.rotate(x, 0), x)


def candidates(sequence, pad):
  """Every image the transforms can make of one sequence [T, H, W, C], one per transform."""
  padded = np.pad(sequence, [(0, 0), (pad, pad), (pad, pad), (0, 0)], mode="edge")
  shifted = [padded[:, dy:dy + H, dx:dx + W] for dy in range(2 * pad + 1)
             for dx in range(2 * pad + 1)]
  out = []
  for s in shifted:
    for h in (s, np.flip(s, 2)):
      for v in (h, np.flip(h, 1)):
        out += [v, np.rot90(v, 2, axes=(1, 2))]
  return out


def test_one_draw_per_sequence_for_all_its_frames_and_independent_across_the_batch(images):
  """Frames of a sequence that start equal stay equal; each augmented sequence is one of
  the candidate transforms of its own frames; the sequences do not all draw alike."""
  config = aug.default_config()
  config.shift_pad = 1
  config.hflip_prob = config.vflip_prob = config.rotate_prob = 0.5
  aug.validate_config(config)
  repeated = np.repeat(images[:, :1], T, axis=1)            # every frame the same
  run = jax.jit(lambda k, x: aug.augment_sequence(k, x, config))
  out = np.asarray(run(key(3), repeated))
  for b in range(B):
    for t in range(1, T):
      np.testing.assert_array_equal(out[b, t], out[b, 0])
  mixed = np.asarray(run(key(3), images))
  for b in range(B):
    assert any(np.array_equal(mixed[b], c) for c in candidates(images[b], 1))
  # the draws of sequence b depend on b: the same image in every sequence comes out apart
  same = np.asarray(run(key(4), np.repeat(images[:1], B, axis=0)))
  assert len({same[b].tobytes() for b in range(B)}) > 1


def test_shift_draws_differ_across_the_batch_and_probability_zero_is_identity(images):
  shifted = np.asarray(jax.jit(lambda k, x: aug.random_shift(k, x, 3))(
      key(5), np.repeat(images[:1], B, axis=0)))
  assert len({shifted[b].tobytes() for b in range(B)}) > 1
  config = aug.default_config()
  config.shift_prob = config.hflip_prob = config.vflip_prob = config.rotate_prob = 0.0
  np.testing.assert_array_equal(aug.augment_sequence(key(6), images, config), images)


def test_square_images_take_quarter_turns(images):
  square = np.ascontiguousarray(images[:, :, :, :H])
  out = np.asarray(aug.random_rotate(key(7), square, 1.0))
  for b in range(B):
    turns = [k for k in (1, 2, 3) if np.array_equal(out[b], np.rot90(square[b], k, (1, 2)))]
    assert len(turns) == 1


@pytest.mark.parametrize("field, value, message", [
    ("shift_pad", -1, "shift_pad must be an integer >= 0"),
    ("hflip_prob", 1.5, r"hflip_prob must be in \[0, 1\], got 1.5"),
    ("rotate_prob", -0.1, "rotate_prob must be in"),
])
def test_bad_configs_are_refused_by_name(field, value, message):
  config = aug.default_config()
  config[field] = value
  with pytest.raises(ValueError, match=message):
    aug.validate_config(config)


def test_unknown_config_keys_and_strides_are_refused():
  config = aug.default_config()
  config.crop = 3
  with pytest.raises(ValueError, match="unknown config key 'crop'"):
    aug.validate_config(config)
  with pytest.raises(ValueError, match="stride must be >= 1"):
    aug.frame_subsets(10, 0)
