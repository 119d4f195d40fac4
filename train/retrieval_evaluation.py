"""The stages of `train.eval_retrieval`, offline retrieval evaluation in simulation.

TaMeSo-bot (seed 001, Tables 5-7): the episodes are split 80/20 as `train.masked_encoder`
splits them; the 80% are the database, every step of the 20% a query; k = 1 retrieval;
the error of the retrieved action is split into delta position (mm) and delta rotation
(deg). MimicTouch (seed 000, Tables 1-2): VINN (k = 5) over BYOL tactile, BYOL-A audio
and pose features, per-input normalised, rolled out along unseen sequences in three
modes; MSE of normalised actions. Every trained encoder has its own run directory under
`<workdir>/encoders/`, so a rerun resumes or skips it, and every finished TaMeSo-bot
variant its result under `<workdir>/variants/`, which a rerun on the same data and
settings reuses instead of retrieving again.
"""

import hashlib
import json
import os
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from ml_collections import config_dict

from configs import byol_tactile as byol_config_file
from configs import masked_encoder as masked_config_file
from core import files as atomic_files
from mjx_tactile.datasets import episodes as episode_files
from mjx_tactile.datasets import manifest
from mjx_tactile.datasets import windows as window_files
from mjx_tactile.eval_noise import EvalNoise, add_eval_noise
from models import byol, retrieval, retrieval_eval, trajectory_windows
from models import masked_trajectory_encoder as mte
from train import byol as byol_job
from train import masked_encoder as masked_job
from train import peg_memory
from train.stage_timer import stage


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

# -- configuration and data checks ------------------------------------------------------

def parse_variants(spec: str) -> tuple[list[str], list[str]]:
  """(TaMeSo-bot variants, MimicTouch variants) named by `config.variants`."""
  names = list(TAMESO_VARIANTS) + list(MIMICTOUCH_VARIANTS)
  chosen = names if spec.strip() == "all" else [s.strip() for s in spec.split(",") if s.strip()]
  unknown = [s for s in chosen if s not in names]
  if unknown or not chosen:
    raise ValueError(f"config.variants: unknown variant(s) {unknown or [spec]}; valid names are "
                     f"'all' or a comma-separated list of {names}")
  return ([n for n in TAMESO_VARIANTS if n in chosen],
          [n for n in MIMICTOUCH_VARIANTS if n in chosen])


def tameso_window(config, name: str) -> int:
  return TAMESO_VARIANTS[name].window or config.tameso.window


def _demonstrations(config, section: str, audio: bool = False):
  """(episode files, arrays, attributes, a description) of `config.<section>.demos`,
  generated when absent and checked as `train.peg_memory.ensure_demos` checks a memory
  (episodes, embodiment, demonstrator, peg, wrist); MimicTouch's are recorded with seed
  `seed + 1`. Errors name the section."""
  s = config[section]
  view = config_dict.create(seed=config.seed + (1 if section == "mimictouch" else 0), demos=s.demos,
                            env=config_dict.create(soft_wrist=s.get("soft_wrist", False)))
  try:
    peg_memory.ensure_demos(view, audio, progress=config.progress, job="eval_retrieval")
  except (FileNotFoundError, ValueError) as e:
    raise type(e)(f"config.{section}: {e}") from None
  directories = peg_memory.dataset_dirs(view)
  if section == "tameso":
    # the encoders read `demos.dir` whole (masked_encoder.dataset_files): it must hold
    # exactly the datasets the config names
    found = manifest.dataset_directories(s.demos.dir, "python -m mjx_tactile.demos")
    extra = sorted(set(map(os.path.abspath, found)) - set(map(os.path.abspath, directories)))
    if extra:
      raise ValueError(f"config.tameso.demos.dir: {s.demos.dir} also holds {extra}, which "
                       f"demos.peg_sizes {tuple(s.demos.peg_sizes)} does not name; move them "
                       "or set demos.dir to a directory of these pegs only")
    files = masked_job.dataset_files(s.demos.dir)
  else:
    files = manifest.check_dataset(directories[0])
  if len(files) < 2:
    raise ValueError(f"config.{section}.demos: {s.demos.dir} holds {len(files)} episode(s); a "
                     "database and queries need at least 2")
  read = [episode_files.read_episode(f) for f in files]
  d, where = s.demos, ", ".join(directories)
  if all(manifest.read_plan(directory) for directory in directories):
    described = (f"{d.demonstrator} demonstrations on the {d.embodiment} ({where}): "
                 + peg_memory.memory_distribution(view))
  else:
    described = f"the episodes in {where} (no generation plan: not made by mjx_tactile.demos)"
  return files, [a for a, _ in read], [at for _, at in read], described


def _action_scale(files: list[str], attrs: list[dict]) -> tuple[float, float]:
  """(position m, rotation rad) per unit action, the same in every episode."""
  scales = [(float(a["config"]["env"]["action_scale"]["position"]),
             float(a["config"]["env"]["action_scale"]["rotation"])) for a in attrs]
  for path, scale in zip(files, scales):
    if scale != scales[0]:
      raise ValueError(f"{path}: action_scale {scale} differs from {files[0]}'s {scales[0]}; "
                       "the datasets of one evaluation need one action scale")
  return scales[0]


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
                     f"({len(files)} episodes in {config.mimictouch.demos.dir}), got {t}")
  return need


# -- TaMeSo-bot: encoders ---------------------------------------------------------------

def encoder_config(config, name: str) -> config_dict.ConfigDict:
  """The `train.masked_encoder` config of a TaMeSo-bot variant."""
  t = config.tameso
  variant = TAMESO_VARIANTS[name]
  cfg = masked_config_file.get_config()
  cfg.data_dir, cfg.pad, cfg.seed = t.demos.dir, t.pad, config.seed
  cfg.workdir = os.path.join(config.workdir, "encoders", name)
  cfg.train_fraction, cfg.learning_rate, cfg.batch_size, cfg.epochs = (
      t.train_fraction, t.learning_rate, t.batch_size, t.epochs)
  cfg.log_every, cfg.validate_every, cfg.checkpoint_every, cfg.keep_checkpoints = (
      t.log_every, t.validate_every, t.checkpoint_every, t.keep_checkpoints)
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


def _summary(errors) -> dict[str, float]:
  return {k: float(v) for k, v in retrieval_eval.error_summary(errors).items()}


# -- TaMeSo-bot: stored variant results -------------------------------------------------

VARIANT_RESULTS = "variants"   # <workdir>/variants/tameso_<name>.json (+ .npz: the errors)


def data_fingerprint(episodes: list[dict]) -> str:
  """sha1 over every array of `episodes` (name, dtype, shape and bytes, names sorted): a
  stored result is reused only on the data it was computed from."""
  digest = hashlib.sha1()
  for episode in episodes:
    for name in sorted(episode):
      a = np.ascontiguousarray(episode[name])
      digest.update(f"{name}|{a.dtype}|{a.shape}|".encode())
      digest.update(a.tobytes())
  return digest.hexdigest()


def variant_key(config, name: str, fingerprint: str, database_files: list[str],
                query_files: list[str]) -> dict:
  """What a TaMeSo-bot variant's result depends on, as plain JSON: the data, the split, the
  window and padding, and (for a trained one) the encoder's config but its paths."""
  variant = TAMESO_VARIANTS[name]
  key = {"data": fingerprint, "database": [os.path.basename(f) for f in database_files],
         "queries": [os.path.basename(f) for f in query_files],
         "window": tameso_window(config, name), "pad": config.tameso.pad, "kind": variant.kind}
  if variant.kind != "naive":
    encoder = encoder_config(config, name).to_dict()
    for path_field in ("workdir", "data_dir"):
      encoder.pop(path_field, None)
    key["encoder"] = encoder
  return json.loads(json.dumps(key, default=list))


def _variant_paths(config, name: str) -> tuple[str, str]:
  base = os.path.join(config.workdir, VARIANT_RESULTS, f"tameso_{name}")
  return base + ".json", base + ".npz"


def stored_variant(config, name: str, key: dict):
  """(result, (position errors, rotation errors)) stored for `name` under `key`, or None
  when there is none or it was computed on other data or settings."""
  json_path, npz_path = _variant_paths(config, name)
  if not (os.path.exists(json_path) and os.path.exists(npz_path)):
    return None
  stored = atomic_files.read_json(json_path)
  if stored.get("key") != key:
    return None
  with np.load(npz_path) as errors:
    return stored["result"], (errors["position"], errors["rotation"])


def store_variant(config, name: str, key: dict, result: dict, errors) -> None:
  """Writes `name`'s result and errors atomically, the errors first: a result file always
  has its errors beside it."""
  json_path, npz_path = _variant_paths(config, name)
  with atomic_files.atomic_path(npz_path) as tmp:
    with open(tmp, "wb") as f:
      np.savez(f, position=np.asarray(errors[0]), rotation=np.asarray(errors[1]))
  atomic_files.write_json(json_path, {"key": key, "result": result}, indent=2)


def evaluate_tameso(config, names: list[str], timings: dict, on_variant=None) -> dict:
  """Seed 001 Tables 5-7: per variant, errors of k = 1 retrieval for every query step.
  A variant stored under `<workdir>/variants/` for the same data and settings is reused;
  `on_variant(out)`, if given, is called after each variant with the results so far."""
  t = config.tameso
  files, arrays, attrs, described = _demonstrations(config, "tameso")
  _check_tameso_data(config, names, files, arrays)
  database_files, query_files = masked_job.split_episodes(files, t.train_fraction, config.seed)
  # poses relative to each episode's hole, as the encoders' training windows have them
  by_file = {f: window_files.hole_relative(a, at) for f, a, at in zip(files, arrays, attrs)}
  database = [by_file[f] for f in database_files]
  queries = [by_file[f] for f in query_files]
  position_scale, rotation_scale = _action_scale(files, attrs)
  out = {"demonstrations": described,
         "database_episodes": len(database), "query_episodes": len(queries),
         "action_scale": {"position_m": position_scale, "rotation_rad": rotation_scale},
         "rotation_commanded": bool(any(np.any(a["action"][:, 3:] != 0) for a in arrays)),
         "variants": {}, "errors": {}}
  # predictions without retrieval, over the same query steps as every variant's (each H
  # makes a window at every step)
  q_pairs = retrieval_eval.every_step_windows(queries, 2, t.pad)
  database_actions = np.concatenate([e["action"] for e in database]).astype(np.float32)
  out["references"] = {
      ref: {"position_mm": _summary(retrieval_eval.action_errors(
          jnp.asarray(prediction), jnp.asarray(q_pairs["target"]), position_scale,
          rotation_scale)[0])}
      for ref, prediction in retrieval_eval.reference_predictions(database_actions,
                                                                  q_pairs).items()}
  print("[eval_retrieval] references without retrieval: " + ", ".join(
      f"{ref} {v['position_mm']['rmse']:.3f} mm" for ref, v in out["references"].items()))
  fingerprint = data_fingerprint(database + queries)
  for name in names:
    variant = TAMESO_VARIANTS[name]
    h = tameso_window(config, name)
    cfg = encoder_config(config, name)
    key = variant_key(config, name, fingerprint, database_files, query_files)
    stored = stored_variant(config, name, key)
    if stored is not None:
      print(f"[eval_retrieval] tameso/{name}: kept the result in "
            f"{_variant_paths(config, name)[0]}, computed on the same data and settings "
            "(delete it to compute it again)")
    else:
      what = {"naive": f"naive concatenation of H = {h} windows (no training)",
              "autoencoder": f"train the unmasked autoencoder (H = {h}) into {cfg.workdir}, "
                             "then retrieve",
              "masked": f"train the masked encoder (H = {h}, w = ({cfg.model.w_ft}, "
                        f"{cfg.model.w_arm}, {cfg.model.w_grip})) into {cfg.workdir}, then "
                        "retrieve"}[variant.kind]
      with stage("eval_retrieval", f"tameso/{name}", timings, what=what):
        stored = _retrieve(config, name, cfg, database, queries, database_files,
                           (position_scale, rotation_scale))
      store_variant(config, name, key, *stored)
    out["variants"][name], out["errors"][name] = stored
    _print_variant(name, out["variants"][name])
    if on_variant:
      on_variant(out)
  return out


def _retrieve(config, name: str, cfg, database: list[dict], queries: list[dict],
              database_files: list[str], scales: tuple[float, float]):
  """(result, (position errors [Q], rotation errors [Q])) of TaMeSo-bot variant `name`:
  its encoder (`cfg`, trained or resumed; none for naive) over every step of the database
  and the queries, k = 1 retrieval."""
  t, variant = config.tameso, TAMESO_VARIANTS[name]
  h = tameso_window(config, name)
  db_windows = retrieval_eval.every_step_windows(database, h, t.pad)
  q_windows = retrieval_eval.every_step_windows(queries, h, t.pad)
  db_index, q_index = np.arange(len(db_windows["step"])), np.arange(len(q_windows["step"]))
  training = None
  if variant.kind == "naive":
    fn = jax.jit(lambda _, batch: retrieval_eval.naive_features(batch))
    params = None
    stats = trajectory_windows.normaliser(window_files.load_windows(database_files, h, t.pad))
  else:
    training, _ = masked_job.train_and_evaluate(cfg, progress=config.progress)
    model = mte.from_config(cfg.model)
    fn = jax.jit(lambda p, batch: mte.represent(model, p, batch))
    params, stats = masked_job.load_trained(cfg.workdir)
  keys = _encode(fn, params, db_windows, db_index, stats)
  query = _encode(fn, params, q_windows, q_index, stats)
  predicted = retrieval_eval.nearest_action(jnp.asarray(query), jnp.asarray(keys),
                                            jnp.asarray(db_windows["target"]))
  position, rotation = retrieval_eval.action_errors(
      predicted, jnp.asarray(q_windows["target"]), *scales)
  result = {"window": h, "weights": [cfg.model.w_ft, cfg.model.w_arm, cfg.model.w_grip],
            "kind": variant.kind, "feature_dim": int(keys.shape[1]),
            "query_steps": int(len(q_index)), "database_steps": int(len(db_index)),
            "training": training, "position_mm": _summary(position),
            "rotation_deg": _summary(rotation)}
  return result, (np.asarray(position), np.asarray(rotation))


def _print_variant(name: str, result: dict) -> None:
  p, r = result["position_mm"], result["rotation_deg"]
  print(f"[eval_retrieval]   {name}: position RMSE {p['rmse']:.3f} mm (std {p['std']:.3f}), "
        f"p50 {p['p50']:.3f}, p95 {p['p95']:.3f}; rotation RMSE {r['rmse']:.4f} deg")


# -- MimicTouch -------------------------------------------------------------------------

def _byol_config(config, modality: str, data_dir: str) -> config_dict.ConfigDict:
  b = config.mimictouch.byol
  cfg = byol_config_file.get_config()
  cfg.modality, cfg.data_dir, cfg.pad = modality, data_dir, config.mimictouch.pad
  cfg.seed = config.seed
  cfg.workdir = os.path.join(config.workdir, "encoders", f"byol_{modality}")
  cfg.model = config_dict.ConfigDict(b.model.to_dict())
  cfg.epochs, cfg.batch_size, cfg.learning_rate = b.epochs, b.batch_size, b.learning_rate
  cfg.log_every, cfg.checkpoint_every, cfg.keep_checkpoints = (
      b.log_every, b.checkpoint_every, b.keep_checkpoints)
  return cfg


def _link_database(files: list[str], directory: str) -> str:
  """A directory of links to the database episodes, with their manifest, so that the BYOL
  encoders never see the unseen test sequences."""
  os.makedirs(directory, exist_ok=True)
  wanted = {os.path.basename(f): os.path.abspath(f) for f in files}
  for name in os.listdir(directory):
    if name not in wanted:
      os.remove(os.path.join(directory, name))
  for name, target in wanted.items():
    link = os.path.join(directory, name)
    if not os.path.lexists(link):
      os.symlink(target, link)
  # the linked subset is a dataset of its own: BYOL's loader checks its manifest first
  manifest.write_manifest(directory, [os.path.join(directory, n) for n in sorted(wanted)])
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


def pose_noise(noise: EvalNoise):
  """`retrieval_eval.rollout`'s `pose_noise`: appendix H's position noise on the hand pose."""
  return lambda pose, rng: add_eval_noise({"ee_pose": pose}, rng, noise,
                                          pose_keys=("ee_pose",))["ee_pose"]


def _input_scale(raw_database: np.ndarray, features: np.ndarray) -> float:
  """MimicTouch's per-input scale, 1 / (max pairwise feature distance) over the database;
  0 for an input that is constant over the database (it cannot tell rows apart)."""
  if np.ptp(raw_database.reshape(len(raw_database), -1), axis=0).max() == 0:
    return 0.0
  return float(retrieval.input_scales([jnp.asarray(features)])[0])


def evaluate_mimictouch(config, names: list[str], timings: dict) -> dict:
  """Seed 000 Tables 1-2: VINN rollouts along unseen sequences, normalised action MSE."""
  m = config.mimictouch
  files, arrays, attrs, described = _demonstrations(config, "mimictouch", audio=True)
  need = _check_mimictouch_data(config, names, files, arrays)
  order = np.random.default_rng(config.seed).permutation(len(files))
  test_ids = sorted(order[:m.test_sequences])
  db_ids = sorted(order[m.test_sequences:])
  image_key, audio_key = f"observations/tactile_image/{m.pad}", "observations/audio"
  out = {"demonstrations": described,
         "database_episodes": len(db_ids), "test_sequences": len(test_ids),
         "test_files": [os.path.basename(files[i]) for i in test_ids], "training": {}, "notes": []}
  db = [arrays[i] for i in db_ids]
  test = [arrays[i] for i in test_ids]
  pose_db = np.concatenate([a["observations/ee_pose"] for a in db])
  db_dir = _link_database([files[i] for i in db_ids],
                          os.path.join(config.workdir, "mimictouch_database"))
  noise = EvalNoise(position=m.noise.position, image_sigma=m.noise.image_sigma,
                    audio_sigma=m.noise.audio_sigma)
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
      features["test"][modality] = features["noisy"][modality] = np.zeros(valid.shape + (1,),
                                                                          np.float32)
      scales[modality] = 0.0
      continue
    cfg = _byol_config(config, modality, db_dir)
    with stage("eval_retrieval", f"mimictouch/byol_{modality}", timings,
               what=f"train BYOL{'-A' if modality == 'audio' else ''} on the {len(db_ids)} "
                    f"database episodes into {cfg.workdir}, then embed"):
      training, _ = byol_job.train_and_evaluate(cfg, progress=config.progress)
      params, stats = byol_job.load_trained(cfg.workdir)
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
        mean, std = float(stats.mean), float(stats.std)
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
      tactile=jnp.asarray(features["test"]["tactile"]),
      audio=jnp.asarray(features["test"]["audio"]),
      noisy_tactile=jnp.asarray(features["noisy"]["tactile"]),
      noisy_audio=jnp.asarray(features["noisy"]["audio"]), pose=jnp.asarray(pose_test),
      action=jnp.asarray(action_test), valid=jnp.asarray(valid))
  position_scale, rotation_scale = _action_scale(files, attrs)
  action_scale = jnp.asarray([position_scale] * 3 + [rotation_scale] * 3, jnp.float32)
  with stage("eval_retrieval", "mimictouch/rollouts", timings,
             what=f"VINN (k = {m.k}) rollouts of {len(test_ids)} sequences x "
                  f"{len(evaluations)} modes, one jitted vmap over both"):
    run = jax.jit(lambda d, s, md, r: retrieval_eval.rollouts(d, s, md, action_scale, r, m.k,
                                                              pose_noise(noise)))
    actions = run(database, sequences, modes, k_rollout)
    mse = np.asarray(retrieval_eval.sequence_mse(
        actions, sequences.action[None], sequences.valid[None],
        retrieval_eval.action_normaliser(database.action)))
  out["evaluations"] = {
      name: {"variant": v, "mode": mode, "mse_mean": float(mse[i].mean()),
             "mse_std": float(mse[i].std()), "per_sequence": mse[i].tolist()}
      for i, (name, v, mode) in enumerate(evaluations)}
  for name, e in out["evaluations"].items():
    print(f"[eval_retrieval]   {name}: MSE {e['mse_mean']:.4f} +- {e['mse_std']:.4f}")
  return out


