"""`python -m train.vttb --config=configs/vttb.py`: VTTB and seed 004's baselines on
ContourWipe demonstrations, evaluated in closed loop per body part (Fig. 5, Table I,
Fig. 7). The default is small enough for a CPU; `configs/vttb.py:gpu` has the seed's sizes
(D 384, 6 layers, 6 heads, T 10, GMM 5 modes, batch 16, Adam at 1e-5) and 20 trials per
part and pose.

  --config.model=bc_rnn                                   one model (models/vttb_registry)
  --config.models=vttb,no_tactile,no_depth,bc,bc_rnn,bc_vit,bc_vtt   several, one report
  --config.stride=1                                       no frame subsets
"""

from ml_collections import config_dict

from mjx_tactile.datasets import augmentation
from mjx_tactile.scenes import contour_wipe
from models import vttb


def get_config(size: str = "cpu") -> config_dict.ConfigDict:
  if size not in ("cpu", "gpu"):
    raise ValueError(f"configs/vttb.py takes 'cpu' or 'gpu', got {size!r}")
  gpu = size == "gpu"
  model = vttb.default_config()
  if not gpu:
    model.update(history=4, dim=32, heads=2, layers=1, cross_layers=1, ffn_dim=64,
                 dropout=0.0)
    model.backbone.update(width=8, stage_sizes=(1, 1, 1, 1), group_size=4)
    model.head.hidden_sizes = (64, 64)
    model.rnn.update(hidden=32, layers=2)
  return config_dict.create(
      # python -m mjx_tactile.demos --env ContourWipe --episodes 144 --out data/contour_wipe
      # (one part per run: --set scene.part=upper_arm; the seed: 36 per part, supine)
      data_dir="data/contour_wipe",
      workdir="runs/vttb",
      model="vttb",
      models="",                     # comma-separated: runs each into workdir/<model>
      model_config=model,
      augmentation=augmentation.default_config(),
      stride=5,                      # seed 004's frame subsets: a policy step is 5 recorded
      tactile_max_depth=2e-3,        # m of depth difference at 1 in the tactile input
      learning_rate=1e-5 if gpu else 3e-4,   # seed 004: Adam, 1e-5
      batch_size=16,                 # seed 004
      steps=20_000 if gpu else 1000,  # the seed: 200 epochs (of its 144 demos x 5 subsets)
      validation_episodes=4 if gpu else 2,   # last episodes of each part (4 x 4 = 16 of 144)
      validation_samples=256 if gpu else 32,  # of them, evenly spaced
      validate_every=500 if gpu else 50,
      log_every=100 if gpu else 25,
      checkpoint_every=2000 if gpu else 100,
      keep_checkpoints=2,
      evaluate=config_dict.create(
          seen=",".join(contour_wipe.SEEN_PARTS),
          unseen=",".join(contour_wipe.UNSEEN_PARTS) if gpu else "chest",
          poses="supine,prone,flexed,lateral" if gpu else "supine,flexed",
          trials=20 if gpu else 4,   # per part and pose (seed 004 IV-B: 20 per part)
          batch=80 if gpu else 8,    # episodes simulated at once
          episode_length=0,          # policy steps; 0: the dataset's
          checkpoint="best",         # seed 004: the lowest validation loss
      ),
      video_episodes=2,
      video=config_dict.create(width=240, height=180, every=2),
      seed=0,
  )
