"""Appendix-H evaluation noise: ranges and statistics against the seed's definitions."""

import jax
import jax.numpy as jnp
import numpy as np

from mjx_tactile.eval_noise import EvalNoise, add_eval_noise


def test_noise_statistics_match_appendix_h():
  n = 20000
  obs = {"ee_pose": jnp.zeros((n, 7)).at[:, 3].set(1.0),
         "tactile_image": jnp.full((n, 4), 128, jnp.uint8),
         "audio": jnp.full((n, 3), 0.5), "ft": jnp.ones((n, 6))}
  out = add_eval_noise(obs, jax.random.PRNGKey(0))
  pos = np.asarray(out["ee_pose"][:, :3])
  assert np.abs(pos).max() <= 0.03 + 1e-7
  np.testing.assert_allclose(pos.std(0), 0.03 / np.sqrt(3), rtol=0.03)   # uniform [-a, a]
  np.testing.assert_array_equal(out["ee_pose"][:, 3:], obs["ee_pose"][:, 3:])
  image = np.asarray(out["tactile_image"])
  assert image.dtype == np.uint8 and image.min() == 0 and image.max() == 255   # clipped
  inside = (image > 0) & (image < 255)
  assert abs(image[inside].astype(float).mean() - 128) < 5
  audio = np.asarray(out["audio"])
  np.testing.assert_allclose(audio.std(), 0.4, rtol=0.03)
  np.testing.assert_allclose(audio.mean(), 0.5, atol=0.01)
  np.testing.assert_array_equal(out["ft"], obs["ft"])
  quiet = add_eval_noise({"audio": jnp.zeros(3)}, jax.random.PRNGKey(1), EvalNoise(audio_sigma=0.0))
  np.testing.assert_array_equal(quiet["audio"], 0.0)
  assert set(quiet) == {"audio"}
