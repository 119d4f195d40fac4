"""`python -m train.masked_encoder --config=configs/masked_encoder.py` (seed 001's settings)."""

from ml_collections import config_dict

from models import masked_trajectory_encoder


def get_config() -> config_dict.ConfigDict:
  return config_dict.create(
      data_dir="data/peg",             # episodes written by `python -m mjx_tactile.demos`, or
                                       # a directory of such datasets (one per peg)
      workdir="runs/masked_encoder",
      pad="left",                      # the PapillArray pad whose 3x3 taxels are tokens
      # "masked" (TaMeSo-bot) or "autoencoder": nothing hidden, everything reconstructed
      # (seed 001's "w/o masking" ablation)
      objective="masked",
      model=masked_trajectory_encoder.default_config(),
      learning_rate=1e-4,
      batch_size=128,
      epochs=30,
      train_fraction=0.8,              # split by episode
      seed=0,
      log_every=50,                    # steps
      validate_every=500,              # steps; the lowest validation loss is the best checkpoint
      checkpoint_every=500,            # steps
      keep_checkpoints=3,
  )
