"""`python -m train.tameso --config=configs/tameso.py`: TaMeSo-bot's own closed-loop tables
(seed 001, Tables 1 and 3) in simulation: the retrieval-only policy (no RL), k = 3 and a
uniform choice among them, on the robot with its soft wrist, trials from four initial
directions (the hole offset at 0, 90, 180 and 270 deg), each ending at success or the
seed's 30 s time limit, with no force stop (the seed has none); the masked encoder
against the unmasked one ("w/o mask": the autoencoder objective) on the seen pegs and
the masked one on every unseen condition.

The env, encoder and prior settings are `configs/residual.py`'s (the same preset); the
memory is the seed's: teleoperated on the robot itself, soft wrist on, 150 demonstrations
each of the 15 and 20 mm pegs. The CPU default is small: 16 demonstrations of the 20 mm
peg, 4 episodes per direction, the 20 mm peg seen and the 3 deg hole tilt
unseen. `configs/tameso.py:gpu` is the seed's table: 15 and 20 mm seen; 25 mm, 10 mm,
15 mm with a 3 deg tilt and 15 mm with a 10 deg misalignment unseen; 250 episodes per
direction (1000 per cell).
"""

import math

from ml_collections import config_dict

from configs import residual as residual_config

DIRECTIONS_DEG = (0.0, 90.0, 180.0, 270.0)
TIME_LIMIT_S = 30.0   # seed 001, Section V: an attempt times out after 30 s


def get_config(preset: str = "cpu") -> config_dict.ConfigDict:
  if preset not in ("cpu", "gpu"):
    raise ValueError(f"preset must be 'cpu' or 'gpu', got {preset!r}")
  gpu = preset == "gpu"
  base = residual_config.get_config(preset)
  cfg = config_dict.create(
      workdir="runs/tameso",
      seed=0,
      demos=base.demos,
      env=base.env,
      task=base.task,
      ppo=base.ppo,   # only the policy network's shape (the evaluator's residual, scaled to 0)
      prior=base.prior,
      # encoder name -> train.masked_encoder objective; "unmasked" is seed 001's "w/o mask"
      encoders=config_dict.create(masked="masked", unmasked="autoencoder"),
      evaluation=config_dict.create(
          directions=tuple(math.radians(d) for d in DIRECTIONS_DEG),  # rad, hole offset
          episodes_per_direction=250 if gpu else 4,
          batch=1000 if gpu else 16,
          seen=(residual_config.SEEN_15, residual_config.SEEN_20) if gpu
          else (residual_config.SEEN_20,),
          unseen=(residual_config.UNSEEN_25, residual_config.UNSEEN_10,
                  residual_config.UNSEEN_TILT, residual_config.UNSEEN_MISALIGN) if gpu
          else (residual_config.UNSEEN_TILT_20,),
      ),
  )
  cfg.prior.update(mode="random_of_k", k=3, encoder="masked_trajectory")
  del cfg.env["train_randomization"]   # no training env here: retrieval only
  cfg.env.soft_wrist = True   # TaMeSo-bot's soft wrist on the robot
  # seed 001's trials time out after 30 s (its demonstrations last 3-6 s): 300 steps at
  # the robot's 10 Hz. train.residual's 8 s episodes cut the retrieval's slower searches.
  cfg.env.episode_length = int(round(TIME_LIMIT_S / cfg.env.ctrl_dt))
  # nor does a seed 001 trial stop on force; train.residual's 10 N stop is an RL safety
  # constraint. The teleoperator presses past it (9 of the CPU memory's 16 demonstrations
  # peak above 10 N at the wrist, up to 24 N), and the retrieval replays that pressing.
  # The episodes that cross `task.force_limit` are still counted.
  cfg.task.terminate_on_force = False
  # seed 001 teleoperated the robot it deploys, soft wrist on, 150 demonstrations each of
  # the 15 and 20 mm pegs: the simulated teleoperator (never repeating itself) on the robot
  # embodiment, which records with the env's soft wrist. The CPU memory is the 20 mm peg.
  cfg.demos.update(demonstrator="teleoperation", embodiment="robot",
                   dir="data/tameso_teleoperation",
                   peg_sizes=(0.015, 0.020) if gpu else (0.020,),
                   episodes=150 if gpu else 16, batch=150 if gpu else 16)
  return cfg
