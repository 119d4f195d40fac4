"""`python -m train.act --config=configs/act.py`: ACT and TactileAloha's variants in the
bimanual envs (seed 003). The default is small enough for a CPU; `configs/act.py:gpu` has
the seed's sizes (ACT's d = 512, chunk 100, batch 32, lr 1e-5).

  --config.variant=ours                           one variant (tasks/bimanual_act.VARIANTS)
  --config.variants=act,act_tactile,ours          several, into workdir/<variant>, one report
"""

from ml_collections import config_dict

from models import act


def get_config(size: str = "cpu") -> config_dict.ConfigDict:
  if size not in ("cpu", "gpu"):
    raise ValueError(f"configs/act.py takes 'cpu' or 'gpu', got {size!r}")
  model = act.default_model_config()
  if size == "cpu":
    model.update(dim=64, heads=4, ffn_dim=128, chunk_size=20, vae_encoder_layers=1,
                 encoder_layers=1, decoder_layers=1, latent_dim=8)
    model.backbone.update(width=8, stage_sizes=(1, 1, 1, 1), group_size=4)
    model.ensemble.tpe_span = 10
  else:
    model.compute_dtype = "bfloat16"
  gpu = size == "gpu"
  return config_dict.create(
      task="ZipTieInsertion",        # or VelcroFastening: the dataset must record it
      data_dir="data/zip_tie",       # python -m mjx_tactile.demos --env ZipTieInsertion ...
      workdir="runs/act",
      variant="ours",
      variants="",                   # comma-separated: runs each, reports them together
      cameras="top,left_wrist,right_wrist",   # the dataset's cameras the policy sees
      model=model,
      tactile_max_depth=1.5e-3,      # m of taxel depth at 255 in the tactile image
      learning_rate=1e-5 if gpu else 1e-4,   # seed 003: Adam, 1e-5
      weight_decay=1e-4,             # ACT's AdamW
      batch_size=32 if gpu else 8,   # seed 003: 32
      steps=100_000 if gpu else 300,   # seed 003: 100k iterations
      validation_episodes=5 if gpu else 2,   # the dataset's last episodes
      validate_every=2000 if gpu else 100,
      eval_every=20_000 if gpu else 0,       # closed-loop evaluation; 0: only at the end
      eval_episodes=200 if gpu else 8,       # 0: no closed-loop evaluation
      eval_batch=200 if gpu else 8,
      eval_episode_length=0,         # policy steps per evaluation episode; 0: the dataset's
      video_episodes=2,
      video=config_dict.create(width=240, height=180, every=2),
      seed=0,
      log_every=100 if gpu else 20,
      checkpoint_every=2000 if gpu else 100,   # a 10-minute device call reaches ~5000
      keep_checkpoints=2,
  )
