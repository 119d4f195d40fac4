"""The main job: residual PPO over a frozen nearest-neighbour prior (MimicTouch app. E).

  python -m train.residual --config=configs/residual.py [--config.ppo.num_timesteps=40000]
  python -m train.residual --config=configs/residual.py:gpu      # the one-GPU run
  python -m train.residual --config=configs/residual.py --resume

Stages, each timed: demonstrations on the demonstrator embodiment (generated when
absent) -> a frozen retrieval prior per modality (VINN or random-of-k over robot-rate,
retargeted steps) -> brax PPO per variant (`train.ppo`: prior alone, PPO from scratch,
residuals per reward and modality) -> evaluation on the robot under seen and unseen
conditions (`train.residual_evaluation`) -> report.md, plots and a rendered video in
`workdir` (`train.residual_report`). `--resume` continues the PPO runs from their
checkpoints; finished variants are not retrained.
"""

import os
import shutil
import sys
import time

from core import headless_gl

headless_gl.choose_mujoco_gl()   # before mujoco is imported

import jax
from absl import app, flags
from ml_collections import config_dict, config_flags

from core import dotted
from mjx_tactile import envs
from mjx_tactile.datasets import manifest, retarget, windows
from models import encoder_prior
from models import masked_trajectory_encoder as mte
from tasks import residual_insertion as task
from train import (
  masked_encoder,
  ppo,
  residual_evaluation,
  residual_report,
  run_directory,
  user_errors,
)
from train.stage_timer import stage

FIXED_KEYS = ("seed", "env", "task", "prior", "ppo", "demos.embodiment")

_CONFIG = config_flags.DEFINE_config_file("config", "configs/residual.py")
_RESUME = flags.DEFINE_bool("resume", False,
                            "continue the PPO runs in workdir from their checkpoints")


def check_override_keys(argv: list[str], config: config_dict.ConfigDict) -> None:
  """Refuse `--config.a.b=v` for a key the config lacks, listing the valid keys."""
  keys = [a[len("--config."):].split("=", 1)[0] for a in argv if a.startswith("--config.")]
  try:
    dotted.check_known(keys, config)
  except ValueError as e:
    raise SystemExit(str(e)) from None


def ensure_demos(cfg: config_dict.ConfigDict, audio: bool, progress: bool = True) -> str:
  """The complete demonstrations in `cfg.demos.dir`, generated when absent; returns the
  command that makes them. An interrupted or changed dataset, or one made with another
  `demos.episodes` or `demos.embodiment`, is refused before any compute."""
  from mjx_tactile.datasets import manifest
  d = cfg.demos
  command = (f"python -m mjx_tactile.demos --env PegInsertion --embodiment {d.embodiment} "
             f"--episodes {d.episodes} --batch {d.batch} --out {d.dir}"
             + (" --set audio=true" if audio else ""))
  if not os.path.isdir(d.dir) or not os.listdir(d.dir):
    if not d.generate:
      raise FileNotFoundError(f"no demonstrations at {d.dir}; create them with: {command}")
    from mjx_tactile import demos as demos_cli
    print(f"[residual] generating {d.episodes} demonstrations: {command}")
    demos_cli.generate("PegInsertion", d.episodes, d.embodiment, d.dir, d.batch, cfg.seed,
                       {"audio": True} if audio else {}, {}, progress=progress)
  manifest.check_dataset(d.dir)
  plan = manifest.read_plan(d.dir) or {}
  differ = [f"demos.{k}: dataset {plan[k]!r}, config {want!r}"
            for k, want in (("episodes", d.episodes), ("embodiment", d.embodiment))
            if k in plan and plan[k] != want]
  if differ:
    raise ValueError(f"{d.dir} was made with other settings ({'; '.join(differ)}); set "
                     f"demos.dir to a new directory, or regenerate it with: {command} --overwrite")
  return command


def train_encoder(cfg, demos, ctrl_dt: float) -> encoder_prior.WindowEncoder:
  """TaMeSo-bot's encoder on the robot-rate demonstrations: trained, resumed, or (when its
  workdir holds a finished run of the same config) loaded, with the normaliser it was
  trained with. A checkpoint of another config is refused, naming the differing keys."""
  enc = config_dict.ConfigDict(cfg.prior.encoder_config.to_dict())
  workdir = os.path.abspath(cfg.workdir)
  enc.data_dir = os.path.join(workdir, "robot_rate_demos")
  enc.workdir = enc.workdir or os.path.join(workdir, "encoder")
  if enc.model.window > cfg.task.history:
    raise ValueError(f"prior.encoder_config.model.window ({enc.model.window}) must be <= "
                     f"task.history ({cfg.task.history})")
  try:
    manifest.check_dataset(enc.data_dir)
  except (FileNotFoundError, manifest.DatasetError) as e:
    # the job's own derived data: a missing or partial copy is written again
    if os.path.isdir(enc.data_dir):
      print(f"[residual] rewriting {enc.data_dir} ({str(e).split(':', 2)[-1].strip()[:120]})")
      shutil.rmtree(enc.data_dir)
    retarget.write_robot_rate_dataset(demos, enc.data_dir, 1.0 / ctrl_dt)
  print(f"[residual] masked trajectory encoder in {enc.workdir} (data {enc.data_dir})")
  masked_encoder.train_and_evaluate(enc, enc.workdir, progress=True)
  params, stats = masked_encoder.load_trained(enc.workdir)
  return encoder_prior.WindowEncoder(
      params=params, mean={k: stats[k][0] for k in encoder_prior.STREAMS},
      std={k: stats[k][1] for k in encoder_prior.STREAMS}, model=mte.from_config(enc.model),
      pad=list(retarget.PADS).index(enc.pad), window=enc.model.window)


def build_prior(cfg, base, modality: str, command: str) -> task.Prior:
  demos = retarget.load_robot_rate(cfg.demos.dir, base.config.ctrl_dt,
                                   base.config.action_scale.position)
  if modality in ("A", "T+A") and demos.audio is None:
    raise ValueError(f"{cfg.demos.dir} holds no audio, which modality {modality!r} needs; "
                     f"record it with: {command.split(' --set')[0]} --set audio=true "
                     "(into a new directory)")
  if cfg.prior.encoder not in ("none", "masked_trajectory"):
    raise ValueError("prior.encoder must be 'none' or 'masked_trajectory', got "
                     f"{cfg.prior.encoder!r}")
  encoder, memory_windows = None, None
  if cfg.prior.encoder == "masked_trajectory":
    encoder = train_encoder(cfg, demos, base.config.ctrl_dt)
    memory_windows = windows.memory_windows(demos, encoder.window, encoder.pad)
  prior = task.build_prior(demos, modality, cfg.prior.k, cfg.prior.mode, encoder, memory_windows)
  print(f"[residual] prior: {cfg.prior.mode}, k={cfg.prior.k}, {prior.policy.size} steps from "
        f"{len(demos.length)} successful demonstrations, inputs {prior.policy.names}")
  return prior


def run(cfg: config_dict.ConfigDict, resume: bool = False, progress: bool = True) -> dict:
  """The whole pipeline; returns the report's data."""
  t_start = time.perf_counter()
  variants = {name: task.Variant.parse(name) for name in cfg.variants}
  workdir = os.path.abspath(cfg.workdir)
  ppo.check(cfg.ppo)   # before the workdir is claimed, so that a corrected rerun is not refused
  run_directory.claim(workdir, cfg, FIXED_KEYS, "workdir")
  needs_audio = any(v.needs_audio for v in variants.values())
  with stage("residual", "demonstrations"):
    command = ensure_demos(cfg, needs_audio, progress)
  base = envs.make("PegInsertion", **residual_evaluation.env_overrides(cfg, None, needs_audio))
  priors = {}
  for modality in sorted({v.modality for v in variants.values()}):
    with stage("residual", "retrieval prior"):
      priors[modality] = build_prior(cfg, base, modality, command)
  summaries = []
  for name, v in variants.items():
    if v.kind == "prior":
      continue
    env = task.env_for_variant(base, cfg.task, v, priors[v.modality])
    with stage("residual", f"PPO {name}"):
      summaries.append(ppo.train(env, cfg, os.path.join(workdir, "variants", name), name,
                                 FIXED_KEYS, resume, progress))
    # XLA:CPU maps every compiled executable into the process; seven variants' PPO
    # programs exceeded Linux's default 65,530 mappings (LLVM "Cannot allocate memory").
    # Nothing compiled for one variant is reused by the next.
    jax.clear_caches()
  with stage("residual", "evaluation"):
    evaluation = residual_evaluation.evaluate_all(cfg, list(variants), priors, workdir, progress)
  report = {"config": cfg.to_dict(), "training": summaries, **evaluation,
            "device": f"{jax.devices()[0].platform}:{jax.devices()[0].device_kind}",
            "wall_seconds": time.perf_counter() - t_start}
  with stage("residual", "report"):
    residual_report.write(report, workdir, cfg)
  print(f"[residual] total wall time {report['wall_seconds']:.0f} s; report: "
        f"{os.path.join(workdir, 'report.md')}")
  return report


def main(argv):
  del argv
  from train import distributed
  distributed.maybe_initialize()
  from absl import logging
  logging.set_verbosity(logging.WARNING)
  from mjx_tactile import compilation_cache
  compilation_cache.enable()   # compiled MJX steps are reused by later runs and by --resume
  cfg = _CONFIG.value
  kept = (f"finished stages and PPO checkpoints are kept in {os.path.abspath(cfg.workdir)}; "
          "continue with --resume")
  with user_errors.one_line_errors("residual", kept):
    run(cfg, resume=_RESUME.value)


if __name__ == "__main__":
  from configs import residual as residual_config
  preset = next((a.split(":", 1)[1] for a in sys.argv
                 if a.startswith("--config=") and ":" in a), "cpu")
  check_override_keys(sys.argv[1:], residual_config.get_config(preset))
  app.run(main)
