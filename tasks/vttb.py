"""VTTB and its baselines in ContourWipe (seed 004): model inputs from what the episode
files record (the same function turns a live observation into them), training batches of
observation histories, and the batched closed-loop evaluation (Completed / Partially
bathed / Failed per body part, and the contact-force traces).

Inputs (models/vttb.py's layout): depth over the camera's far clip in [0, 1] [.., H, W, 1];
the pad's depth difference over `tactile_max_depth` in [-1, 1] [.., h, w, 1]; proprio
[.., 7] standardised by the training data's mean and std; actions [.., 6] (each the sum of
`stride` recorded actions, datasets/histories.py) zero-centred and scaled into [-1, 1]
across the training data (seed 004, III-C.2).

The live policy predicts every env step from the frames at the training's stride before
it (the sample of that step, exactly as training builds it) and applies 1 / stride of the
predicted action, as the `stride` recorded steps summed to it.
"""

import functools
from collections.abc import Mapping

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from ml_collections import config_dict

from mjx_tactile import evaluation
from mjx_tactile.datasets import histories
from mjx_tactile.envs import contour_wipe
from models import vttb_registry


@struct.dataclass
class Normalization:
  proprio_mean: jax.Array   # [7]
  proprio_std: jax.Array
  action_center: jax.Array  # [6]
  action_scale: jax.Array

  @classmethod
  def from_arrays(cls, arrays: Mapping[str, np.ndarray]) -> "Normalization":
    return cls(**{k: jnp.asarray(arrays[k], jnp.float32)
                  for k in ("proprio_mean", "proprio_std", "action_center", "action_scale")})


def statistics(data: histories.HistoryData, stride: int,
               min_scale: float = 1e-3) -> dict[str, np.ndarray]:
  """Proprio mean and std [7] over the steps, and the strided actions' centre and half
  range [6] (min-max into [-1, 1]), both floored at `min_scale` (a constant dimension is
  not divided by ~0)."""
  actions = histories.strided_actions(data, np.arange(data.num_steps), stride)
  low, high = actions.min(0), actions.max(0)
  return {"proprio_mean": data.proprio.mean(0).astype(np.float32),
          "proprio_std": np.maximum(data.proprio.std(0), min_scale).astype(np.float32),
          "action_center": ((high + low) / 2).astype(np.float32),
          "action_scale": np.maximum((high - low) / 2, min_scale).astype(np.float32)}


def model_inputs(depth: jax.Array, tactile_depth: jax.Array, proprio: jax.Array,
                 camera_max_depth: float, tactile_max_depth: float,
                 norm: Normalization) -> dict:
  """The model's depth [..., H, W, 1], tactile [..., h, w, 1] and proprio [..., 7] from
  recorded (or live) depth [..., H, W] m, tactile depth [..., h, w] m and proprio [..., 7]."""
  return {"depth": jnp.clip(depth / camera_max_depth, 0.0, 1.0)[..., None],
          "tactile": jnp.clip(tactile_depth / tactile_max_depth, -1.0, 1.0)[..., None],
          "proprio": (proprio - norm.proprio_mean) / norm.proprio_std}


def training_batch(data: histories.HistoryData, indices: np.ndarray, history: int,
                   stride: int, camera_max_depth: float, tactile_max_depth: float,
                   norm: Normalization) -> dict:
  """The models' batch of the samples ending at steps `indices` [B]: depth, tactile,
  proprio [B, T, ...], actions [B, T, 6] in [-1, 1] and step_is_pad [B, T]."""
  frames, is_pad = histories.history_indices(data, indices, history, stride)
  actions = histories.strided_actions(data, frames, stride)
  return _scaled_batch(data.depth[frames], data.tactile[frames], data.proprio[frames], actions,
                       is_pad, norm, camera_max_depth, tactile_max_depth)


@functools.partial(jax.jit, static_argnames=("camera_max_depth", "tactile_max_depth"))
def _scaled_batch(depth, tactile_depth, proprio, actions, is_pad, norm: Normalization,
                  camera_max_depth: float, tactile_max_depth: float) -> dict:
  """training_batch's scaling in one program: op by op, its dozen small ops each cost a
  dispatch per train step."""
  batch = model_inputs(depth, tactile_depth, proprio, camera_max_depth, tactile_max_depth, norm)
  scaled = (actions - norm.action_center) / norm.action_scale
  return {**batch, "actions": jnp.clip(scaled, -1.0, 1.0), "step_is_pad": is_pad}


@struct.dataclass
class PolicyState:
  """The live policy's last (T - 1) stride + 1 frames, oldest first."""
  depth: jax.Array        # [F, H, W] m
  tactile: jax.Array      # [F, h, w] m
  proprio: jax.Array      # [F, 7]
  frames: jax.Array       # [] int32 frames seen since the reset


def make_policy(env: contour_wipe.ContourWipe, model_name: str,
                model_config: config_dict.ConfigDict, norm: Normalization, stride: int,
                tactile_max_depth: float):
  """(policy_init(params) -> PolicyState, policy(params, obs, PolicyState) -> (action [6],
  PolicyState)) for one env. Every step the model sees the frames t - (T - 1 - j) stride,
  j = 0..T-1, exactly as training_batch builds the sample of step t (those before the
  episode padded), and the env gets 1/stride of the predicted action: the model predicts
  what `stride` recorded steps commanded together."""
  history = model_config.history
  kept = (history - 1) * stride + 1
  sizes = env.observation_size
  max_depth = env.config.camera.max_depth
  picked = np.arange(history) * stride                       # [T] into the kept frames

  def init(params):
    del params
    return PolicyState(depth=jnp.zeros((kept, *sizes["depth"])),
                       tactile=jnp.zeros((kept, *sizes["tactile"])),
                       proprio=jnp.zeros((kept, 7)), frames=jnp.zeros((), jnp.int32))

  def push(buffer, frame, first):
    # before the first frame every slot holds it, as the training pads with the first step
    rolled = jnp.concatenate([buffer[1:], frame[None]])
    return jnp.where(first, jnp.broadcast_to(frame, buffer.shape), rolled)

  def policy(params, obs, state: PolicyState):
    first = state.frames == 0
    state = PolicyState(depth=push(state.depth, obs["depth"], first),
                        tactile=push(state.tactile, obs["tactile"], first),
                        proprio=push(state.proprio, obs["proprio"], first),
                        frames=state.frames + 1)
    batch = model_inputs(state.depth[picked][None], state.tactile[picked][None],
                         state.proprio[picked][None], max_depth, tactile_max_depth, norm)
    # frame j is t - (T - 1 - j) stride: before the episode where that is < 0
    batch["step_is_pad"] = ((history - 1 - np.arange(history)) * stride
                            > state.frames - 1)[None]
    y = vttb_registry.policy_action(params, batch, jax.random.PRNGKey(0), model_name,
                                    model_config)[0]
    action = jnp.clip((y * norm.action_scale + norm.action_center) / stride, -1.0, 1.0)
    return action, state

  return init, policy


def make_evaluator(env: contour_wipe.ContourWipe, model_name: str,
                   model_config: config_dict.ConfigDict, norm: Normalization, stride: int,
                   tactile_max_depth: float, batch: int):
  """A jitted `(params, None, starts) -> (metrics, traces)` of the policy in `env`, where
  starts = {"key": [E = batch] keys, "pose": [E] pose indices}: per-episode metrics, and
  traces of every step [E, T, ...] (outcome, contact force, contact, step count, qpos,
  mocap poses) with the same of the first state [E, ...]. One batch mixes poses."""
  init, policy = make_policy(env, model_name, model_config, norm, stride, tactile_max_depth)
  record = lambda s: {"outcome": s.info["outcome"], "contact_force": s.info["contact_force"],
                      "contact": s.info["contact"], "progress": s.info["progress"],
                      "step_count": s.info["step_count"],
                      "qpos": s.pipeline_state.qpos, "mocap_pos": s.pipeline_state.mocap_pos,
                      "mocap_quat": s.pipeline_state.mocap_quat}
  run = evaluation.make_evaluator(   # its "keys" are the starts: vmapped, any pytree
      lambda start, _: env.reset(start["key"], randomization={"pose": start["pose"]}),
      env.step, policy,
      env.config.episode_length, env.config.ctrl_dt, peak=(), flags=("blowup",),
      record=batch, record_fn=record, policy_init=init, success_key="completed")
  return run


def evaluate_part(evaluator, params, poses: tuple[int, ...], trials: int, batch: int,
                  seed: int) -> dict[str, np.ndarray]:
  """`trials` episodes per pose index of `poses` (E = len(poses) trials, poses mixed in
  batches of `batch`, one compile, the last batch padded): per episode its final outcome
  (contour_wipe.OUTCOMES index), pose, blow-up flag and part pose (mocap_pos, mocap_quat
  [E, M, 3 | 4]); per step [E, T] the contact force (N, MuJoCo's pad-part normal force:
  the seed's F/T), contact, progress, whether the step was live, and qpos [E, T, nq]. Episode i of a
  pose draws the same start for every model, so the models' rates are paired."""
  outs = {k: [] for k in ("outcome", "contact_force", "contact", "progress", "live",
                          "blowup", "qpos", "mocap_pos", "mocap_quat")}
  keys = jnp.concatenate([jax.random.split(jax.random.fold_in(jax.random.PRNGKey(seed), pose),
                                           trials) for pose in poses])
  pose_of = np.repeat(np.asarray(poses, np.int32), trials)                # [E]
  count = len(pose_of)
  padded = np.arange(count + -count % batch) % count    # the last batch repeats the first
  for i in range(0, len(padded), batch):
    at = padded[i:i + batch]
    metrics, (traces, first) = jax.device_get(
        evaluator(params, None, {"key": keys[at], "pose": jnp.asarray(pose_of[at])}))
    steps = np.asarray(traces["step_count"])                                   # [E, T]
    live = np.diff(np.concatenate([np.zeros_like(steps[:, :1]), steps], 1), axis=1) > 0
    outs["outcome"].append(np.asarray(traces["outcome"])[:, -1])
    for k in ("contact_force", "contact", "progress", "qpos"):
      outs[k].append(np.asarray(traces[k]))
    outs["mocap_pos"].append(np.asarray(first["mocap_pos"]))
    outs["mocap_quat"].append(np.asarray(first["mocap_quat"]))
    outs["live"].append(live)
    outs["blowup"].append(np.asarray(metrics["blowup"]))
  out = {k: np.concatenate(v)[:count] for k, v in outs.items()}
  return {**out, "pose": pose_of}


def _cell(count: int, n: int) -> dict:
  return {"count": count, "rate": count / n if n else float("nan"),
          "ci95": list(evaluation.wilson_interval(count, n))}


def summarise(out: Mapping[str, np.ndarray], pose_names: tuple[str, ...]) -> dict:
  """One part's summary: Completed / Partially bathed / Failed with 95% Wilson intervals,
  the contact force's mean, 99th percentile and max over its live in-contact steps, the
  force trace over episodes (mean and std per step, live steps only), and per pose."""
  outcome = np.asarray(out["outcome"])
  n = len(outcome)
  force, live = np.asarray(out["contact_force"]), np.asarray(out["live"]).astype(bool)
  touching = live & np.asarray(out["contact"]).astype(bool)
  forces = force[touching] if touching.any() else np.zeros(1)
  counts = live.sum(0)
  mean = np.where(counts > 0, (force * live).sum(0) / np.maximum(counts, 1), np.nan)
  var = np.where(counts > 0, ((force - mean) ** 2 * live).sum(0) / np.maximum(counts, 1),
                 np.nan)
  summary = {"episodes": n, "blowups": int(np.asarray(out["blowup"]).sum()),
             "force_mean": float(forces.mean()), "force_p99": float(np.percentile(forces, 99)),
             "force_max": float(forces.max()),
             "force_trace": {"mean": np.nan_to_num(mean).tolist(),
                             "std": np.nan_to_num(np.sqrt(var)).tolist()}}
  for k, name in enumerate(("completed", "partial", "failed")):
    summary[name] = _cell(int((outcome == k).sum()), n)
  poses = np.asarray(out["pose"])
  summary["by_pose"] = {pose_names[p]: {name: _cell(int(((outcome == k) & (poses == p)).sum()),
                                                    int((poses == p).sum()))
                                        for k, name in enumerate(("completed", "partial",
                                                                  "failed"))}
                        for p in sorted(set(poses.tolist()))}
  return summary
