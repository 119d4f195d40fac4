"""Offline retrieval evaluation: seed 001 (TaMeSo-bot) Tables 5-7 and seed 000 (MimicTouch)
Tables 1-2, in simulation, beside the seeds' numbers.

  python -m train.eval_retrieval --config=configs/eval_retrieval.py [--config.variants=naive,full]

TaMeSo-bot: the episodes are split 80/20 as `train.masked_encoder` splits them; the 80%
are the database, every step of the 20% a query; k = 1 retrieval; the error of the
retrieved action is split into delta position (mm) and delta rotation (deg). MimicTouch:
VINN (k = 5) over BYOL tactile, BYOL-A audio and pose features, per-input normalised,
rolled out along unseen sequences in three modes; MSE of normalised actions.

`config.workdir` receives config.json, results.json, report.md and CDF plots; every
trained encoder has its own run directory under `encoders/`, so a rerun resumes or skips
it. The "w/o masking" variant is an autoencoder: every token visible, every token
reconstructed (`train.masked_encoder` with `objective="autoencoder"`); a mask ratio of 0
would reconstruct nothing and leave the loss at 0.
"""

import contextlib
import json
import os
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from ml_collections import config_dict

from configs import byol_tactile as byol_config_file
from configs import masked_encoder as masked_config_file
from mjx_tactile.datasets import episodes as episode_files
from mjx_tactile.datasets import windows as window_files
from mjx_tactile.eval_noise import EvalNoise, add_eval_noise
from models import byol
from models import masked_trajectory_encoder as mte
from models import retrieval
from models import retrieval_eval
from models import trajectory_windows
from train import byol as byol_job
from train import masked_encoder as masked_job


class TamesoVariant(NamedTuple):
  kind: str            # "naive", "autoencoder" or "masked"
  zeroed: tuple = ()   # contexts whose weight is set to 0: "ft", "arm", "grip"
  window: int = 0      # H; 0: config.tameso.window


TAMESO_VARIANTS = {
    "naive": TamesoVariant("naive"),
    "no_masking": TamesoVariant("autoencoder"),
    "full": TamesoVariant("masked"),
    "no_context": TamesoVariant("masked", ("ft", "arm", "grip")),
    "no_ft": TamesoVariant("masked", ("ft",)),
    "no_arm": TamesoVariant("masked", ("arm",)),
    "no_grip": TamesoVariant("masked", ("grip",)),
    "window_5": TamesoVariant("masked", window=5),
    "window_10": TamesoVariant("masked", window=10),
    "window_20": TamesoVariant("masked", window=20),
}
# inputs used (tactile, audio, pose), seed 000 Table 2
MIMICTOUCH_VARIANTS = {"pose_only": (0, 0, 1), "tactile": (1, 0, 1), "audio": (0, 1, 1),
                       "tactile_audio": (1, 1, 1)}
# (closed loop, noise), seed 000 Table 1
MODES = {"desired": (False, False), "current": (True, False), "current_noise": (True, True)}

# The seeds' numbers (seed 001 Tables 5-7; seed 000 Tables 1-2).
SEED_TABLE5 = {
    "naive": {"position": dict(rmse=8.055, std=6.776, p50=10.975, p95=24.648),
              "rotation": dict(rmse=0.837, std=0.442, p50=0.612, p95=1.622)},
    "no_masking": {"position": dict(rmse=6.536, std=6.036, p50=8.312, p95=21.506),
                   "rotation": dict(rmse=0.644, std=0.331, p50=0.485, p95=1.190)},
    "full": {"position": dict(rmse=6.025, std=5.456, p50=7.803, p95=19.732),
             "rotation": dict(rmse=0.629, std=0.309, p50=0.486, p95=1.109)},
}
SEED_TABLE6 = {"no_context": (7.53, 0.722), "no_ft": (6.29, 0.647), "no_arm": (5.95, 0.623),
               "no_grip": (5.90, 0.664), "full": (6.025, 0.629)}   # full: Table 5
SEED_TABLE7 = {
    "window_5": {"position": dict(rmse=5.984, std=5.402, p50=7.673, p95=19.479),
                 "rotation": dict(rmse=0.672, std=0.348, p50=0.497, p95=1.244)},
    "window_10": {"position": dict(rmse=5.992, std=5.431, p50=7.673, p95=19.576),
                  "rotation": dict(rmse=0.635, std=0.318, p50=0.482, p95=1.119)},
    "full": SEED_TABLE5["full"],
    "window_20": {"position": dict(rmse=6.129, std=5.506, p50=7.946, p95=19.568),
                  "rotation": dict(rmse=0.614, std=0.306, p50=0.468, p95=1.090)},
}
SEED_TABLE1 = {"desired": 0.14, "current": 0.21, "current_noise": 0.26}
SEED_TABLE2 = {"pose_only": 0.62, "tactile": 0.38, "audio": 0.48, "tactile_audio": 0.26}

LABELS = {"naive": "Naive state-action concatenation", "no_masking": "Ours (w/o masking)",
          "full": "Ours (full)", "no_context": "No auxiliary context", "no_ft": "w/o force/torque",
          "no_arm": "w/o arm pose", "no_grip": "w/o gripper pose", "window_5": "H = 5",
          "window_10": "H = 10", "window_20": "H = 20", "desired": "Desired states",
          "current": "Current states", "current_noise": "Current states + noise",
          "pose_only": "MimicTouch w/o T & A", "tactile": "MimicTouch (T)",
          "audio": "MimicTouch (A)", "tactile_audio": "MimicTouch (T + A)"}

TAMESO_COMMAND = ("python -m mjx_tactile.demos --episodes 20 --batch 20 --out {dir} "
                  "--set episode_length=80")
MIMICTOUCH_COMMAND = ("python -m mjx_tactile.demos --episodes 15 --batch 15 --seed 1 --out {dir} "
                      "--set episode_length=80 scene.tactile_layout=gelsight audio=true")


# -- configuration and data checks ------------------------------------------------------

def parse_variants(spec: str) -> tuple[list[str], list[str]]:
  """(TaMeSo-bot variants, MimicTouch variants) named by `config.variants`."""
  names = list(TAMESO_VARIANTS) + list(MIMICTOUCH_VARIANTS)
  chosen = names if spec.strip() == "all" else [s.strip() for s in spec.split(",") if s.strip()]
  unknown = [s for s in chosen if s not in names]
  if unknown or not chosen:
    raise ValueError(f"config.variants: unknown variant(s) {unknown or [spec]}; valid names are "
                     f"'all' or a comma-separated list of {names}")
  return ([n for n in TAMESO_VARIANTS if n in chosen], [n for n in MIMICTOUCH_VARIANTS if n in chosen])


def tameso_window(config, name: str) -> int:
  return TAMESO_VARIANTS[name].window or config.tameso.window


def _dataset_files(directory: str, field: str, command: str) -> tuple[list[str], list[dict], list[dict]]:
  if not os.path.isdir(directory):
    raise FileNotFoundError(f"{field}: no dataset at {directory}; create it with: "
                            + command.format(dir=directory))
  files = episode_files.episode_files(directory)
  if len(files) < 2:
    raise ValueError(f"{field}: {directory} holds {len(files)} episode(s); a database and "
                     "queries need at least 2")
  read = [episode_files.read_episode(f) for f in files]
  return files, [a for a, _ in read], [at for _, at in read]


def _action_scale(attrs: dict) -> tuple[float, float]:
  scale = attrs["config"]["env"]["action_scale"]
  return float(scale["position"]), float(scale["rotation"])


def _check_tameso_data(config, names, files, arrays):
  key = f"observations/tactile/{config.tameso.pad}"
  for path, a in zip(files, arrays):
    if key not in a:
      raise episode_files.EpisodeError(f"{path}: missing key /{key} (config.tameso.pad)")
    if a[key].shape[1] != retrieval_eval.TAXELS:
      raise ValueError(f"{path}: /{key} has {a[key].shape[1]} taxels; TaMeSo-bot's encoder needs "
                       "the 3x3 layout (record with --set scene.tactile_layout=papillarray)")
  shortest = min(range(len(files)), key=lambda i: len(arrays[i]["action"]))
  for name in names:
    h = tameso_window(config, name)
    if h > len(arrays[shortest]["action"]):
      field = "config.tameso.window" if not TAMESO_VARIANTS[name].window else f"variant {name}"
      raise ValueError(f"{field}: window H = {h} is longer than the shortest episode "
                       f"({len(arrays[shortest]['action'])} steps, {files[shortest]}); "
                       "record longer episodes (--set episode_length=...) or lower H")


def _check_mimictouch_data(config, names, files, arrays):
  need = {"tactile": any(MIMICTOUCH_VARIANTS[n][0] for n in names),
          "audio": any(MIMICTOUCH_VARIANTS[n][1] for n in names)}
  keys = {"tactile": (f"observations/tactile_image/{config.mimictouch.pad}",
                      "record grid-pad tactile images with --set scene.tactile_layout=gelsight"),
          "audio": ("observations/audio", "record audio with --set audio=true")}
  for modality, needed in need.items():
    key, hint = keys[modality]
    users = [n for n in names if MIMICTOUCH_VARIANTS[n][("tactile", "audio").index(modality)]]
    for path, a in zip(files, arrays):
      if needed and key not in a:
        raise episode_files.EpisodeError(f"{path}: missing key /{key}, which variant(s) {users} "
                                         f"need; {hint}")
  t = config.mimictouch.test_sequences
  if not 1 <= t < len(files):
    raise ValueError(f"config.mimictouch.test_sequences must be in [1, {len(files) - 1}] "
                     f"({len(files)} episodes in {config.mimictouch.data_dir}), got {t}")
  return need


@contextlib.contextmanager
def _stage(timings: dict, name: str, what: str):
  print(f"[eval_retrieval] {name}: {what}", flush=True)
  t0 = time.perf_counter()
  yield
  timings[name] = time.perf_counter() - t0
  print(f"[eval_retrieval] {name}: done in {timings[name]:.1f} s", flush=True)


# -- TaMeSo-bot: encoders ---------------------------------------------------------------

def encoder_config(config, name: str) -> config_dict.ConfigDict:
  """The `train.masked_encoder` config of a TaMeSo-bot variant."""
  t = config.tameso
  variant = TAMESO_VARIANTS[name]
  cfg = masked_config_file.get_config()
  cfg.data_dir, cfg.pad, cfg.seed = t.data_dir, t.pad, config.seed
  cfg.workdir = os.path.join(config.workdir, "encoders", name)
  cfg.train_fraction, cfg.learning_rate, cfg.batch_size, cfg.epochs = (
      t.train_fraction, t.learning_rate, t.batch_size, t.epochs)
  cfg.log_every, cfg.checkpoint_every, cfg.keep_checkpoints = (
      t.log_every, t.checkpoint_every, t.keep_checkpoints)
  cfg.model = config_dict.ConfigDict(t.model.to_dict())
  w_ft, w_arm, w_grip = t.weights
  cfg.model.update(window=tameso_window(config, name), w_ft=0.0 if "ft" in variant.zeroed else w_ft,
                   w_arm=0.0 if "arm" in variant.zeroed else w_arm,
                   w_grip=0.0 if "grip" in variant.zeroed else w_grip)
  cfg.objective = "autoencoder" if variant.kind == "autoencoder" else "masked"
  return cfg


def _encode(fn, params, windows, index, stats, chunk=512) -> np.ndarray:
  out = [np.asarray(fn(params, trajectory_windows.as_batch(windows, index[s:s + chunk], stats)))
         for s in range(0, len(index), chunk)]
  return np.concatenate(out)


def evaluate_tameso(config, names: list[str], timings: dict) -> dict:
  """Seed 001 Tables 5-7: per variant, errors of k = 1 retrieval for every query step."""
  t = config.tameso
  files, arrays, attrs = _dataset_files(t.data_dir, "config.tameso.data_dir", TAMESO_COMMAND)
  _check_tameso_data(config, names, files, arrays)
  database_files, query_files = masked_job._split(files, t.train_fraction, config.seed)
  by_file = dict(zip(files, arrays))
  database = [by_file[f] for f in database_files]
  queries = [by_file[f] for f in query_files]
  position_scale, rotation_scale = _action_scale(attrs[0])
  out = {"database_episodes": len(database), "query_episodes": len(queries),
         "action_scale": {"position_m": position_scale, "rotation_rad": rotation_scale},
         "rotation_commanded": bool(any(np.any(a["action"][:, 3:] != 0) for a in arrays)),
         "variants": {}, "errors": {}}
  for name in names:
    variant = TAMESO_VARIANTS[name]
    h = tameso_window(config, name)
    cfg = encoder_config(config, name)
    what = {"naive": f"naive concatenation of H = {h} windows (no training)",
            "autoencoder": f"train the unmasked autoencoder (H = {h}) into {cfg.workdir}, then retrieve",
            "masked": f"train the masked encoder (H = {h}, w = ({cfg.model.w_ft}, {cfg.model.w_arm}, "
                      f"{cfg.model.w_grip})) into {cfg.workdir}, then retrieve"}[variant.kind]
    with _stage(timings, f"tameso/{name}", what):
      stats = trajectory_windows.normaliser(window_files.load_windows(database_files, h, t.pad))
      db_windows = retrieval_eval.every_step_windows(database, h, t.pad)
      q_windows = retrieval_eval.every_step_windows(queries, h, t.pad)
      db_index, q_index = np.arange(len(db_windows["step"])), np.arange(len(q_windows["step"]))
      training = None
      if variant.kind == "naive":
        fn = jax.jit(lambda _, batch: retrieval_eval.naive_features(batch))
        params = None
      else:
        training, state = masked_job.train_and_evaluate(cfg, progress=config.progress)
        model = mte.from_config(cfg.model)
        fn = jax.jit(lambda p, batch: mte.represent(model, p, batch))
        params = state.params
      keys = _encode(fn, params, db_windows, db_index, stats)
      query = _encode(fn, params, q_windows, q_index, stats)
      predicted = retrieval_eval.nearest_action(jnp.asarray(query), jnp.asarray(keys),
                                    jnp.asarray(db_windows["target"]))
      position, rotation = retrieval_eval.action_errors(predicted, jnp.asarray(q_windows["target"]),
                                            position_scale, rotation_scale)
      out["variants"][name] = {
          "window": h, "weights": [cfg.model.w_ft, cfg.model.w_arm, cfg.model.w_grip],
          "kind": variant.kind, "feature_dim": int(keys.shape[1]), "query_steps": int(len(q_index)),
          "database_steps": int(len(db_index)), "training": training,
          "position_mm": {k: float(v) for k, v in retrieval_eval.error_summary(position).items()},
          "rotation_deg": {k: float(v) for k, v in retrieval_eval.error_summary(rotation).items()}}
      out["errors"][name] = (np.asarray(position), np.asarray(rotation))
      p = out["variants"][name]["position_mm"]
      print(f"[eval_retrieval]   {name}: position RMSE {p['rmse']:.3f} mm, p50 {p['p50']:.3f}, "
            f"p95 {p['p95']:.3f}; rotation RMSE {out['variants'][name]['rotation_deg']['rmse']:.4f} deg")
  return out


# -- MimicTouch -------------------------------------------------------------------------

def _byol_config(config, modality: str, data_dir: str) -> config_dict.ConfigDict:
  b = config.mimictouch.byol
  cfg = byol_config_file.get_config()
  cfg.modality, cfg.data_dir, cfg.pad, cfg.seed = modality, data_dir, config.mimictouch.pad, config.seed
  cfg.workdir = os.path.join(config.workdir, "encoders", f"byol_{modality}")
  cfg.model = config_dict.ConfigDict(b.model.to_dict())
  cfg.epochs, cfg.batch_size, cfg.learning_rate = b.epochs, b.batch_size, b.learning_rate
  cfg.log_every, cfg.checkpoint_every, cfg.keep_checkpoints = b.log_every, b.checkpoint_every, b.keep_checkpoints
  return cfg


def _link_database(files: list[str], directory: str) -> str:
  """A directory of links to the database episodes, so that the BYOL encoders never see
  the unseen test sequences."""
  os.makedirs(directory, exist_ok=True)
  wanted = {os.path.basename(f): os.path.abspath(f) for f in files}
  for name in os.listdir(directory):
    if name not in wanted:
      os.remove(os.path.join(directory, name))
  for name, target in wanted.items():
    link = os.path.join(directory, name)
    if not os.path.lexists(link):
      os.symlink(target, link)
  return directory


def _features(fn, params, x: np.ndarray, chunk: int = 256) -> np.ndarray:
  """[..., D] features of network inputs [..., H, W, 1] (any leading shape)."""
  lead = x.shape[:-3]
  flat = x.reshape((-1,) + x.shape[-3:])
  out = np.concatenate([np.asarray(fn(params, jnp.asarray(flat[s:s + chunk])))
                        for s in range(0, len(flat), chunk)])
  return out.reshape(lead + out.shape[1:])


def _pad_sequences(streams: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
  """[B, T, ...] streams padded with their last step to the longest, and valid [B, T]."""
  t = max(len(s) for s in streams)
  padded = np.stack([np.concatenate([s, np.repeat(s[-1:], t - len(s), axis=0)]) for s in streams])
  valid = np.stack([np.arange(t) < len(s) for s in streams])
  return padded, valid


def _input_scale(raw_database: np.ndarray, features: np.ndarray) -> float:
  """MimicTouch's per-input scale, 1 / (max pairwise feature distance) over the database;
  0 for an input that is constant over the database (it cannot tell rows apart)."""
  if np.ptp(raw_database.reshape(len(raw_database), -1), axis=0).max() == 0:
    return 0.0
  return float(retrieval.input_scales([jnp.asarray(features)])[0])


def evaluate_mimictouch(config, names: list[str], timings: dict) -> dict:
  """Seed 000 Tables 1-2: VINN rollouts along unseen sequences, normalised action MSE."""
  m = config.mimictouch
  files, arrays, attrs = _dataset_files(m.data_dir, "config.mimictouch.data_dir", MIMICTOUCH_COMMAND)
  need = _check_mimictouch_data(config, names, files, arrays)
  order = np.random.default_rng(config.seed).permutation(len(files))
  test_ids = sorted(order[:m.test_sequences])
  db_ids = sorted(order[m.test_sequences:])
  image_key, audio_key = f"observations/tactile_image/{m.pad}", "observations/audio"
  out = {"database_episodes": len(db_ids), "test_sequences": len(test_ids),
         "test_files": [os.path.basename(files[i]) for i in test_ids], "training": {}, "notes": []}
  db = [arrays[i] for i in db_ids]
  test = [arrays[i] for i in test_ids]
  pose_db = np.concatenate([a["observations/ee_pose"] for a in db])
  db_dir = _link_database([files[i] for i in db_ids], os.path.join(config.workdir, "mimictouch_database"))
  noise = EvalNoise(position=m.noise.position, image_sigma=m.noise.image_sigma, audio_sigma=m.noise.audio_sigma)
  rng = jax.random.PRNGKey(config.seed)
  k_sensor, k_rollout = jax.random.split(rng)
  pose_test, valid = _pad_sequences([a["observations/ee_pose"] for a in test])
  action_test, _ = _pad_sequences([a["action"] for a in test])
  features = {"db": {}, "test": {}, "noisy": {}}
  scales = {}
  for modality in ("tactile", "audio"):
    key = image_key if modality == "tactile" else audio_key
    if not need[modality]:
      features["db"][modality] = np.zeros((len(pose_db), 1), np.float32)
      features["test"][modality] = features["noisy"][modality] = np.zeros(valid.shape + (1,), np.float32)
      scales[modality] = 0.0
      continue
    cfg = _byol_config(config, modality, db_dir)
    with _stage(timings, f"mimictouch/byol_{modality}",
                f"train BYOL{'-A' if modality == 'audio' else ''} on the {len(db_ids)} database "
                f"episodes into {cfg.workdir}, then embed"):
      training, state = byol_job.train_and_evaluate(cfg, progress=config.progress)
      out["training"][modality] = training
      model = byol.from_config(cfg.model)
      raw_db = np.concatenate([a[key] for a in db])
      raw_test, _ = _pad_sequences([a[key] for a in test])
      if modality == "tactile":
        noisy_test = np.stack([np.asarray(add_eval_noise(
            {"tactile_image": raw_test[b]}, jax.random.fold_in(k_sensor, b), noise,
            pose_keys=())["tactile_image"]) for b in range(len(test))])
        prepare = lambda x: x.astype(np.float32)[..., None] / 255.0
      else:
        samples = byol_job.load_samples(cfg)
        mean, std = float(samples.mean()), float(samples.std() + 1e-6)
        lo, hi = float(raw_db.min()), float(raw_db.max())
        span = hi - lo if hi > lo else 1.0
        # appendix H's audio noise acts on signals in [0, 1]: the log-mel is mapped to [0, 1]
        # by the database's range, perturbed, and mapped back
        noisy_test = np.stack([lo + span * np.asarray(add_eval_noise(
            {"audio": (raw_test[b] - lo) / span}, jax.random.fold_in(k_sensor, b), noise,
            pose_keys=())["audio"]) for b in range(len(test))])

        def prepare(x):
          x = (x.astype(np.float32) - mean) / std
          return ((x - x.mean((-2, -1), keepdims=True))
                  / (x.std((-2, -1), keepdims=True) + 1e-6))[..., None]
      embed = jax.jit(lambda p, x: model.apply(p, x, method=byol.BYOLNetwork.represent))
      params = state.online
      features["db"][modality] = _features(embed, params, prepare(raw_db))
      features["test"][modality] = _features(embed, params, prepare(raw_test))
      features["noisy"][modality] = _features(embed, params, prepare(noisy_test))
      scales[modality] = _input_scale(raw_db, features["db"][modality])
      if scales[modality] == 0.0:
        out["notes"].append(f"/{key} is constant over the {len(raw_db)} database steps, so the "
                            f"{modality} input cannot tell rows apart; its distance weight is 0")
  scales["pose"] = float(retrieval.input_scales([jnp.asarray(pose_db)])[0])
  out["input_scales"] = scales

  evaluations = []   # (name, variant, mode)
  if "tactile_audio" in names:
    evaluations += [(f"tactile_audio/{mode}", "tactile_audio", mode) for mode in MODES]
  evaluations += [(f"{n}/current_noise", n, "current_noise") for n in names if n != "tactile_audio"]
  scale_vector = np.array([scales["tactile"], scales["audio"], scales["pose"]], np.float32)
  modes = retrieval_eval.RolloutMode(
      closed_loop=jnp.array([MODES[mode][0] for _, _, mode in evaluations]),
      noisy=jnp.array([MODES[mode][1] for _, _, mode in evaluations]),
      scales=jnp.asarray(np.stack([scale_vector * np.array(MIMICTOUCH_VARIANTS[v], np.float32)
                                   for _, v, _ in evaluations])))
  database = retrieval_eval.VinnDatabase(
      tactile=jnp.asarray(features["db"]["tactile"]), audio=jnp.asarray(features["db"]["audio"]),
      pose=jnp.asarray(pose_db), action=jnp.asarray(np.concatenate([a["action"] for a in db])))
  sequences = retrieval_eval.TestSequence(
      tactile=jnp.asarray(features["test"]["tactile"]), audio=jnp.asarray(features["test"]["audio"]),
      noisy_tactile=jnp.asarray(features["noisy"]["tactile"]),
      noisy_audio=jnp.asarray(features["noisy"]["audio"]), pose=jnp.asarray(pose_test),
      action=jnp.asarray(action_test), valid=jnp.asarray(valid))
  position_scale, rotation_scale = _action_scale(attrs[0])
  action_scale = jnp.asarray([position_scale] * 3 + [rotation_scale] * 3, jnp.float32)
  with _stage(timings, "mimictouch/rollouts",
              f"VINN (k = {m.k}) rollouts of {len(test_ids)} sequences x {len(evaluations)} "
              "modes, one jitted vmap over both"):
    run = jax.jit(lambda d, s, md, r: retrieval_eval.rollouts(d, s, md, action_scale, r, m.k, noise))
    actions = run(database, sequences, modes, k_rollout)
    mse = np.asarray(retrieval_eval.sequence_mse(actions, sequences.action[None], sequences.valid[None],
                                     retrieval_eval.action_normaliser(database.action)))
  out["evaluations"] = {
      name: {"variant": v, "mode": mode, "mse_mean": float(mse[i].mean()),
             "mse_std": float(mse[i].std()), "per_sequence": mse[i].tolist()}
      for i, (name, v, mode) in enumerate(evaluations)}
  for name, e in out["evaluations"].items():
    print(f"[eval_retrieval]   {name}: MSE {e['mse_mean']:.4f} +- {e['mse_std']:.4f}")
  return out


# -- report -----------------------------------------------------------------------------

def ordering_verdict(metric: str, seed: dict, sim: dict, tolerance: float = 1e-6) -> str:
  """One sentence: does the simulation order the variants (lower is better) as the seed
  does? Compared pair by pair over the variants present in both; values within
  `tolerance` (relative, plus 1e-12 absolute) are ties."""
  names = [n for n in seed if n in sim]
  if len(names) < 2:
    return f"{metric}: fewer than two of the seed's variants were run, so there is no ordering to compare."
  def chain(values):
    return " < ".join(f"{LABELS.get(n, n)} ({values[n]:.4g})" for n in sorted(names, key=lambda n: values[n]))
  agree = tie = total = 0
  for i, a in enumerate(names):
    for b in names[i + 1:]:
      if seed[a] == seed[b]:
        continue
      lo, hi = (a, b) if seed[a] < seed[b] else (b, a)
      total += 1
      if abs(sim[lo] - sim[hi]) <= tolerance * max(abs(sim[lo]), abs(sim[hi])) + 1e-12:
        tie += 1
      elif sim[lo] < sim[hi]:
        agree += 1
  if tie == total:
    return (f"{metric}: every variant ties in simulation ({chain(sim)}), so the seed's ordering "
            f"({chain(seed)}) cannot be tested here.")
  verdict = ("holds" if agree == total else
             "holds except for ties" if agree + tie == total else "does not hold")
  ties = f", {tie} tied" if tie else ""
  return (f"{metric}: the seed orders {chain(seed)}; simulation gives {chain(sim)}. The seed's "
          f"ordering {verdict} in simulation ({agree} of {total} pairs in the seed's order{ties}).")


def _fmt(x, digits=3):
  return "-" if x is None else f"{x:.{digits}f}"


def _error_table(rows: list[str], variants: dict, seed: dict, quantity: str, unit: str, label) -> list[str]:
  key = f"{quantity}_{unit}"
  lines = [f"| {label} | RMSE ± std (sim) | RMSE ± std (seed) | p50 (sim) | p50 (seed) | p95 (sim) | p95 (seed) |",
           "|---|---|---|---|---|---|---|"]
  digits = 3 if quantity == "position" else 4
  for name in rows:
    s = variants[name][key]
    p = seed.get(name, {}).get(quantity)
    lines.append(f"| {LABELS[name]} | {_fmt(s['rmse'], digits)} ± {_fmt(s['std'], digits)} | "
                 + (f"{p['rmse']:.3f} ± {p['std']:.3f}" if p else "-")
                 + f" | {_fmt(s['p50'], digits)} | {_fmt(p['p50'] if p else None)} | "
                 f"{_fmt(s['p95'], digits)} | {_fmt(p['p95'] if p else None)} |")
  return lines


def build_report(results: dict) -> str:
  """report.md: the seeds' tables with simulation numbers beside them, and a sentence per
  table on whether the seed's ordering holds, computed from the numbers."""
  lines = ["# Offline retrieval evaluation", "",
           f"Run on {results['device']} in {results['seconds']:.0f} s. Simulation numbers come "
           "from this run; seed numbers are copied from the papers (seed 001 Tables 5-7, seed 000 "
           "Tables 1-2). Lower is better everywhere.", ""]
  verdicts = results.setdefault("verdicts", {})
  t = results.get("tameso")
  if t:
    v = t["variants"]
    lines += ["## TaMeSo-bot (seed 001)", "",
              f"{t['database_episodes']} database / {t['query_episodes']} query episodes (80/20 "
              "by episode, as `train.masked_encoder` splits them); every step of the query "
              "episodes is a query (histories before step 0 repeat step 0 with zero actions); "
              "k = 1. Error: L2 distance of retrieved and recorded action, in mm "
              f"({t['action_scale']['position_m'] * 1e3:g} mm per action unit) and degrees "
              f"({np.degrees(t['action_scale']['rotation_rad']):.4g} deg per unit).", ""]
    if not t["rotation_commanded"]:
      lines += ["The scripted expert commands no rotation (every recorded action[3:] is 0), so "
                "every rotation error is 0 by construction and the rotation columns cannot rank "
                "the variants.", ""]
    trained = [n for n in v if v[n]["training"]]
    if trained:
      lines += ["Final training losses: " + "; ".join(
          f"{n} train {_fmt(v[n]['training']['train_loss'], 4)}, val {_fmt(v[n]['training']['val_loss'], 4)}"
          for n in trained) + ". The w/o-masking autoencoder reconstructs every token from an "
          "unmasked input (a mask ratio of 0 alone would reconstruct nothing).", ""]
    for table, rows, seed in (("5", ["naive", "no_masking", "full"], SEED_TABLE5),
                              ("7", ["window_5", "window_10", "full", "window_20"], SEED_TABLE7)):
      rows = [r for r in rows if r in v]
      if not rows:
        continue
      label = "Method" if table == "5" else "Window (full = H 15)"
      lines += [f"### Table {table}", "", "Δ position error [mm]", ""]
      lines += _error_table(rows, v, seed, "position", "mm", label)
      lines += ["", "Δ rotation error [deg]", ""]
      lines += _error_table(rows, v, seed, "rotation", "deg", label)
      lines.append("")
      for quantity, unit in (("position", "mm"), ("rotation", "deg")):
        sentence = ordering_verdict(
            f"Table {table} {quantity} RMSE", {n: seed[n][quantity]["rmse"] for n in rows},
            {n: v[n][f"{quantity}_{unit}"]["rmse"] for n in rows})
        verdicts[f"table{table}_{quantity}"] = sentence
        lines += [sentence, ""]
      if table == "5":
        lines += ["CDFs: `cdf_position.png`, `cdf_rotation.png`.", ""]
    rows = [r for r in ("no_context", "no_ft", "no_arm", "no_grip", "full") if r in v]
    if rows:
      lines += ["### Table 6", "", "| Input contexts | w_ft | w_arm | w_grip | Position RMSE [mm] (sim) | "
                "(seed) | Rotation RMSE [deg] (sim) | (seed) |", "|---|---|---|---|---|---|---|---|"]
      for n in rows:
        w = v[n]["weights"]
        lines.append(f"| {LABELS[n]} | {w[0]:g} | {w[1]:g} | {w[2]:g} | {v[n]['position_mm']['rmse']:.3f} | "
                     f"{SEED_TABLE6[n][0]:.3f} | {v[n]['rotation_deg']['rmse']:.4f} | {SEED_TABLE6[n][1]:.3f} |")
      lines.append("")
      for i, (quantity, unit) in enumerate((("position", "mm"), ("rotation", "deg"))):
        sentence = ordering_verdict(f"Table 6 {quantity} RMSE", {n: SEED_TABLE6[n][i] for n in rows},
                                    {n: v[n][f"{quantity}_{unit}"]["rmse"] for n in rows})
        verdicts[f"table6_{quantity}"] = sentence
        lines += [sentence, ""]
  m = results.get("mimictouch")
  if m:
    e = m["evaluations"]
    lines += ["## MimicTouch (seed 000)", "",
              f"{m['database_episodes']} database episodes, {m['test_sequences']} unseen test "
              "sequences. VINN (k = 5) over per-input normalised (max pairwise distance 1) BYOL "
              "tactile, BYOL-A audio and pose inputs. \"Current states\": the pose the hand reaches "
              "when the generated actions replace the recorded ones, with the recorded sensors. "
              "Noise (appendix H): ±3 cm on the pose, N(0, 100) on image pixels, N(0, 0.4) on "
              "audio mapped to [0, 1], as observation noise. MSE: per-step squared error of "
              "actions normalised by the database's RMS translation and rotation lengths, "
              "averaged over steps, then mean ± std over sequences.", ""]
    lines += [f"Note: {n}." for n in m["notes"]] + ([""] if m["notes"] else [])
    rows = [mode for mode in MODES if f"tactile_audio/{mode}" in e]
    if rows:
      lines += ["### Table 1 (T + A)", "", "| States | Noise | MSE (sim) | MSE (seed) |", "|---|---|---|---|"]
      for mode in rows:
        r = e[f"tactile_audio/{mode}"]
        lines.append(f"| {LABELS[mode]} | {'yes' if MODES[mode][1] else 'no'} | "
                     f"{r['mse_mean']:.4f} ± {r['mse_std']:.4f} | {SEED_TABLE1[mode]:.2f} |")
      sentence = ordering_verdict("Table 1 MSE", {mode: SEED_TABLE1[mode] for mode in rows},
                                  {mode: e[f"tactile_audio/{mode}"]["mse_mean"] for mode in rows})
      verdicts["table1"] = sentence
      lines += ["", sentence, ""]
    rows = [n for n in MIMICTOUCH_VARIANTS if f"{n}/current_noise" in e]
    if rows:
      lines += ["### Table 2 (current states + noise)", "", "| Model | MSE (sim) | MSE (seed) |", "|---|---|---|"]
      for n in rows:
        r = e[f"{n}/current_noise"]
        lines.append(f"| {LABELS[n]} | {r['mse_mean']:.4f} ± {r['mse_std']:.4f} | {SEED_TABLE2[n]:.2f} |")
      sentence = ordering_verdict("Table 2 MSE", {n: SEED_TABLE2[n] for n in rows},
                                  {n: e[f"{n}/current_noise"]["mse_mean"] for n in rows})
      verdicts["table2"] = sentence
      lines += ["", sentence, ""]
  lines += ["## Stage times", "", "| stage | seconds |", "|---|---|"]
  lines += [f"| {k} | {s:.1f} |" for k, s in results["stages"].items()]
  return "\n".join(lines) + "\n"


def plot_cdfs(errors: dict, workdir: str) -> list[str]:
  """cdf_position.png and cdf_rotation.png of Table 5's variants (seed 001, Figure 4)."""
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  paths = []
  for j, (quantity, unit) in enumerate((("position", "mm"), ("rotation", "deg"))):
    fig, ax = plt.subplots(figsize=(5, 4))
    for name, marker in zip(("naive", "no_masking", "full"), ("o", "s", "^")):
      if name in errors:
        x = np.sort(errors[name][j])
        y = np.arange(1, len(x) + 1) / len(x)
        ax.plot(x, y, marker=marker, markevery=max(1, len(x) // 10), label=LABELS[name])
    ax.set_xlabel(f"Δ {quantity} error [{unit}]")
    ax.set_ylabel("cumulative fraction of query steps")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path = os.path.join(workdir, f"cdf_{quantity}.png")
    fig.savefig(path, dpi=100)
    plt.close(fig)
    paths.append(path)
  return paths


def evaluate(config: config_dict.ConfigDict) -> dict:
  """Run every selected variant; write results.json, report.md and the CDF plots into
  `config.workdir`; return the results."""
  t0 = time.perf_counter()
  tameso_names, mimictouch_names = parse_variants(config.variants)
  os.makedirs(config.workdir, exist_ok=True)
  with open(os.path.join(config.workdir, "config.json"), "w") as f:
    json.dump(config.to_dict(), f, indent=2, default=list)
  timings = {}
  results = {"device": f"{jax.devices()[0].platform} ({os.cpu_count()} cores)", "stages": timings}
  errors = {}
  if tameso_names:
    results["tameso"] = evaluate_tameso(config, tameso_names, timings)
    errors = results["tameso"].pop("errors")
  if mimictouch_names:
    results["mimictouch"] = evaluate_mimictouch(config, mimictouch_names, timings)
  results["seconds"] = time.perf_counter() - t0
  report = build_report(results)
  if any(n in errors for n in ("naive", "no_masking", "full")):
    results["plots"] = [os.path.basename(p) for p in plot_cdfs(errors, config.workdir)]
  with open(os.path.join(config.workdir, "report.md"), "w") as f:
    f.write(report)
  with open(os.path.join(config.workdir, "results.json"), "w") as f:
    json.dump(results, f, indent=2)
  print(f"[eval_retrieval] wrote {config.workdir}/report.md and results.json "
        f"({results['seconds']:.0f} s in all)")
  for sentence in results["verdicts"].values():
    print(f"[eval_retrieval] {sentence}")
  return results


def main(argv):
  del argv
  from absl import logging
  logging.set_verbosity(logging.WARNING)   # orbax logs every checkpoint write at INFO
  evaluate(_CONFIG.value)


if __name__ == "__main__":
  from absl import app
  from ml_collections import config_flags
  _CONFIG = config_flags.DEFINE_config_file("config", "configs/eval_retrieval.py")
  app.run(main)
