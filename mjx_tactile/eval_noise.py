"""Observation noise for evaluation, as MimicTouch emulates a physical robot (seed 000,
appendix H): position noise uniform in [-3 cm, +3 cm] per axis on the robot state,
N(0, 100) on tactile images (pixels 0-255, clipped back) and N(0, 0.4) on audio scaled to
[0, 1]."""

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class EvalNoise:
  position: float = 0.03      # m, half-width of the uniform position noise per axis
  image_sigma: float = 100.0  # on 0-255 pixel values
  audio_sigma: float = 0.4    # on audio in [0, 1]


def add_eval_noise(obs: dict, rng: jax.Array, noise: EvalNoise = EvalNoise(),
                   pose_keys=("ee_pose", "gripper_pose"), image_key="tactile_image",
                   audio_key="audio") -> dict:
  """A copy of `obs` with appendix-H noise on whichever of the keys are present.

  Poses [..., 7]: only the position (first 3) is perturbed. Images are uint8 [..., H, W]
  and stay uint8. Keys that are absent are skipped; other keys pass through untouched.
  """
  out = dict(obs)
  keys = jax.random.split(rng, len(pose_keys) + 2)
  for key, k in zip(pose_keys, keys):
    if key in obs:
      pose = obs[key]
      shift = jax.random.uniform(k, pose.shape[:-1] + (3,), minval=-noise.position,
                                 maxval=noise.position)
      out[key] = pose.at[..., :3].add(shift)
  if image_key in obs:
    image = obs[image_key].astype(jnp.float32)
    noisy = image + noise.image_sigma * jax.random.normal(keys[-2], image.shape)
    out[image_key] = jnp.round(jnp.clip(noisy, 0.0, 255.0)).astype(jnp.uint8)
  if audio_key in obs:
    audio = obs[audio_key]
    out[audio_key] = audio + noise.audio_sigma * jax.random.normal(keys[-1], audio.shape)
  return out
