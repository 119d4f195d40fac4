"""BYOL / BYOL-A: loss and EMA formulas, augmentations, shapes, learning on a tiny set."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from models import byol

TINY = dict(stage_widths=(8, 16), blocks_per_stage=1, feature_dim=32, projector_hidden=32,
            projection_dim=16)


def test_regression_loss_hand_computed():
  a = jnp.array([[1.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
  b = jnp.array([[3.0, 0.0], [0.0, 1.0], [-1.0, 0.0]])
  np.testing.assert_allclose(byol.regression_loss(a, b), [0.0, 2.0, 4.0], atol=1e-6)
  g = jax.grad(lambda t: jnp.sum(byol.regression_loss(a, t)))(b)
  np.testing.assert_array_equal(g, 0.0)   # no gradient into the target


def test_ema_update_formula():
  out = byol.ema_update({"w": jnp.array(1.0)}, {"w": jnp.array(3.0)}, 0.99)
  np.testing.assert_allclose(out["w"], 0.99 * 1.0 + 0.01 * 3.0)


def test_blur_preserves_constants_and_spreads_an_impulse():
  rng = jax.random.PRNGKey(0)
  flat = jnp.full((10, 12, 1), 7.0)
  np.testing.assert_allclose(byol.gaussian_blur(rng, flat), 7.0, rtol=1e-6)
  impulse = jnp.zeros((11, 11, 1)).at[5, 5, 0].set(1.0)
  out = np.asarray(byol.gaussian_blur(rng, impulse))[..., 0]
  np.testing.assert_allclose(out.sum(), 1.0, rtol=1e-5)
  np.testing.assert_allclose(out, out.T, atol=1e-7)
  np.testing.assert_allclose(out, out[::-1, ::-1], atol=1e-7)
  assert out[5, 5] == out.max() < 1.0


def test_centre_crop_is_identity_at_scale_one_and_zooms_otherwise():
  image = jnp.arange(24 * 32, dtype=jnp.float32).reshape(24, 32, 1)
  same = byol.centre_resized_crop(jax.random.PRNGKey(1), image, min_scale=1.0)
  np.testing.assert_allclose(same, image, atol=1e-3)
  zoom = np.asarray(byol.centre_resized_crop(jax.random.PRNGKey(1), image, min_scale=0.8))
  # a zoom keeps the centre and pulls the border pixels inward
  assert zoom[0, 0, 0] > image[0, 0, 0] and zoom[-1, -1, 0] < image[-1, -1, 0]


def test_log_mixup_exp_formula():
  rng = jax.random.PRNGKey(2)
  x, other = jnp.full((3, 4, 5), 1.0), jnp.full((3, 4, 5), 2.0)
  lam = np.asarray(jax.random.uniform(rng, (3, 1, 1), maxval=0.4))
  out = np.asarray(byol.log_mixup_exp(rng, x, other))
  np.testing.assert_allclose(out, np.log((1 - lam) * np.e + lam * np.e ** 2) * np.ones((3, 4, 5)),
                             rtol=1e-6)
  assert lam.max() < 0.4


@pytest.mark.slow
def test_views_shapes():
  images = jax.random.uniform(jax.random.PRNGKey(3), (4, 24, 32, 1))
  v1, v2 = byol.tactile_views(jax.random.PRNGKey(4), images)
  chex.assert_shape([v1, v2], (4, 24, 32, 1))
  assert not np.allclose(v1, v2)
  specs = jax.random.normal(jax.random.PRNGKey(5), (4, 44, 64))
  a1, a2 = byol.audio_views(jax.random.PRNGKey(6), specs,
                            byol.AudioStats(jnp.array(0.0), jnp.array(1.0)))
  chex.assert_shape([a1, a2], (4, 44, 64, 1))
  np.testing.assert_allclose(np.asarray(a1).mean(axis=(1, 2, 3)), 0.0, atol=1e-4)


@pytest.mark.slow
def test_default_encoder_gives_2048_features():
  model = byol.from_config(byol.default_config())
  x = jnp.zeros((1, 24, 32, 1))
  params = model.init(jax.random.PRNGKey(0), x)
  y = model.apply(params, x, method=byol.BYOLNetwork.represent)
  chex.assert_shape(y, (1, 2048))


@pytest.mark.slow
def test_byol_loss_decreases_on_a_tiny_set():
  model = byol.BYOLNetwork(**TINY)
  images = jax.random.uniform(jax.random.PRNGKey(7), (8, 12, 16, 1))
  online = model.init(jax.random.PRNGKey(8), images)
  target = online
  opt = optax.adam(1e-3)
  state = opt.init(online)

  @jax.jit
  def step(online, target, state, rng):
    v1, v2 = byol.tactile_views(rng, images)
    loss, grads = jax.value_and_grad(lambda p: byol.byol_loss(model, p, target, v1, v2))(online)
    updates, state = opt.update(grads, state)
    online = optax.apply_updates(online, updates)
    return online, byol.ema_update(target, online, 0.9), state, loss

  losses = []
  for i in range(60):
    online, target, state, loss = step(online, target, state, jax.random.PRNGKey(100 + i))
    losses.append(float(loss))
  assert np.mean(losses[-10:]) < 0.5 * np.mean(losses[:10])


def _image_dataset(path, episodes=3, t=10):
  from mjx_tactile.datasets import episodes as ep
  rng = np.random.default_rng(0)
  for e in range(episodes):
    ep.write_episode(str(path / f"episode_{e:05d}.hdf5"), {
        "observations/qpos": rng.normal(size=(t, 3)),
        "observations/ee_pose": rng.normal(size=(t, 7)),
        "observations/gripper_pose": rng.normal(size=(t, 7)),
        "observations/ft": rng.normal(size=(t, 6)),
        "observations/tactile": {"left": rng.normal(size=(t, 12, 4))},
        "observations/tactile_image": {"left": rng.integers(0, 255, (t, 12, 16), dtype=np.uint8)},
        "action": rng.normal(size=(t, 6)), "phase": np.zeros(t, np.int32)},
        {"scene": "PegInsertion", "config": {}, "embodiment": "robot", "seed": 0,
         "success": True, "fps": 20.0})
  from mjx_tactile.datasets import manifest
  manifest.write_manifest(str(path))


@pytest.mark.slow
def test_byol_job_resumes_exactly_and_names_missing_audio(tmp_path):
  import pytest

  from configs import byol_audio, byol_tactile
  from train import byol as job
  _image_dataset(tmp_path / "data")
  def cfg(workdir, epochs):
    c = byol_tactile.get_config()
    c.data_dir, c.workdir, c.epochs, c.batch_size = str(tmp_path / "data"), str(workdir), epochs, 10
    c.model.update(TINY)
    c.log_every = c.checkpoint_every = 2
    return c
  _, full = job.train_and_evaluate(cfg(tmp_path / "a", 2), progress=False)
  job.train_and_evaluate(cfg(tmp_path / "b", 1), progress=False)
  _, resumed = job.train_and_evaluate(cfg(tmp_path / "b", 2), progress=False)
  for a, b in zip(jax.tree.leaves(full), jax.tree.leaves(resumed)):
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
  # the params and the sample statistics travel together
  online, stats = job.load_trained(str(tmp_path / "b"))
  for a, b in zip(jax.tree.leaves(full.online), jax.tree.leaves(online)):
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
  samples = job.load_samples(cfg(tmp_path / "b", 2))
  np.testing.assert_array_equal(stats.mean, samples.mean())
  np.testing.assert_array_equal(stats.std, samples.std() + 1e-6)
  audio = byol_audio.get_config()
  audio.data_dir = str(tmp_path / "data")
  with pytest.raises(ValueError, match="missing key /observations/audio.*--set audio=true"):
    job.train_and_evaluate(audio, progress=False)
