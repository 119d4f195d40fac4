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
