"""`python -m train.residual --config=configs/residual.py` (MimicTouch appendix E in sim).

The defaults are the small CPU run of the README, meant to take under 15 minutes on 2
cores (BENCHMARKS.md has what it took):
16 demonstrations, the prior against one hybrid residual trained for 12,800 env steps,
32 evaluation episodes per condition, one seen (20 mm) and one unseen (20 mm, 3 deg hole
tilt) condition: one peg, so one compiled evaluator serves both. Training uses the 20 mm
peg. `get_config("gpu")` is the one-GPU run the targets are stated for: 300
demonstrations, every variant, 1000 evaluation episodes per condition, the seen and
unseen conditions of seed 001's Tables 1 and 3.
"""

import math

from ml_collections import config_dict

from configs import masked_encoder as masked_encoder_config
from mjx_tactile.envs import residual_insertion

# Seed 001: seen = 15 and 20 mm pegs with the 3-10 mm hole offset (Table 1); unseen =
# 25 mm, 10 mm, and a 15 mm peg with a 3 deg hole tilt or a 10 deg grasp misalignment
# (Table 3), each a condition of its own.
SEEN_15, SEEN_20 = {"scene.peg_size": 0.015}, {"scene.peg_size": 0.020}
UNSEEN_25, UNSEEN_10 = {"scene.peg_size": 0.025}, {"scene.peg_size": 0.010}
# The tilt and misalignment are exactly the seed's (min = max; axis and sign random).
UNSEEN_TILT = {"scene.peg_size": 0.015, "randomization.hole_tilt_min": math.radians(3.0),
               "randomization.hole_tilt_max": math.radians(3.0)}
UNSEEN_MISALIGN = {"scene.peg_size": 0.015,
                   "randomization.grasp_misalignment_min": math.radians(10.0),
                   "randomization.grasp_misalignment_max": math.radians(10.0)}
# the CPU default's unseen condition: seed 001's tilt on the training peg
UNSEEN_TILT_20 = {**UNSEEN_TILT, **SEEN_20}


def _encoder_config(gpu: bool) -> config_dict.ConfigDict:
  """train.masked_encoder's config for the prior's encoder. The GPU preset is seed 001's
  model (d = 256, 4 layers, 8 heads, 30 epochs, batch 128) over an 8-step window (the
  robot runs at 10 Hz, TaMeSo-bot's H = 15 at 50 Hz spans 0.3 s); the CPU preset is small."""
  cfg = masked_encoder_config.get_config()
  cfg.workdir = ""
  cfg.data_dir = ""
  cfg.model.window = 8
  if not gpu:
    cfg.model.update(content_dim=56, layers=2, heads=4, ffn_dim=128)
    cfg.update(epochs=3, batch_size=64, learning_rate=3e-4)
  return cfg


def get_config(preset: str = "cpu") -> config_dict.ConfigDict:
  if preset not in ("cpu", "gpu"):
    raise ValueError(f"preset must be 'cpu' or 'gpu', got {preset!r}")
  gpu = preset == "gpu"
  cfg = config_dict.create(
      workdir="runs/residual",
      seed=0,
      demos=config_dict.create(
          dir="data/peg_demonstrator",  # demonstrator-embodiment episodes (mjx_tactile.demos)
          generate=True,                # generate them when the directory is missing
          episodes=300 if gpu else 16,
          batch=300 if gpu else 16,
          embodiment="demonstrator",
          demonstrator="scripted",      # or "teleoperation": a simulated person (issue 57)
          peg_sizes=(),                 # m; one dataset per peg in <dir>/peg_<mm>mm, () the
                                        # scene's default peg in <dir> itself
      ),
      # the robot: 10 Hz delta-pose control (MimicTouch runs 5 Hz), 5 ms physics (20
      # substeps), at most 4 mm per step, 8 s episodes
      env=config_dict.create(
          ctrl_dt=0.1, episode_length=80, timestep=0.005, action_scale=0.004, audio=False,
          soft_wrist=False,   # TaMeSo-bot's soft wrist on the robot (training and evaluation)
          # PegInsertion randomization of the training env only (PPO; the demonstrations
          # keep the env's defaults). The job refuses an unseen condition that lies inside
          # it. The GPU preset trains on half the seed's unseen tilt and misalignment.
          train_randomization=config_dict.create(
              hole_tilt_min=0.0, hole_tilt_max=math.radians(1.5) if gpu else 0.0,
              grasp_misalignment_min=0.0,
              grasp_misalignment_max=math.radians(5.0) if gpu else 0.0),
      ),
      task=residual_insertion.default_config(),
      prior=config_dict.create(
          mode="vinn", k=5,             # or mode="random_of_k", k=3 (TaMeSo-bot)
          # "target": the retrieved deltas move the hand's actuator target; "measured":
          # they move it from the measured hand position (tasks.residual_insertion)
          anchor="target",
          # "none": raw tared taxels and F/T; "masked_trajectory": TaMeSo-bot's encoder over
          # the last window steps, trained (or resumed) in encoder.workdir (default
          # <workdir>/encoder) on the robot-rate demonstrations, or loaded from there
          encoder="none",
          encoder_config=_encoder_config(gpu),
      ),
      ppo=config_dict.create(
          num_timesteps=3_000_000 if gpu else 12_800,
          num_envs=1024 if gpu else 32,
          batch_size=256 if gpu else 32,
          num_minibatches=8 if gpu else 4,   # env steps per update: batch x unroll x minibatches
          unroll_length=10,
          num_updates_per_batch=4,
          learning_rate=3e-4,
          entropy_cost=1e-3,
          discounting=0.97,
          reward_scaling=0.1,
          clipping_epsilon=0.2,
          max_grad_norm=1.0,
          num_evals=10 if gpu else 3,   # 1 + iterations; a checkpoint after each iteration
          policy_hidden=(128, 128) if gpu else (64, 64),
          value_hidden=(256, 256) if gpu else (64, 64),
          init_noise_std=0.3,
          residual_init_scale=0.01,     # std of the last layer's init: residual starts near 0
          # 0: a fresh start per episode; N > 0: N starts per env drawn once, so that the
          # training step compiles no reset (mjx_tactile.envs.training)
          reset_pool=0,
      ),
      # prior: the retrieval prior alone (T; prior_A and prior_TA retrieve on those
      # modalities); ppo: PPO from scratch with no prior (Tactile-RL);
      # residual_<scheme>[_<modality>]: residual PPO with reward task/expert/hybrid and
      # observations T (default), A or TA.
      variants=(("prior", "prior_A", "prior_TA", "ppo", "residual_task", "residual_expert",
                 "residual_hybrid", "residual_hybrid_A", "residual_hybrid_TA") if gpu
                else ("prior", "residual_hybrid")),
      evaluation=config_dict.create(
          episodes=1000 if gpu else 32,
          batch=1000 if gpu else 32,
          seen=(SEEN_15, SEEN_20) if gpu else (SEEN_20,),
          unseen=(UNSEEN_25, UNSEEN_10, UNSEEN_TILT, UNSEEN_MISALIGN) if gpu else (UNSEEN_TILT_20,),
          # compile the evaluators in a thread while PPO trains: the evaluation stage went
          # from 155 to 113 s on 2 CPU cores and from 96 to 22 s on an H200 (BENCHMARKS.md)
          compile_during_ppo=True,
      ),
      video=config_dict.create(episodes=2, width=320, height=240, every=2),
  )
  return cfg
