"""The main job: residual PPO over a frozen nearest-neighbour prior (MimicTouch app. E).

  python -m train.residual --config=configs/residual.py [--config.ppo.num_timesteps=40000]
  python -m train.residual --config=configs/residual.py:gpu      # the one-GPU run
  python -m train.residual --config=configs/residual.py --resume

Stages, each timed: demonstrations on the demonstrator embodiment (generated when
absent) -> a frozen retrieval prior (VINN or random-of-k over robot-rate, retargeted
steps) -> brax PPO per variant (prior alone, PPO from scratch, residuals per reward and
modality) -> evaluation on the robot under seen and unseen conditions -> report.md,
plots and a rendered video in `workdir`.

Checkpoints and resume: each PPO run saves (normalizer, policy, value) params and its
env-step count with orbax after every one of its `num_evals` iterations, and on Ctrl-C
(the latest iteration's). `--resume` restores them and trains the remaining env steps.
brax's restore is a warm start: the params are exact, but Adam's moments restart from
zero and the env and sampling keys differ from an uninterrupted run. Finished variants
are not retrained. A non-finite loss or params stops the run; the last good checkpoint
stays.
"""

import functools
import json
import math
import os
import sys
import time

from train import headless_gl

headless_gl.choose_mujoco_gl()   # before mujoco is imported

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp
from ml_collections import config_dict
from tqdm import tqdm

from mjx_tactile import envs
from mjx_tactile.datasets import episodes as episode_files
from mjx_tactile.datasets import retarget
from mjx_tactile.envs import residual_task
from mjx_tactile.envs import training as training_wrappers
from mjx_tactile.envs.peg_insertion import RUNTIME_RANDOMIZATION
from models import encoder_prior
from models import masked_trajectory_encoder as mte
from models import retrieval_prior
from train import brax_compat
from train import residual_report
from train import run_directory
from train.residual_report import wilson_interval

FIXED_KEYS = ("seed", "env", "task", "prior", "ppo", "demos.embodiment")


def stage(name: str):
  """Print what a stage does and how long it took."""
  def wrap(fn):
    @functools.wraps(fn)
    def run(*args, **kwargs):
      print(f"[residual] {name} ...", flush=True)
      t0 = time.perf_counter()
      out = fn(*args, **kwargs)
      print(f"[residual] {name}: done in {time.perf_counter() - t0:.1f} s", flush=True)
      return out
    return run
  return wrap


# -- configuration -------------------------------------------------------------------

def parse_variant(name: str) -> dict:
  """'prior' (the T prior), 'prior_<A|TA>' (the prior retrieving on that modality), 'ppo',
  or 'residual_<task|expert|hybrid>[_<T|A|TA>]'."""
  if name in ("prior", "ppo"):
    return {"kind": name, "scheme": "task", "modality": "T"}
  parts = name.split("_")
  modality = {"T": "T", "A": "A", "TA": "T+A"}
  if len(parts) == 2 and parts[0] == "prior" and parts[1] in ("A", "TA"):
    return {"kind": "prior", "scheme": "task", "modality": modality[parts[1]]}
  if (len(parts) in (2, 3) and parts[0] == "residual" and parts[1] in residual_task.REWARD_SCHEMES
      and (len(parts) == 2 or parts[2] in modality)):
    return {"kind": "residual", "scheme": parts[1],
            "modality": modality[parts[2]] if len(parts) == 3 else "T"}
  raise ValueError(f"unknown variant {name!r}: use 'prior', prior_<A|TA>, 'ppo' or "
                   f"residual_<scheme>[_<modality>] with scheme in "
                   f"{residual_task.REWARD_SCHEMES} and modality in T, A, TA")


def env_overrides(cfg: config_dict.ConfigDict, condition: dict | None = None,
                  audio: bool = False) -> dict:
  e = cfg.env
  out = {"ctrl_dt": e.ctrl_dt, "episode_length": e.episode_length, "scene.timestep": e.timestep,
         "action_scale.position": e.action_scale, "audio": bool(e.audio or audio)}
  return {**out, **(condition or {})}


def check_override_keys(argv: list[str], config: config_dict.ConfigDict) -> None:
  """Refuse `--config.a.b=v` for a key the config lacks, listing the valid keys."""
  for arg in argv:
    if not arg.startswith("--config."):
      continue
    path = arg[len("--config."):].split("=", 1)[0].split(".")
    node = config
    for i, key in enumerate(path):
      if not isinstance(node, config_dict.ConfigDict) or key not in node:
        where = ".".join(path[:i]) or "config"
        valid = sorted(node.keys()) if isinstance(node, config_dict.ConfigDict) else []
        raise SystemExit(f"unknown config key {'.'.join(path)!r}: {where} has keys {valid}")
      node = node[key]


# -- stages ----------------------------------------------------------------------------

@stage("demonstrations")
def ensure_demos(cfg: config_dict.ConfigDict, audio: bool, progress: bool = True) -> str:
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
  return command


@stage("retrieval prior")
def build_prior(cfg: config_dict.ConfigDict, base, modality: str, command: str):
  demos = retarget.load_robot_rate(cfg.demos.dir, base.config.ctrl_dt,
                                   base.config.action_scale.position)
  if modality in ("A", "T+A") and demos.audio is None:
    raise ValueError(f"{cfg.demos.dir} holds no audio, which modality {modality!r} needs; "
                     f"record it with: {command.split(' --set')[0]} --set audio=true "
                     "(into a new directory)")
  steps = retrieval_prior.memory_steps(demos)
  encoder = None
  if cfg.prior.encoder == "masked_trajectory":
    encoder = train_encoder(cfg, demos, base.config.ctrl_dt)
    windows = encoder_prior.memory_windows(demos, encoder.window, encoder.pad)
    encode = jax.jit(encoder.encode)
    steps["encoder"] = np.concatenate([
        np.asarray(encode({k: v[i:i + 256] for k, v in windows.items()}))
        for i in range(0, len(windows["action"]), 256)])
  elif cfg.prior.encoder != "none":
    raise ValueError(f"prior.encoder must be 'none' or 'masked_trajectory', got {cfg.prior.encoder!r}")
  prior = retrieval_prior.RetrievalPrior.create(
      steps, retrieval_prior.inputs_for(modality, encoder is not None),
      k=cfg.prior.k, mode=cfg.prior.mode)
  print(f"[residual] prior: {cfg.prior.mode}, k={cfg.prior.k}, {prior.size} steps from "
        f"{len(demos.length)} successful demonstrations, inputs {prior.names}")
  return prior, demos, encoder


def train_encoder(cfg, demos, ctrl_dt: float):
  """TaMeSo-bot's encoder on the robot-rate demonstrations: trained, resumed, or (when its
  workdir holds a finished run of the same config) loaded. A checkpoint of another
  config is refused by train.masked_encoder, naming the differing keys."""
  from models import trajectory_windows
  from train import masked_encoder

  enc = config_dict.ConfigDict(cfg.prior.encoder_config.to_dict())
  workdir = os.path.abspath(cfg.workdir)
  enc.data_dir = os.path.join(workdir, "robot_rate_demos")
  enc.workdir = enc.workdir or os.path.join(workdir, "encoder")
  if enc.model.window > cfg.task.history:
    raise ValueError(f"prior.encoder_config.model.window ({enc.model.window}) must be <= "
                     f"task.history ({cfg.task.history})")
  if not (os.path.isdir(enc.data_dir) and episode_files.episode_files(enc.data_dir)):
    encoder_prior.write_robot_rate_dataset(demos, enc.data_dir, 1.0 / ctrl_dt)
  print(f"[residual] masked trajectory encoder in {enc.workdir} (data {enc.data_dir})")
  _, state = masked_encoder.train_and_evaluate(enc, enc.workdir, progress=True)
  files = episode_files.episode_files(enc.data_dir)
  train_files, _ = masked_encoder._split(files, enc.train_fraction, enc.seed)
  stats = trajectory_windows.normaliser(
      window_files.load_windows(train_files, enc.model.window, enc.pad))
  return encoder_prior.WindowEncoder(
      params=state.params, mean={k: jnp.asarray(stats[k][0]) for k in encoder_prior.STREAMS},
      std={k: jnp.asarray(stats[k][1]) for k in encoder_prior.STREAMS},
      model=mte.from_config(enc.model), pad=list(retarget.PADS).index(enc.pad),
      window=enc.model.window)


def task_config(cfg: config_dict.ConfigDict, variant: dict) -> config_dict.ConfigDict:
  task = config_dict.ConfigDict(cfg.task.to_dict())
  task.reward.scheme = variant["scheme"]
  task.modality = variant["modality"]
  # the PPO baseline keeps the prior fields in its observation, zeroed by prior_gain 0,
  # so that every variant of a modality shares one observation layout and one evaluator
  return task


def network_factory(cfg: config_dict.ConfigDict):
  from brax.training.agents.ppo import networks as ppo_networks
  p = cfg.ppo
  return functools.partial(
      ppo_networks.make_ppo_networks, policy_hidden_layer_sizes=tuple(p.policy_hidden),
      value_hidden_layer_sizes=tuple(p.value_hidden), distribution_type="normal",
      noise_std_type="log", init_noise_std=p.init_noise_std,
      mean_kernel_init_fn=jax.nn.initializers.normal,
      mean_kernel_init_kwargs={"stddev": p.residual_init_scale})


class PPOCheckpoints:
  """orbax checkpoints of (normalizer, policy, value) params and env steps of one run."""

  def __init__(self, directory: str):
    self.directory = os.path.abspath(directory)
    self.manager = ocp.CheckpointManager(
        self.directory, options=ocp.CheckpointManagerOptions(max_to_keep=2, create=True))

  def save(self, env_steps: int, params) -> None:
    leaves = jax.tree.leaves(params)
    if not all(np.isfinite(np.asarray(x)).all() for x in leaves):
      raise FloatingPointError(
          f"params became non-finite at env step {env_steps}; the last good checkpoint "
          f"(step {self.manager.latest_step()}) is kept in {self.directory}")
    self.manager.save(env_steps, args=ocp.args.StandardSave({"params": params}), force=True)
    self.manager.wait_until_finished()

  def latest(self, like):
    step = self.manager.latest_step()
    if step is None:
      return None, 0
    out = self.manager.restore(step, args=ocp.args.StandardRestore({"params": like}))
    return out["params"], int(step)


def init_params(cfg, env, factory):
  """Fresh (normalizer, policy, value) params in brax's layout, for restore templates."""
  from brax.training.acme import running_statistics, specs
  net = factory(env.observation_size, env.action_size,
                preprocess_observations_fn=running_statistics.normalize)
  key_policy, key_value = jax.random.split(jax.random.PRNGKey(cfg.seed))
  normalizer = running_statistics.init_state(specs.Array((env.observation_size,), jnp.float32))
  return net, (normalizer, net.policy_network.init(key_policy), net.value_network.init(key_value))


def train_variant(cfg, name: str, variant: dict, env, workdir: str, resume: bool,
                  progress: bool = True) -> dict:
  """brax PPO on `env` (the residual task, or the prior-free one); returns a summary."""
  from brax.training.agents.ppo import train as ppo

  brax_compat.install()
  p = cfg.ppo
  devices = jax.device_count()   # brax pmaps over every local device of every process
  if p.num_envs % devices:
    raise ValueError(f"ppo.num_envs ({p.num_envs}) must be a multiple of the {devices} devices")
  if (p.batch_size * p.num_minibatches) % p.num_envs:
    raise ValueError(f"ppo.batch_size x ppo.num_minibatches ({p.batch_size} x {p.num_minibatches})"
                     f" must be a multiple of ppo.num_envs ({p.num_envs})")
  run_dir = os.path.join(workdir, "variants", name)
  done_path = os.path.join(run_dir, "done.json")
  if os.path.exists(done_path):
    print(f"[residual] {name}: already trained ({done_path}); skipping")
    with open(done_path) as f:
      return json.load(f)
  os.makedirs(run_dir, exist_ok=True)
  checkpoints = PPOCheckpoints(os.path.join(run_dir, "checkpoints"))
  factory = network_factory(cfg)
  _, template = init_params(cfg, env, factory)
  restore, steps_done = None, 0
  if checkpoints.manager.latest_step() is not None:
    if not resume:
      raise SystemExit(f"{run_dir} holds a checkpoint; pass --resume to continue it, or use "
                       "another --config.workdir")
    restore, steps_done = checkpoints.latest(template)
    print(f"[residual] {name}: resuming from env step {steps_done} (warm start: params exact, "
          "fresh optimizer state)")
  # brax trains whole iterations of `per_iteration` env steps; a resume keeps that size
  # (and so the compiled program) and runs just the iterations that are left
  per_training_step = p.batch_size * p.unroll_length * p.num_minibatches
  per_iteration = math.ceil(p.num_timesteps / (max(p.num_evals - 1, 1) * per_training_step)
                            ) * per_training_step
  iterations_left = max(1, math.ceil((p.num_timesteps - steps_done) / per_iteration))
  remaining = iterations_left * per_iteration
  csv_path = os.path.join(run_dir, "metrics.csv")
  from tensorboardX import SummaryWriter
  tb = SummaryWriter(os.path.join(run_dir, "tensorboard"))
  bar = tqdm(total=steps_done + remaining, initial=steps_done, desc=f"PPO {name}", unit="step",
             disable=not progress)
  latest = {"params": restore, "steps": steps_done, "sps": []}
  t0 = time.perf_counter()

  def progress_fn(step, metrics):
    total = steps_done + int(step)
    row = {k: float(v) for k, v in metrics.items() if np.ndim(v) == 0}
    bad = [k for k, v in row.items() if ("loss" in k or "reward" in k) and not math.isfinite(v)]
    if bad:
      raise FloatingPointError(f"{name}: {bad} became non-finite at env step {total}; the last "
                               f"good checkpoint (step {checkpoints.manager.latest_step()}) is "
                               f"kept in {checkpoints.directory}")
    for k, v in row.items():
      tb.add_scalar(k, v, total)
    if "training/sps" in row:
      latest["sps"].append(row["training/sps"])
    if "episode/success" not in row:
      return
    new = not os.path.exists(csv_path)
    with open(csv_path, "a") as f:
      if new:
        f.write("env_steps,seconds,success,sum_reward,length,safety_stop\n")
      f.write(f"{total},{time.perf_counter() - t0:.2f},{row['episode/success']},"
              f"{row.get('episode/sum_reward', float('nan'))},{row.get('episode/length', float('nan'))},"
              f"{row.get('episode/safety_stop', float('nan'))}\n")
    bar.update(total - bar.n)
    bar.set_postfix(success=f"{row['episode/success']:.2f}")

  def params_fn(step, make_policy, params):
    del make_policy
    if int(step) == 0 and restore is not None:
      # brax hands back the params it starts from: a resume must start from the checkpoint
      latest["start_exact"] = all(np.array_equal(np.asarray(a), np.asarray(b)) for a, b in
                                  zip(jax.tree.leaves(params), jax.tree.leaves(restore)))
    latest["params"], latest["steps"] = params, steps_done + int(step)
    if int(step) > 0:
      checkpoints.save(latest["steps"], params)

  episode_length = cfg.env.episode_length
  try:
    _, params, _ = ppo.train(
        environment=env, num_timesteps=remaining, episode_length=episode_length,
        wrap_env_fn=training_wrappers.wrap_for_training, num_envs=p.num_envs,
        batch_size=p.batch_size, num_minibatches=p.num_minibatches,
        unroll_length=p.unroll_length, num_updates_per_batch=p.num_updates_per_batch,
        learning_rate=p.learning_rate, entropy_cost=p.entropy_cost, discounting=p.discounting,
        reward_scaling=p.reward_scaling, clipping_epsilon=p.clipping_epsilon,
        max_grad_norm=p.max_grad_norm, normalize_observations=True,
        num_evals=iterations_left + 1, run_evals=False, log_training_metrics=True,
        network_factory=factory, seed=cfg.seed + steps_done, restore_params=restore,
        progress_fn=progress_fn, policy_params_fn=params_fn)
  except KeyboardInterrupt:
    bar.close()
    if latest["params"] is not None and latest["steps"] > 0:
      checkpoints.save(latest["steps"], latest["params"])
      print(f"\n[residual] interrupted: saved {name} at env step {latest['steps']} in "
            f"{checkpoints.directory}; continue with --resume")
    raise
  finally:
    tb.close()
  bar.close()
  total_steps = steps_done + remaining
  if checkpoints.manager.latest_step() != total_steps:
    checkpoints.save(total_steps, params)
  seconds = time.perf_counter() - t0
  # brax's per-iteration rate; the first iteration includes compilation
  steady = latest["sps"][1:] or latest["sps"]
  summary = {"variant": name, "env_steps": int(total_steps), "seconds": seconds,
             "env_steps_per_second": remaining / seconds,
             "env_steps_per_second_after_compile": float(np.median(steady)) if steady else float("nan"),
             "resumed_from": steps_done, "resume_started_from_checkpoint": latest.get("start_exact")}
  tmp = done_path + ".tmp"
  with open(tmp, "w") as f:
    json.dump(summary, f, indent=2)
  os.replace(tmp, done_path)
  return summary


def load_params(cfg, name: str, env, workdir: str):
  factory = network_factory(cfg)
  net, template = init_params(cfg, env, factory)
  params, _ = PPOCheckpoints(os.path.join(workdir, "variants", name, "checkpoints")).latest(template)
  if params is None:
    raise FileNotFoundError(f"variant {name!r} has no checkpoint in {workdir}/variants/{name}")
  return net, params


# -- evaluation ------------------------------------------------------------------------

def make_evaluator(env, net, episode_length: int, ctrl_dt: float, record: int = 0):
  """A jitted `(params, alpha, prior_gain, policy_scale, randomization, keys [E]) ->
  per-episode metrics`: success, time to insert (s; nan if never), peak contact load (N),
  safety stop, blow-up. `randomization` is the base env's runtime randomization (a dict
  of every RUNTIME_RANDOMIZATION key), so conditions of one scene share one compile.
  With `record` > 0 it also returns the qpos [record, T, nq] and hole pose of the first
  `record` episodes for rendering."""
  dist = net.parametric_action_distribution

  def one(params, alpha, gain, policy_scale, randomization, key):
    state = env.reset_with(key, alpha, gain, randomization)

    def body(carry, _):
      state, done, t_success, peak, stopped, blown = carry
      logits = net.policy_network.apply(params[0], params[1], state.obs[None])
      residual = policy_scale * dist.mode(logits)[0]
      nxt = env.step(state, residual)
      step = state.info["step_count"] + 1
      live = ~done
      success = live & (nxt.metrics["success"] > 0)
      t_success = jnp.where(success & ~jnp.isfinite(t_success), step * ctrl_dt, t_success)
      peak = jnp.where(live, jnp.maximum(peak, nxt.metrics["force"]), peak)
      stopped = stopped | (live & (nxt.metrics["safety_stop"] > 0))
      blown = blown | (live & (nxt.metrics["blowup"] > 0))
      done = done | (nxt.done > 0)
      keep = jax.tree.map(lambda a, b: jnp.where(done & ~live, b, a), nxt, state)
      return (keep, done, t_success, peak, stopped, blown), keep.pipeline_state.qpos

    init = (state, jnp.zeros((), bool), jnp.full((), jnp.nan), jnp.zeros(()),
            jnp.zeros((), bool), jnp.zeros((), bool))
    (_, _, t_success, peak, stopped, blown), qpos = jax.lax.scan(
        body, init, None, length=episode_length)
    out = {"success": jnp.isfinite(t_success), "time_to_insert": t_success, "peak_force": peak,
           "safety_stop": stopped, "blowup": blown}
    return out, (qpos, state.pipeline_state.mocap_pos, state.pipeline_state.mocap_quat)

  def run(params, alpha, gain, policy_scale, randomization, keys):
    out, traj = jax.vmap(one, in_axes=(None, None, None, None, None, 0))(
        params, alpha, gain, policy_scale, randomization, keys)
    if record:
      return out, jax.tree.map(lambda x: x[:record], traj)
    return out

  return jax.jit(run)


def strong_types(tree):
  """`tree` without weak types, so that fresh and restored params hit one compilation."""
  return jax.tree.map(lambda x: jnp.asarray(np.asarray(x)) if hasattr(x, "dtype") else x, tree)


def summarise(out: dict) -> dict:
  success = np.asarray(out["success"]).astype(bool)
  n, s = len(success), int(success.sum())
  lo, hi = wilson_interval(s, n)
  times = np.asarray(out["time_to_insert"])[success]
  peak = np.asarray(out["peak_force"])
  return {"episodes": n, "successes": s, "success_rate": s / n, "ci95": [lo, hi],
          "time_to_insert_mean": float(times.mean()) if s else float("nan"),
          "peak_force_mean": float(peak.mean()), "peak_force_max": float(peak.max()),
          "safety_stops": int(np.asarray(out["safety_stop"]).sum()),
          "blowups": int(np.asarray(out["blowup"]).sum())}


def condition_name(condition: dict) -> str:
  parts = [f"peg {condition.get('scene.peg_size', 0.02) * 1000:g} mm"]
  if condition.get("randomization.hole_tilt_max"):
    parts.append(f"tilt {math.degrees(condition['randomization.hole_tilt_max']):g} deg")
  if condition.get("randomization.grasp_misalignment_max"):
    parts.append(f"misalign {math.degrees(condition['randomization.grasp_misalignment_max']):g} deg")
  return ", ".join(parts)


def scene_groups(conditions: list[tuple[str, dict]]) -> list[list[tuple[str, dict]]]:
  """`conditions` grouped by everything but their runtime randomization (the scene they
  build), in first-seen order: one evaluator compile per group."""
  groups: dict = {}
  for split, condition in conditions:
    scene = tuple(sorted((k, v) for k, v in condition.items()
                         if k.removeprefix("randomization.") not in RUNTIME_RANDOMIZATION))
    groups.setdefault(scene, []).append((split, condition))
  return list(groups.values())


@stage("evaluation")
def evaluate_all(cfg, variants: list[str], workdir: str, progress: bool = True) -> dict:
  """Every variant on every seen and unseen condition, on the robot embodiment. Conditions
  that differ only in runtime randomization share one compiled evaluator."""
  ev = cfg.evaluation
  parsed = {v: parse_variant(v) for v in variants}
  results = []
  conditions = ([("seen", dict(c)) for c in ev.seen] + [("unseen", dict(c)) for c in ev.unseen])
  # in the order the variants name them: the video shows the first residual of the list
  modalities = list(dict.fromkeys(p["modality"] for p in parsed.values()))
  keys = jax.random.split(jax.random.PRNGKey(cfg.seed + 10_000), ev.episodes)
  bar = tqdm(total=len(conditions) * len(variants), desc="evaluation", unit="run",
             disable=not progress)
  video = None
  for group in scene_groups(conditions):
    # each condition's own env validates its values (its scene equals the group's)
    runs = [(split, condition, {k: np.float32(v) for k, v in envs.make(
        "PegInsertion", **env_overrides(cfg, condition)).randomization_values().items()})
        for split, condition in group]
    for modality in modalities:
      needs_audio = modality in ("A", "T+A")
      base = envs.make("PegInsertion", **env_overrides(cfg, group[0][1], needs_audio))
      prior, demos, encoder = _PRIORS[modality]
      task = task_config(cfg, {"kind": "residual", "scheme": "task", "modality": modality})
      env = residual_task.build(base, task, prior, demos, encoder=encoder)
      net, fresh = init_params(cfg, env, network_factory(cfg))
      record = cfg.video.episodes if video is None and any(s == "seen" for s, _ in group) else 0
      evaluator = make_evaluator(env, net, cfg.env.episode_length, cfg.env.ctrl_dt, record)
      for split, condition, randomization in runs:
        for name, v in parsed.items():
          if v["modality"] != modality:
            continue
          if v["kind"] == "prior":
            params, alpha, gain, scale = fresh, 0.0, 1.0, 0.0
          elif v["kind"] == "ppo":
            params = load_params(cfg, name, env_for_variant(cfg, v, base), workdir)[1]
            alpha, gain, scale = 1.0, 0.0, 1.0
          else:
            params = load_params(cfg, name, env, workdir)[1]
            alpha, gain, scale = cfg.task.alpha, 1.0, 1.0
          params = strong_types(params)
          outs = []
          for first in range(0, ev.episodes, ev.batch):
            out = evaluator(params, np.float32(alpha), np.float32(gain), np.float32(scale),
                            randomization, keys[first:first + ev.batch])
            if record:
              out, traj = out
              if v["kind"] == "residual" and video is None and split == "seen":
                video = {"variant": name, "condition": condition_name(condition),
                         "traj": jax.device_get(traj), "overrides": env_overrides(cfg, condition)}
            outs.append(jax.device_get(out))
          merged = {k: np.concatenate([o[k] for o in outs]) for k in outs[0]}
          results.append({"variant": name, "split": split, "condition": condition_name(condition),
                          **summarise(merged)})
          tqdm.write(residual_report.result_line(results[-1]))   # as it comes: a run cut short keeps its rows
          bar.update(1)
  bar.close()
  return {"results": in_report_order(results, conditions, variants), "video": video}


def in_report_order(results: list[dict], conditions: list[tuple[str, dict]],
                    variants: list[str]) -> list[dict]:
  """`results` sorted by condition as configured (seen first), then by the variant list,
  whatever order the scene groups and modalities evaluated them in."""
  order = {(split, condition_name(c)): i for i, (split, c) in enumerate(conditions)}
  rank = {name: i for i, name in enumerate(variants)}
  return sorted(results, key=lambda r: (order[(r["split"], r["condition"])], rank[r["variant"]]))


def env_for_variant(cfg, variant: dict, base):
  """The env a variant trains on: the residual task, or the prior-free PPO baseline."""
  prior, demos, encoder = _PRIORS[variant["modality"]]
  task = task_config(cfg, variant)
  if variant["kind"] == "ppo":
    return residual_task.build(base, task, None, demos if task.reward.scheme != "task" else None)
  return residual_task.build(base, task, prior, demos, encoder=encoder)


_PRIORS: dict = {}   # modality -> (RetrievalPrior, RobotRateDemos, WindowEncoder | None)


def run(cfg: config_dict.ConfigDict, resume: bool = False, progress: bool = True) -> dict:
  """The whole pipeline; returns the report's data."""
  t_start = time.perf_counter()
  variants = list(cfg.variants)
  parsed = {v: parse_variant(v) for v in variants}
  workdir = os.path.abspath(cfg.workdir)
  os.makedirs(workdir, exist_ok=True)
  _check_config(cfg, workdir)
  needs_audio = any(p["modality"] in ("A", "T+A") for p in parsed.values())
  command = ensure_demos(cfg, needs_audio, progress)
  base = envs.make("PegInsertion", **env_overrides(cfg, None, needs_audio))
  _PRIORS.clear()
  for modality in sorted({p["modality"] for p in parsed.values()}):
    _PRIORS[modality] = build_prior(cfg, base, modality, command)
  summaries = []
  for name, v in parsed.items():
    if v["kind"] == "prior":
      continue
    env = env_for_variant(cfg, v, base)
    summaries.append(stage(f"PPO {name}")(train_variant)(cfg, name, v, env, workdir, resume,
                                                         progress))
    # XLA:CPU maps every compiled executable into the process; seven variants' PPO
    # programs exceeded Linux's default 65,530 mappings (LLVM "Cannot allocate memory").
    # Nothing compiled for one variant is reused by the next.
    jax.clear_caches()
  evaluation = evaluate_all(cfg, variants, workdir, progress)
  report = {"config": cfg.to_dict(), "training": summaries, **evaluation,
            "device": f"{jax.devices()[0].platform}:{jax.devices()[0].device_kind}",
            "wall_seconds": time.perf_counter() - t_start}
  stage("report")(residual_report.write)(report, workdir, cfg)
  print(f"[residual] total wall time {report['wall_seconds']:.0f} s; report: "
        f"{os.path.join(workdir, 'report.md')}")
  return report


def _check_config(cfg, workdir: str) -> None:
  """Refuse to continue a workdir made with another config (names the mismatch)."""
  path = os.path.join(workdir, "config.json")
  if os.path.exists(path):
    with open(path) as f:
      diffs = run_directory.config_mismatches(json.load(f), cfg, FIXED_KEYS, "workdir")
    if diffs:
      raise ValueError(f"{workdir} was made with another config: " + "; ".join(diffs))
  tmp = path + ".tmp"
  with open(tmp, "w") as f:
    json.dump(cfg.to_dict(), f, indent=2, default=list)
  os.replace(tmp, path)


def main(argv):
  del argv
  from train import distributed
  distributed.maybe_initialize()
  from absl import logging
  logging.set_verbosity(logging.WARNING)
  from mjx_tactile import compilation_cache
  compilation_cache.enable()   # compiled MJX steps are reused by later runs and by --resume
  run(_CONFIG.value, resume=_RESUME.value)


if __name__ == "__main__":
  from absl import app, flags
  from ml_collections import config_flags

  from configs import residual as residual_config
  preset = next((a.split(":", 1)[1] for a in sys.argv if a.startswith("--config=") and ":" in a), "cpu")
  check_override_keys(sys.argv[1:], residual_config.get_config(preset))
  _CONFIG = config_flags.DEFINE_config_file("config", "configs/residual.py")
  _RESUME = flags.DEFINE_bool("resume", False, "continue the PPO runs in workdir from their checkpoints")
  app.run(main)
