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
from train import masked_encoder, residual_evaluation


def check_override_keys(argv: list[str], config: config_dict.ConfigDict) -> None:
  """Refuse `--config.a.b=v` for a key the config lacks, listing the valid keys."""
  keys = [a[len("--config."):].split("=", 1)[0] for a in argv if a.startswith("--config.")]
  try:
    dotted.check_known(keys, config)
  except ValueError as e:
    raise SystemExit(str(e)) from None


def recording_overrides(cfg: config_dict.ConfigDict, audio: bool = False) -> list[dict]:
  """The env overrides of each dataset of the memory, one per `demos.peg_sizes` entry (one
  dataset of the scene's default peg where it is empty). The robot embodiment records on
  the robot as the job configures it, so with its soft wrist where `env.soft_wrist` is on
  (seed 001 teleoperated the robot it deploys); a demonstrator's hand has no soft wrist.
  `demos.set` (optional, "key=value" strings as `mjx_tactile.demos --set` takes) adds env
  overrides to every dataset."""
  d = cfg.demos
  base = {"audio": True} if audio else {}
  if d.embodiment == "robot" and cfg.env.get("soft_wrist", False):
    base["scene.soft_wrist"] = True
  if d.get("set", ()):
    from mjx_tactile import demos as demos_cli
    base.update(demos_cli.parse_set(tuple(d.set), "demos.set"))
  sizes = tuple(d.get("peg_sizes", ()))
  return [{**base, "scene.peg_size": float(size)} for size in sizes] if sizes else [base]


def dataset_dirs(cfg: config_dict.ConfigDict) -> list[str]:
  """The memory's dataset directories: `demos.dir` itself, or with `demos.peg_sizes` one
  subdirectory per peg, `<dir>/peg_<mm>mm`."""
  sizes = tuple(cfg.demos.get("peg_sizes", ()))
  if not sizes:
    return [cfg.demos.dir]
  return [os.path.join(cfg.demos.dir, f"peg_{size * 1e3:g}mm") for size in sizes]


def _check_peg_sizes(sizes) -> None:
  if any(not isinstance(s, (int, float)) or not 0.0 < s < 0.1 for s in sizes):
    raise ValueError(f"demos.peg_sizes must be peg diameters in m (0 < size < 0.1), got "
                     f"{tuple(sizes)}")
  if len(set(sizes)) != len(sizes):
    raise ValueError(f"demos.peg_sizes lists a size twice: {tuple(sizes)}")


def _memory_scene(overrides: dict) -> dict:
  """The peg and wrist that `overrides` record with (the env's defaults where unset)."""
  return {k: v for k, v in residual_evaluation.resolved(overrides).items()
          if k in ("scene.peg_size", "scene.soft_wrist")}


def _datasets(cfg, audio: bool) -> list[tuple[str, dict, int, str]]:
  """(directory, env overrides, seed, the command that records it) of each dataset of the
  memory; dataset i has seed `seed + i`, so two pegs do not share starts."""
  return [(out, overrides, cfg.seed + i, _demos_command(cfg, out, overrides, cfg.seed + i))
          for i, (out, overrides) in enumerate(zip(dataset_dirs(cfg),
                                                   recording_overrides(cfg, audio)))]


def _demos_command(cfg, out: str, overrides: dict, seed: int) -> str:
  d = cfg.demos
  demonstrator = d.get("demonstrator", "scripted")
  sets = " ".join(f"{k}={str(v).lower() if isinstance(v, bool) else v}"
                  for k, v in overrides.items())
  return (f"python -m mjx_tactile.demos --env PegInsertion --embodiment {d.embodiment} "
          f"--episodes {d.episodes} --batch {d.batch} --out {out}"
          + (f" --demonstrator {demonstrator}" if demonstrator != "scripted" else "")
          + (f" --seed {seed}" if seed else "") + (f" --set {sets}" if sets else ""))


def ensure_demos(cfg: config_dict.ConfigDict, audio: bool, progress: bool = True,
                 job: str = "residual") -> str:
  """The complete demonstrations of every dataset of the memory (`dataset_dirs`), each
  generated when absent; returns the commands that make them ("; "-joined). An interrupted
  or changed dataset, or one made with another `demos.episodes`, `demos.embodiment`,
  `demos.demonstrator` (default scripted), peg or soft wrist, is refused before any
  compute. A complete dataset with no generation plan (not made by `mjx_tactile.demos`) is
  read as it is."""
  d = cfg.demos
  demonstrator = d.get("demonstrator", "scripted")
  _check_peg_sizes(tuple(d.get("peg_sizes", ())))
  datasets = _datasets(cfg, audio)
  for out, overrides, seed, command in datasets:
    if not os.path.isdir(out) or not os.listdir(out):
      if not d.generate:
        raise FileNotFoundError(f"no demonstrations at {out}; create them with: {command}")
      from mjx_tactile import demos as demos_cli
      print(f"[{job}] generating {d.episodes} demonstrations: {command}")
      demos_cli.generate("PegInsertion", d.episodes, d.embodiment, out, d.batch, seed,
                         overrides, {}, progress=progress, demonstrator=demonstrator)
    manifest.check_dataset(out)
    plan = manifest.read_plan(out)
    if plan is None:   # not made by mjx_tactile.demos (no plan to compare): read as it is
      continue
    # datasets planned before there was a choice of demonstrator are scripted ones
    recorded = {**{"demonstrator": "scripted"}, **plan}
    wanted = (("episodes", d.episodes), ("embodiment", d.embodiment),
              ("demonstrator", demonstrator))
    differ = [f"demos.{k}: dataset {recorded[k]!r}, config {want!r}" for k, want in wanted
              if k in recorded and recorded[k] != want]
    # audio is not compared: it is checked where a modality needs it (build_prior)
    if "overrides" in recorded:
      had, want = _memory_scene(recorded["overrides"]), _memory_scene(overrides)
      if had != want:
        differ.append(f"scene: dataset {had}, config {want}")
    if differ:
      raise ValueError(f"{out} was made with other settings ({'; '.join(differ)}); set "
                       f"demos.dir to a new directory, or regenerate it with: {command} "
                       "--overwrite")
  return "; ".join(command for *_, command in datasets)


def memory_distribution(cfg: config_dict.ConfigDict) -> str:
  """What the memory's demonstrations cover, in words (the env's defaults otherwise)."""
  texts = [residual_evaluation.training_distribution(o) for o in recording_overrides(cfg)]
  if len(texts) == 1:
    return texts[0]
  sizes = [f"{s * 1e3:g}" for s in cfg.demos.peg_sizes]
  rest = texts[0].split(", ", 1)[1]
  return f"pegs {' and '.join(sizes)} mm ({cfg.demos.episodes} demonstrations each), {rest}"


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
  demos = retarget.load_robot_rate(dataset_dirs(cfg), base.config.ctrl_dt,
                                   base.config.action_scale.position)
  if modality in ("A", "T+A") and demos.audio is None:
    audio_commands = [command for *_, command in _datasets(cfg, audio=True)]
    raise ValueError(f"{cfg.demos.dir} holds no audio, which modality {modality!r} needs; "
                     f"record it with: {'; '.join(audio_commands)} (into a new demos.dir)")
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
