"""`python -m train.exploratory --config=configs/exploratory.py`: seed 002's insertion-error
estimators trained offline on exploratory-motion clips, reproducing its Table I (models x
motions), Table II (ablations) and Fig. 6 (the Conv3D kernel's receptive field). The
default is small enough for a CPU; `configs/exploratory.py:gpu` has the seed's sizes
(T = 750 clips, kernel (150, 4, 6), batch 512, Adam at lr 1e-4: the seed code's
config.yaml).

  --config.studies=table1                         only Table I's six runs
  --config.studies= --config.models=conv3d_ts     one model on each of `motions`
  --config.model_overrides.kernel="(75, 4, 6)"    another default kernel for every Conv3D run
"""

from ml_collections import config_dict


def get_config(size: str = "cpu") -> config_dict.ConfigDict:
  if size not in ("cpu", "gpu"):
    raise ValueError(f"configs/exploratory.py takes 'cpu' or 'gpu', got {size!r}")
  gpu = size == "gpu"
  if gpu:   # seed code's config.yaml: out_channels 32, heads 2, MLP 4 x width, no dropout
    # (dropout 0 reaches the CNN-LSTMs too; mlp_hidden, which both families have, stays each
    # model's default rather than give the baselines the seed model's head)
    overrides = config_dict.create(kernel=(150, 4, 6), embed_channels=32, heads=2,
                                   ffn_dim=128, dropout=0.0)
  else:   # small models; d divides the generator's 750-step clips (sample_steps)
    overrides = config_dict.create(kernel=(15, 4, 6), embed_channels=8, heads=2, ffn_dim=16,
                                   mlp_hidden=16, cnn_channels=(8,), feature_dim=16,
                                   lstm_hidden=16, decoder_channels=8)
  return config_dict.create(
      # python -m mjx_tactile.demos --env ExploratoryInsertion --motion press_tilt --out
      # data/exploratory/press_tilt (and --motion press): one subdirectory per motion
      data_dir="data/exploratory",
      workdir="runs/exploratory",    # one run directory per (model, motion, kernel) + report
      # the runs: each study of `studies` (table1: cnn_lstm, cnn_lstm_ae, conv3d_ts x
      # `motions`; table2: conv3d, conv3d_temporal, conv3d_spatial, conv3d_ts on `motion`;
      # fig6: conv3d_ts on `motion` over the `fig6` kernels), plus each of `models` on each of
      # `motions`; with neither, `model` on `motion`
      studies="table1,table2,fig6",
      models="",                     # comma-separated models/error_estimators.MODELS
      model="conv3d_ts",
      motions="press_tilt,press",    # comma-separated: Table I's motions
      motion="press_tilt",           # Table II's and Fig. 6's motion (seed: the proposed one)
      # Fig. 6: (d, h, w) kernels over heights x widths at the default d, and over depths at
      # the default (h, w); h must divide the 4 taxel rows and w the 6 columns (seed 002)
      fig6=config_dict.create(heights=(1, 2, 4), widths=(1, 2, 3, 6),
                              depths=(50, 75, 150, 250, 375) if gpu else (5, 15, 50)),
      # merged into each model's default_config, a key into every model that has it
      # (kernel into the Conv3D ones, cnn_channels into the CNN-LSTMs, dropout into all)
      model_overrides=overrides,
      validation_fraction=0.15,      # seed 002: 85/15, drawn by `seed` within each shape
      batch_size=512 if gpu else 16,   # seed code: 512 (capped at the training samples)
      learning_rate=1e-4,            # seed code: Adam, 1e-4, no weight decay
      steps=3000 if gpu else 150,    # per run; the seed does not record its epoch count
      validate_every=30 if gpu else 25,    # whole validation split; best/ keeps the lowest
      log_every=30 if gpu else 25,
      checkpoint_every=300 if gpu else 50,
      keep_checkpoints=2,
      seed=0,                        # params, dropout keys, data order and the split
  )
