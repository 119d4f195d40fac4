"""Tiny synthetic exploratory-motion clips that an error estimator can learn: two channels
carry the (dY, dZ) offset, the rest is noise; and a train.exploratory config sized for
them."""

import numpy as np

from configs import exploratory as exploratory_config
from mjx_tactile.datasets.exploration import Samples

SHAPES = ("cube", "cylinder", "elliptic", "hexagonal")
CLIP = (4, 4, 6, 6)   # T, H, W, C
TINY_MODELS = dict(kernel=(2, 4, 6), embed_channels=4, heads=2, ffn_dim=8, mlp_hidden=8,
                   cnn_channels=(4,), feature_dim=8, lstm_hidden=8, decoder_channels=4)


def samples(n: int = 24, motion: str = "press_tilt", clip=CLIP, seed: int = 0) -> Samples:
  rng = np.random.default_rng(seed)
  label = rng.uniform(-5.0, 5.0, (n, 2)).astype(np.float32)
  x = rng.normal(0.0, 0.1, (n, *clip)).astype(np.float32)
  x[..., 0] += label[:, None, None, None, 0] / 5.0
  x[..., 1] += label[:, None, None, None, 1] / 5.0
  shape = np.array([SHAPES[i % len(SHAPES)] for i in range(n)], dtype=object)
  return Samples(x=np.clip(x, -1.0, 1.0), label=label, shape=shape, motion=motion,
                 paths=tuple(f"episode_{i:05d}.hdf5" for i in range(n)), skipped=0)


def tiny_config(workdir: str, **overrides):
  config = exploratory_config.get_config()
  config.model_overrides.update(**TINY_MODELS)
  config.update(data_dir="unused", workdir=workdir, batch_size=4, steps=4, validate_every=2,
                log_every=1, checkpoint_every=2)
  config.fig6.update(depths=(1, 2, 4))
  config.update(**overrides)
  return config


def synthetic_rollouts(monkeypatch, motions=("press_tilt",)) -> None:
  """Makes `mjx_tactile.demos.generate` record ExploratoryInsertion episodes of `motions`
  from synthetic rollouts instead of compiling the env (about a minute per motion on 2
  cores): arrays of the real rollout's shapes (`jax.eval_shape` of it), every episode a
  full sample whose forces carry its (dY, dZ) offset. Other motions roll out in the env;
  recording, writing and loading stay the real ones. Returns the list of the synthetic
  runs made (each with its `scene_env` and `compiles`), filled as they are."""
  import dataclasses

  import jax

  from mjx_tactile.datasets import sources
  from mjx_tactile.experts import exploratory

  real = sources.SOURCES["ExploratoryInsertion"]
  made = []   # every synthetic run made, in order

  class Run:
    def __init__(self, env, cfg, steps, scene_env=None):
      self.shapes = jax.eval_shape(exploratory.make_run(env, cfg, steps),
                                   exploratory.episode_keys(0, 0, 1))
      self.cfg, self.steps, self.scene_env = cfg, steps, scene_env
      made.append(self)

    def lower(self, keys, scene=None):
      del keys, scene
      return self

    def compile(self):
      self.compiles = getattr(self, "compiles", 0) + 1
      return self.rollout

    def rollout(self, keys, scene=None):
      batch = keys.shape[0]
      rng = np.random.default_rng(np.asarray(jax.random.key_data(keys)).ravel())
      shaped = lambda s: rng.normal(0.0, 0.01, (s.shape[0], batch, *s.shape[2:])).astype(s.dtype)
      obs = {k: shaped(s) for k, s in self.shapes.obs.items()}
      label = rng.uniform(-10.0, 10.0, (batch, 2))
      obs["tactile"][..., 0] += label[None, :, None, None, 0] * 0.1   # [T, B, 2, N, 3]
      obs["tactile"][..., 1] += label[None, :, None, None, 1] * 0.1
      collision = np.full(batch, self.cfg.settle_steps + 1, np.int32)
      return exploratory.Demonstrations(
          obs=obs, action=shaped(self.shapes.action),
          phase=np.zeros((self.steps, batch), np.int32),
          length=collision + self.cfg.sample_steps, collision_step=collision,
          baseline_step=np.full(batch, self.cfg.settle_steps - 1, np.int32),
          slipped=np.zeros(batch, bool), success=np.ones(batch, bool), label=label,
          direction=rng.integers(0, 36, batch).astype(np.int32), hole_pos=np.zeros((batch, 3)))

  def make_run(env, cfg, steps, **kwargs):
    return (Run(env, cfg, steps, **kwargs) if cfg.motion in motions
            else real.make_run(env, cfg, steps, **kwargs))
  monkeypatch.setitem(sources.SOURCES, "ExploratoryInsertion",
                      dataclasses.replace(real, make_run=make_run))
  return made
