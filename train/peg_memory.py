"""The stages shared by the jobs that act from a memory of peg demonstrations
(train.residual, train.tameso): the demonstrations (generated when absent and checked),
TaMeSo-bot's encoder on their robot-rate copy, and the frozen retrieval prior over them;
and the check of `--config.x=y` overrides against a job's config."""

import os
import shutil

from ml_collections import config_dict

from core import dotted
from mjx_tactile.datasets import manifest, retarget, windows
from models import encoder_prior
from models import masked_trajectory_encoder as mte
from tasks import residual_insertion as task
from train import masked_encoder


def check_override_keys(argv: list[str], config: config_dict.ConfigDict) -> None:
  """Refuse `--config.a.b=v` for a key the config lacks, listing the valid keys."""
  keys = [a[len("--config."):].split("=", 1)[0] for a in argv if a.startswith("--config.")]
  try:
    dotted.check_known(keys, config)
  except ValueError as e:
    raise SystemExit(str(e)) from None


def ensure_demos(cfg: config_dict.ConfigDict, audio: bool, progress: bool = True,
                 job: str = "residual") -> str:
  """The complete demonstrations in `cfg.demos.dir`, generated when absent; returns the
  command that makes them. An interrupted or changed dataset, or one made with another
  `demos.episodes`, `demos.embodiment` or `demos.demonstrator` (default scripted), is
  refused before any compute."""
  d = cfg.demos
  demonstrator = d.get("demonstrator", "scripted")
  command = (f"python -m mjx_tactile.demos --env PegInsertion --embodiment {d.embodiment} "
             f"--episodes {d.episodes} --batch {d.batch} --out {d.dir}"
             + (f" --demonstrator {demonstrator}" if demonstrator != "scripted" else "")
             + (" --set audio=true" if audio else ""))
  if not os.path.isdir(d.dir) or not os.listdir(d.dir):
    if not d.generate:
      raise FileNotFoundError(f"no demonstrations at {d.dir}; create them with: {command}")
    from mjx_tactile import demos as demos_cli
    print(f"[{job}] generating {d.episodes} demonstrations: {command}")
    demos_cli.generate("PegInsertion", d.episodes, d.embodiment, d.dir, d.batch, cfg.seed,
                       {"audio": True} if audio else {}, {}, progress=progress,
                       demonstrator=demonstrator)
  manifest.check_dataset(d.dir)
  plan = manifest.read_plan(d.dir) or {}
  # datasets planned before there was a choice of demonstrator are scripted ones
  recorded = {**{"demonstrator": "scripted"}, **plan}
  differ = [f"demos.{k}: dataset {recorded[k]!r}, config {want!r}"
            for k, want in (("episodes", d.episodes), ("embodiment", d.embodiment),
                            ("demonstrator", demonstrator))
            if k in recorded and recorded[k] != want]
  if differ:
    raise ValueError(f"{d.dir} was made with other settings ({'; '.join(differ)}); set "
                     f"demos.dir to a new directory, or regenerate it with: {command} --overwrite")
  return command


def train_encoder(cfg, demos, ctrl_dt: float,
                  job: str = "residual") -> encoder_prior.WindowEncoder:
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
      print(f"[{job}] rewriting {enc.data_dir} ({str(e).split(':', 2)[-1].strip()[:120]})")
      shutil.rmtree(enc.data_dir)
    retarget.write_robot_rate_dataset(demos, enc.data_dir, 1.0 / ctrl_dt)
  print(f"[{job}] masked trajectory encoder in {enc.workdir} (data {enc.data_dir})")
  masked_encoder.train_and_evaluate(enc, enc.workdir, progress=True)
  params, stats = masked_encoder.load_trained(enc.workdir)
  return encoder_prior.WindowEncoder(
      params=params, mean={k: stats[k][0] for k in encoder_prior.STREAMS},
      std={k: stats[k][1] for k in encoder_prior.STREAMS}, model=mte.from_config(enc.model),
      pad=list(retarget.PADS).index(enc.pad), window=enc.model.window)


def build_prior(cfg, base, modality: str, command: str, job: str = "residual") -> task.Prior:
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
    encoder = train_encoder(cfg, demos, base.config.ctrl_dt, job)
    memory_windows = windows.memory_windows(demos, encoder.window, encoder.pad)
  prior = task.build_prior(demos, modality, cfg.prior.k, cfg.prior.mode, encoder, memory_windows,
                           anchor=cfg.prior.anchor)
  print(f"[{job}] prior: {cfg.prior.mode}, k={cfg.prior.k}, anchor {cfg.prior.anchor}, "
        f"{prior.policy.size} steps from "
        f"{len(demos.length)} successful demonstrations, inputs {prior.policy.names}")
  return prior
