"""`python -m train.eval_retrieval --config=configs/eval_retrieval.py[:gpu]`: offline retrieval
evaluation, seed 001 Tables 5-7 (TaMeSo-bot) and seed 000 Tables 1-2 (MimicTouch).

Both run on demonstrations of the simulated teleoperator (`--demonstrator teleoperation`:
a per-episode style, corrections and searches, no two episodes alike), generated when
absent. TaMeSo-bot's are `train.tameso`'s memory (configs/tameso.py, the same preset and
directory): on the robot, soft wrist on. The default is a smoke-scale run for 2 CPU cores:
16 demonstrations of the 20 mm peg, tiny encoders. `:gpu` is the seeds' scale: the masked
encoder of seed 001's Table 4 (d = 256, 4 layers, 8 heads, 30 epochs, batch 128, lr 1e-4)
on its 300 demonstrations (150 each of the 15 and 20 mm pegs), and seed 000's BYOL /
BYOL-A (ResNet-18 widths, 2048-d) with 20 database and 10 test sequences (appendix H).
"""

from ml_collections import config_dict

from configs import tameso as tameso_config
from models import byol, masked_trajectory_encoder


def get_config(preset: str = "cpu") -> config_dict.ConfigDict:
  if preset not in ("cpu", "gpu"):
    raise ValueError(f"preset must be 'cpu' or 'gpu', got {preset!r}")
  gpu = preset == "gpu"
  encoder = masked_trajectory_encoder.default_config()
  byol_model = byol.default_config()
  if not gpu:
    encoder.update(content_dim=56, spatial_dim=8, layers=2, heads=4, ffn_dim=128)
    byol_model.update(stage_widths=(8, 16), blocks_per_stage=1, feature_dim=64,
                      projector_hidden=64, projection_dim=32)
  mimictouch_sequences = 30 if gpu else 15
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
          # train.tameso's memory (papillarray 3x3 pads), generated when absent: one
          # dataset per peg in <dir>/peg_<mm>mm
          demos=tameso_config.get_config(preset).demos,
          soft_wrist=True,             # recorded on the robot with TaMeSo-bot's soft wrist
          pad="left",
          train_fraction=0.8,          # database share of the episodes; the rest are queries
          window=15,                   # H of "full" (seed 001, Table 4)
          # (w_ft, w_arm, w_grip) of "full": each Table 6 ablation zeroes some of these
          weights=(0.2, 0.4, 0.4),
          model=encoder,
          epochs=30 if gpu else 6,
          batch_size=128 if gpu else 32,
          learning_rate=1e-4 if gpu else 1e-3,   # a tiny model on few steps needs more
          log_every=10,
          # on the GPU each save is ~0.8 s and each validation ~0.35 s (H200, session 62):
          # every 100/200 of 5850 steps was 67 s of an encoder's 150 s
          validate_every=500 if gpu else 100,
          checkpoint_every=1000 if gpu else 200,
          keep_checkpoints=1,
      ),
      mimictouch=config_dict.create(
          # gelsight pads (tactile images) and the contact microphone, 8 s sequences,
          # generated when absent (recorded with seed `seed + 1`)
          demos=config_dict.create(
              dir=f"data/retrieval_mimictouch_teleoperation_{mimictouch_sequences}",
              generate=True, episodes=mimictouch_sequences, batch=mimictouch_sequences,
              embodiment="robot", demonstrator="teleoperation", peg_sizes=(),
              set=("scene.tactile_layout=gelsight", "episode_length=80")),
          pad="left",
          test_sequences=10 if gpu else 5,   # unseen sequences; the rest is the database
          k=5,                         # VINN neighbours (seed 000, appendix D)
          byol=config_dict.create(
              model=byol_model,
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
