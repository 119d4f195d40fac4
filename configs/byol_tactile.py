"""`python -m train.byol --config=configs/byol_tactile.py`: BYOL on tactile images (seed 000)."""

from ml_collections import config_dict

from models import byol


def get_config() -> config_dict.ConfigDict:
  return config_dict.create(
      modality="tactile",            # images from /observations/tactile_image/<pad>
      data_dir="data/peg",
      workdir="runs/byol_tactile",
      pad="left",
      model=byol.default_config(),
      learning_rate=3e-4,
      batch_size=64,
      epochs=10,
      seed=0,
      log_every=20,
      checkpoint_every=200,
      keep_checkpoints=3,
  )
