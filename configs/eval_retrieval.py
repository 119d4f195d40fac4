"""`python -m train.eval_retrieval --config=configs/eval_retrieval.py`: offline retrieval
evaluation, seed 001 Tables 5-7 (TaMeSo-bot) and seed 000 Tables 1-2 (MimicTouch).

The defaults are a smoke-scale run for 2 CPU cores (about 10 minutes once the datasets
exist). The papers' scale is
  --config.tameso.model.content_dim=248 --config.tameso.model.layers=4
  --config.tameso.model.heads=8 --config.tameso.model.ffn_dim=512
  --config.tameso.epochs=30 --config.tameso.batch_size=128 --config.tameso.learning_rate=1e-4
  (seed 001, Table 4) on a dataset of ~300 episodes (`--episodes 300`, full length), and
  --config.mimictouch.byol.model=<models.byol.default_config()> (ResNet-18 widths,
  2048-d), 20 database + 10 test sequences (seed 000, appendix H).
"""

from ml_collections import config_dict

from models import byol, masked_trajectory_encoder

TAMESO_DATA = "data/retrieval_tameso"
MIMICTOUCH_DATA = "data/retrieval_mimictouch"


def get_config() -> config_dict.ConfigDict:
  tiny_encoder = masked_trajectory_encoder.default_config()
  tiny_encoder.update(content_dim=56, spatial_dim=8, layers=2, heads=4, ffn_dim=128)
  tiny_byol = byol.default_config()
  tiny_byol.update(stage_widths=(8, 16), blocks_per_stage=1, feature_dim=64,
                   projector_hidden=64, projection_dim=32)
  return config_dict.create(
      workdir="runs/eval_retrieval",   # results.json, report.md, plots; one subdir per
                                       # trained variant
      # Comma-separated variant names, or "all". TaMeSo-bot: naive, no_masking, full,
      # no_context, no_ft, no_arm, no_grip, window_5, window_10, window_20 (window_15 is
      # full). MimicTouch: pose_only, tactile, audio, tactile_audio.
      variants="all",
      seed=0,
      progress=True,                   # tqdm bars while training
      tameso=config_dict.create(
          # papillarray (3x3) pads: python -m mjx_tactile.demos --episodes 20 --batch 20
          #   --out data/retrieval_tameso --set episode_length=80
          data_dir=TAMESO_DATA,
          pad="left",
          train_fraction=0.8,          # database share of the episodes; the rest are queries
          window=15,                   # H of "full" (seed 001, Table 4)
          # (w_ft, w_arm, w_grip) of "full": each Table 6 ablation zeroes some of these
          weights=(0.2, 0.4, 0.4),
          model=tiny_encoder,          # paper: masked_trajectory_encoder.default_config()
          epochs=6,                    # paper: 30
          batch_size=32,               # paper: 128
          learning_rate=1e-3,          # paper: 1e-4 (a tiny model on few steps needs more)
          log_every=10,
          validate_every=100,
          checkpoint_every=200,
          keep_checkpoints=1,
      ),
      mimictouch=config_dict.create(
          # gelsight pads (tactile images) and the contact microphone:
          #   python -m mjx_tactile.demos --episodes 15 --batch 15 --seed 1
          #   --out data/retrieval_mimictouch
          #   --set episode_length=80 scene.tactile_layout=gelsight audio=true
          data_dir=MIMICTOUCH_DATA,
          pad="left",
          test_sequences=5,            # unseen sequences (paper: 10, with 20 in the database)
          k=5,                         # VINN neighbours (seed 000, appendix D)
          byol=config_dict.create(
              model=tiny_byol,         # paper scale: byol.default_config()
              epochs=3,
              batch_size=32,
              learning_rate=3e-4,
              log_every=10,
              checkpoint_every=200,
              keep_checkpoints=1,
          ),
          noise=config_dict.create(position=0.03, image_sigma=100.0, audio_sigma=0.4),
      ),
  )
