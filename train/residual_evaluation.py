"""The main job's evaluation: every variant under every seen and unseen condition of
seed 001 on the robot embodiment, through `mjx_tactile.evaluation`. Conditions that
differ only in runtime randomization (hole offset, tilt, grasp misalignment) are one scene
group; every group of a modality whose scene shares programs with the first one's (peg
sizes: the scene is the program's input, `MjxEnv.scene_inputs`) shares one compiled
evaluator, and the prior alone, residuals and PPO from scratch share it too (alpha, prior
gain and policy scale are runtime values)."""

import dataclasses
import math
import os
import time

import jax
import jax.numpy as jnp
import numpy as np
from ml_collections import config_dict
from tqdm import tqdm

from mjx_tactile import envs, evaluation
from mjx_tactile.envs import mjx_env, peg_insertion
from mjx_tactile.envs.peg_insertion import RUNTIME_RANDOMIZATION
from tasks import residual_insertion as task
from train import ppo, residual_report


def env_overrides(cfg: config_dict.ConfigDict, condition: dict | None = None,
                  audio: bool = False) -> dict:
  """The PegInsertion overrides of the job's env config under `condition`."""
  e = cfg.env
  out = {"ctrl_dt": e.ctrl_dt, "episode_length": e.episode_length, "scene.timestep": e.timestep,
         "action_scale.position": e.action_scale, "audio": bool(e.audio or audio),
         "scene.soft_wrist": bool(e.soft_wrist)}
  return {**out, **(condition or {})}


def _degrees(lo: float, hi: float, from_zero: str = "{lo:g}-{hi:g} deg") -> str:
  """An angle range in rad as text: '3 deg' where lo = hi, `from_zero` where lo = 0,
  else '1-3 deg'."""
  lo, hi = math.degrees(lo), math.degrees(hi)
  if math.isclose(lo, hi):
    return f"{hi:g} deg"
  return (from_zero if not lo else "{lo:g}-{hi:g} deg").format(lo=lo, hi=hi)


def training_env_overrides(cfg: config_dict.ConfigDict, audio: bool = False) -> dict:
  """The PegInsertion overrides of the training env: the job's env config with
  `env.train_randomization`."""
  train = {f"randomization.{k}": v for k, v in cfg.env.train_randomization.items()}
  return {**env_overrides(cfg, None, audio), **train}


def resolved(overrides: dict) -> dict:
  """The peg size, soft wrist and randomization values that PegInsertion `overrides` make
  (unset ones at the env's defaults), under their override names."""
  base = peg_insertion.default_config()
  out = {"scene.peg_size": base.scene.peg_size, "scene.soft_wrist": base.scene.soft_wrist,
         **{f"randomization.{k}": v for k, v in base.randomization.items()}}
  return {k: overrides.get(k, v) for k, v in out.items()}


def _ranges(overrides: dict) -> dict:
  """{variable: (low, high)} of the peg size, hole tilt and grasp misalignment that
  PegInsertion `overrides` make."""
  v = resolved(overrides)
  span = lambda field: (v[f"randomization.{field}_min"], v[f"randomization.{field}_max"])
  return {"peg size": (v["scene.peg_size"],) * 2, "hole tilt": span("hole_tilt"),
          "grasp misalignment": span("grasp_misalignment")}


def check_unseen_outside_training(cfg: config_dict.ConfigDict) -> None:
  """Refuse (ValueError, naming it) an unseen condition every variable of which lies
  inside the training distribution (issue 57: training must not contain the test values)."""
  training = training_env_overrides(cfg)
  train = _ranges(training)
  for condition in cfg.evaluation.unseen:
    test = _ranges(dict(condition))
    inside = all(train[v][0] - 1e-9 <= lo and hi <= train[v][1] + 1e-9
                 for v, (lo, hi) in test.items())
    if inside:
      raise ValueError(
          f"evaluation.unseen condition '{condition_name(dict(condition))}' lies inside the "
          f"training distribution ({training_distribution(training)}); "
          "narrow env.train_randomization or move the condition")


def training_distribution(overrides: dict) -> str:
  """What PegInsertion `overrides` randomise, in words, every variable stated."""
  v = resolved(overrides)
  angle = lambda field: _degrees(v[f"randomization.{field}_min"],
                                 v[f"randomization.{field}_max"])
  return (f"peg {v['scene.peg_size'] * 1e3:g} mm, hole offset "
          f"{v['randomization.hole_offset_min'] * 1e3:g}-"
          f"{v['randomization.hole_offset_max'] * 1e3:g} mm in any direction, hole tilt "
          f"{angle('hole_tilt')} about any horizontal axis, grasp misalignment "
          f"{angle('grasp_misalignment')} of either sign, soft wrist "
          f"{'on' if v['scene.soft_wrist'] else 'off'}")


def condition_name(condition: dict) -> str:
  parts = [f"peg {condition.get('scene.peg_size', 0.02) * 1000:g} mm"]
  for label, field in (("tilt", "hole_tilt"), ("misalign", "grasp_misalignment")):
    hi = condition.get(f"randomization.{field}_max", 0.0)
    if hi:
      lo = condition.get(f"randomization.{field}_min", 0.0)
      parts.append(f"{label} {_degrees(lo, hi, 'up to {hi:g} deg')}")
  return ", ".join(parts)


def in_report_order(results: list[dict], conditions: list[tuple[str, dict]],
                    variants: list[str]) -> list[dict]:
  """`results` sorted by condition as configured (seen first), then by the variant list,
  whatever order the scene groups and modalities evaluated them in."""
  order = {(split, condition_name(c)): i for i, (split, c) in enumerate(conditions)}
  rank = {name: i for i, name in enumerate(variants)}
  return sorted(results, key=lambda r: (order[(r["split"], r["condition"])], rank[r["variant"]]))


def runtime_values(overrides: dict) -> dict:
  """The RUNTIME_RANDOMIZATION values (float32) of the PegInsertion that `overrides` make:
  what one compiled evaluator of its scene takes to evaluate that condition."""
  return {k: np.float32(v) for k, v in
          envs.make("PegInsertion", **overrides).randomization_values().items()}


def strong_types(tree):
  """`tree` without weak types, so that fresh and restored params hit one compilation."""
  return jax.tree.map(lambda x: jnp.asarray(np.asarray(x)) if hasattr(x, "dtype") else x, tree)


def make_evaluator(env, net, episode_length: int, ctrl_dt: float, record: int = 0,
                   scene_env=None):
  """A jitted `(params, (alpha, prior_gain, policy_scale, randomization), keys [E], scene)
  -> per-episode metrics` of brax policy `net` (its deterministic mode) on the residual
  task `env`; `randomization` holds every RUNTIME_RANDOMIZATION key of the base env. With
  `record` > 0 it also returns (qpos [record, T, nq], mocap_pos, mocap_quat) of the first
  `record` episodes for rendering. `keys` may also be `{"key": keys [E], "randomization":
  {name: [E]}}`: per-episode runtime values over the shared ones (train.tameso's four
  directions in one batch). With `scene_env` (the PegInsertion under `env`), `scene` is
  a scene's `scene_inputs(reference=scene_env)`, and one compile evaluates every scene
  that shares programs with `scene_env` (peg sizes); without it `scene` is None."""
  dist = net.parametric_action_distribution

  def reset(key, args):
    alpha, gain, _, randomization = args
    if isinstance(key, dict):
      key, randomization = key["key"], {**randomization, **key["randomization"]}
    return env.reset_with(key, alpha, gain, randomization)

  def policy(params_and_scale, obs):
    params, scale = params_and_scale
    logits = net.policy_network.apply(params[0], params[1], obs[None])
    return scale * dist.mode(logits)[0]

  def pose(state):
    d = state.pipeline_state
    return d.qpos, d.mocap_pos, d.mocap_quat

  inner = evaluation.make_evaluator(reset, env.step, policy, episode_length, ctrl_dt,
                                    record=record, record_fn=pose, jit=False)

  @jax.jit
  def run(params, args, keys, scene=None):
    out = mjx_env.run_on_scene(scene_env, scene, inner, (params, args[2]), args, keys)
    if not record:
      return out
    out, ((qpos, _, _), (_, mocap_pos, mocap_quat)) = out
    return out, (qpos, mocap_pos, mocap_quat)

  return run


def variant_params(cfg, name: str, variant: task.Variant, env, base, priors: dict,
                   fresh, workdir: str):
  """(params, alpha, prior gain, policy scale) of a variant on its modality's `env`."""
  if variant.kind == "prior":
    return fresh, 0.0, 1.0, 0.0
  run_dir = os.path.join(workdir, "variants", name)
  if variant.kind == "ppo":
    ppo_env = task.env_for_variant(base, cfg.task, variant, priors[variant.modality])
    return ppo.load_params(cfg.ppo, ppo_env, run_dir, cfg.seed)[1], 1.0, 0.0, 1.0
  return ppo.load_params(cfg.ppo, env, run_dir, cfg.seed)[1], cfg.task.alpha, 1.0, 1.0


@dataclasses.dataclass
class SceneEvaluator:
  """One scene group's evaluator for one modality, and what runs on it."""
  runs: list            # (split, condition, randomization values) of the group
  modality: str
  env: object           # the residual task env of that scene and modality
  base: object          # its PegInsertion
  fresh: object         # freshly initialised params (the prior's, and the signature's)
  record: int           # episodes whose trajectories are kept for the video
  # make_evaluator's jitted run (or `precompiled` of it); with `scene_env`, shared by
  # every scene of the modality whose base shares programs with the first one's
  evaluator: object
  inputs: dict | None   # this scene's input to it (scene_inputs); None where not shared
  records: int          # episodes that evaluator records (for every scene it serves)

  def run(self, params, args, keys):
    """The evaluator on this scene: metrics, and (qpos, mocap_pos, mocap_quat) where this
    scene keeps the video's trajectories."""
    out = self.evaluator(params, args, keys, self.inputs)
    return out[0] if self.records and not self.record else out


def _conditions(ev) -> list[tuple[str, dict]]:
  """("seen" | "unseen", overrides) of every condition of the evaluation config `ev`."""
  return [("seen", dict(c)) for c in ev.seen] + [("unseen", dict(c)) for c in ev.unseen]


def scene_evaluators(cfg, variants: list[str], priors: dict) -> list[SceneEvaluator]:
  """Every (scene group, modality) evaluator that evaluate_all runs, in its order, not yet
  compiled. The video records the first seen group of the first modality with a residual
  variant (and of every modality before it)."""
  parsed = [task.Variant.parse(v) for v in variants]
  conditions = _conditions(cfg.evaluation)
  # in the order the variants name them: the video shows the first residual of the list
  modalities = list(dict.fromkeys(p.modality for p in parsed))
  planned, video_taken = [], False
  for group in evaluation.scene_groups(conditions, RUNTIME_RANDOMIZATION):
    # each condition's own env validates its values (its scene equals the group's)
    runs = [(split, condition, runtime_values(env_overrides(cfg, condition)))
            for split, condition in group]
    has_seen = any(split == "seen" for split, _ in group)
    for modality in modalities:
      needs_audio = modality in ("A", "T+A")
      base = envs.make("PegInsertion", **env_overrides(cfg, group[0][1], needs_audio))
      env = task.env_for_variant(base, cfg.task, task.Variant("residual", "task", modality),
                                 priors[modality])
      record = cfg.video.episodes if has_seen and not video_taken else 0
      if record and any(v.kind == "residual" and v.modality == modality for v in parsed):
        video_taken = True
      planned.append((runs, modality, env, base, record))
  # a modality's evaluator records wherever one of its scenes keeps the video, so that
  # every scene of it can share that evaluator (one compile for every peg size)
  records = {m: max(r for _, modality, _, _, r in planned if modality == m) for m in modalities}
  owners = [None] * len(planned)
  for modality in modalities:
    mine = [i for i, plan in enumerate(planned) if plan[1] == modality]
    for i, owner in zip(mine, mjx_env.program_owners([planned[i][3] for i in mine])):
      owners[i] = mine[owner]
  scenes = []
  for i, (runs, modality, env, base, record) in enumerate(planned):
    net, fresh = ppo.init_params(cfg.ppo, env, cfg.seed)
    # a scene that shares with none is compiled with its scene as constants: an input
    # would only slow its runs
    shared = owners.count(owners[i]) > 1
    if owners[i] == i:
      evaluator = make_evaluator(env, net, cfg.env.episode_length, cfg.env.ctrl_dt,
                                 records[modality], scene_env=base if shared else None)
    else:
      evaluator = scenes[owners[i]].evaluator
    inputs = base.scene_inputs(reference=planned[owners[i]][3]) if shared else None
    scenes.append(SceneEvaluator(runs, modality, env, base, fresh, record, evaluator, inputs,
                                 records[modality]))
  return scenes



def evaluation_keys(cfg) -> jax.Array:
  """[episodes] the episode keys every variant and condition is evaluated on."""
  return jax.random.split(jax.random.PRNGKey(cfg.seed + 10_000), cfg.evaluation.episodes)


def compile_scene_evaluators(cfg, scenes: list[SceneEvaluator]) -> float:
  """Compiles every scene's evaluator ahead of time for the evaluation's batch (in place),
  so that evaluate_all then runs without compiling; returns the seconds it took. XLA
  compiles without the GIL: a thread can do this while PPO trains."""
  t0 = time.perf_counter()
  keys = evaluation_keys(cfg)[:max(1, min(cfg.evaluation.batch, cfg.evaluation.episodes))]
  compiled = {}   # id of a shared evaluator -> its compiled program
  for scene in scenes:
    if id(scene.evaluator) not in compiled:
      args = (np.float32(0.0), np.float32(0.0), np.float32(0.0), scene.runs[0][2])
      compiled[id(scene.evaluator)] = evaluation.precompiled(
          scene.evaluator, strong_types(scene.fresh), args, keys, scene.inputs)
    scene.evaluator = compiled[id(scene.evaluator)]
  return time.perf_counter() - t0


def evaluate_all(cfg, variants: list[str], priors: dict, workdir: str,
                 progress: bool = True, scenes: list[SceneEvaluator] | None = None) -> dict:
  """Every variant on every seen and unseen condition; `priors` maps modality ->
  `tasks.residual_insertion.Prior`; `scenes` are scene_evaluators' (perhaps compiled
  already), made here if not given. Rows are logged as they finish, so a run cut short
  keeps them."""
  ev = cfg.evaluation
  parsed = {v: task.Variant.parse(v) for v in variants}
  results = []
  conditions = _conditions(ev)
  keys = evaluation_keys(cfg)
  scenes = scene_evaluators(cfg, variants, priors) if scenes is None else scenes
  bar = tqdm(total=len(conditions) * len(variants), desc="evaluation", unit="run",
             disable=not progress)
  video = None
  for scene in scenes:
    for split, condition, randomization in scene.runs:
      for name, v in parsed.items():
        if v.modality != scene.modality:
          continue
        params, alpha, gain, scale = variant_params(cfg, name, v, scene.env, scene.base, priors,
                                                    scene.fresh, workdir)
        args = (np.float32(alpha), np.float32(gain), np.float32(scale), randomization)
        params = strong_types(params)
        if scene.record:
          outs = []
          for first in range(0, ev.episodes, ev.batch):
            out, traj = scene.run(params, args, keys[first:first + ev.batch])
            if v.kind == "residual" and video is None and split == "seen":
              video = {"variant": name, "condition": condition_name(condition),
                       "traj": jax.device_get(traj), "overrides": env_overrides(cfg, condition)}
            outs.append(jax.device_get(out))
          merged = {k: np.concatenate([o[k] for o in outs]) for k in outs[0]}
        else:
          merged = evaluation.evaluate(scene.run, params, args, keys, ev.batch)
        results.append({"variant": name, "split": split, "condition": condition_name(condition),
                        **evaluation.summarise(merged)})
        tqdm.write(residual_report.result_line(results[-1]))
        bar.update(1)
  bar.close()
  return {"results": in_report_order(results, conditions, variants), "video": video}
