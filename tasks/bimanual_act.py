"""ACT policies in the bimanual envs (seed 003): model inputs from what the episode files
record (the same function turns a live observation into them), training batches of
action chunks, and the batched closed-loop evaluation with ACT's temporal ensemble or
TPE carried through the jitted scan.

Inputs: each camera's depth image uint8 [H, W, 1] as recorded (0 at the camera, 255 at
the env's cameras.max_depth); the tactile "camera" `TACTILE` is the four pads' taxel
depths as one uint8 image [H, W, 4] (a channel per pad, 255 at `tactile_max_depth`),
which shows the teeth or hooks under the pads; the joint state [14] and the actions [14]
normalised by the dataset's mean and std (ACT's preprocessing).
"""

import dataclasses
from collections.abc import Mapping

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from ml_collections import config_dict

from mjx_tactile import cameras, evaluation, tactile
from mjx_tactile.datasets import chunks
from models import act

TACTILE = "tactile"   # the tactile image's camera name in the model config
VISION = ("top", "left_wrist", "right_wrist")


@dataclasses.dataclass(frozen=True)
class Variant:
  """A row of seed 003's Tables I and II: inputs, chunk loss and ensemble."""
  tactile: bool
  chunk_weighting: str   # "uniform" (ACT) or "edl"
  ensemble: str          # "act", "tpe" or "none" (open-loop chunks)
  label: str


VARIANTS = {
    "act": Variant(False, "uniform", "act", "ACT"),
    "act_tactile": Variant(True, "uniform", "act", "ACT with Tactile"),
    "ours": Variant(True, "edl", "tpe", "Ours"),
    "ours_act_te": Variant(True, "edl", "act", "Ours with ACT's TE"),
    "wo_edl": Variant(True, "uniform", "tpe", "W/O EDL"),
    "wo_tpe": Variant(True, "uniform", "none", "W/O TPE"),
    "wo_tac": Variant(False, "uniform", "none", "W/O Tac."),
    "edl_tpe": Variant(False, "edl", "tpe", "EDL + TPE"),
}


def variant(name: str) -> Variant:
  if name not in VARIANTS:
    raise ValueError(f"unknown variant {name!r}; valid variants: {', '.join(VARIANTS)}")
  return VARIANTS[name]


def variant_model_config(model_config: config_dict.ConfigDict, name: str,
                         cameras: tuple[str, ...] = VISION) -> config_dict.ConfigDict:
  """`model_config` with variant `name`'s cameras (`cameras`, plus TACTILE where it
  feels), chunk weighting and ensemble."""
  v = variant(name)
  out = config_dict.ConfigDict(model_config.to_dict())
  out.cameras = tuple(cameras) + ((TACTILE,) if v.tactile else ())
  out.chunk_weighting = v.chunk_weighting
  out.ensemble.kind = v.ensemble
  return out


@struct.dataclass
class Normalization:
  state_mean: jax.Array    # [14]
  state_std: jax.Array
  action_mean: jax.Array
  action_std: jax.Array

  @classmethod
  def from_arrays(cls, arrays: Mapping[str, np.ndarray]) -> "Normalization":
    return cls(**{k: jnp.asarray(arrays[k], jnp.float32)
                  for k in ("state_mean", "state_std", "action_mean", "action_std")})


def tactile_image(pad_depth: jax.Array, grid: np.ndarray, max_depth: float) -> jax.Array:
  """[..., H, W, 4] uint8 image of the four pads' taxel depths [..., 4, N] (m) on the
  pads' [H, W] grid, one channel per pad."""
  return jnp.moveaxis(tactile.depth_image(pad_depth, grid, max_depth), -3, -1)


def model_inputs(images: Mapping[str, jax.Array], pad_depth: jax.Array, state: jax.Array,
                 model_config: config_dict.ConfigDict, grid: np.ndarray,
                 tactile_max_depth: float, norm: Normalization):
  """(images for ACT, normalised state [B, 14]) from recorded observations: images
  camera -> [B, H, W, 1] uint8, pad_depth [B, 4, N], state [B, 14]."""
  inputs = {c: images[c] for c in model_config.cameras if c != TACTILE}
  if TACTILE in model_config.cameras:
    inputs[TACTILE] = tactile_image(pad_depth, grid, tactile_max_depth)
  return inputs, (state - norm.state_mean) / norm.state_std


def training_batch(data: chunks.ChunkData, indices: np.ndarray,
                   model_config: config_dict.ConfigDict, grid: np.ndarray,
                   tactile_max_depth: float, norm: Normalization) -> dict:
  """act_loss's batch of the steps `indices` [B]: images, state [B, 14], actions
  [B, n, 14] (normalised) and action_is_pad [B, n]."""
  actions, is_pad = chunks.action_chunks(data, indices, model_config.chunk_size)
  cams = {c: jnp.asarray(v[indices]) for c, v in data.images.items()
          if c in model_config.cameras}
  images, state = model_inputs(cams, jnp.asarray(data.pad_depth[indices]),
                               jnp.asarray(data.state[indices]), model_config, grid,
                               tactile_max_depth, norm)
  return {"images": images, "state": state,
          "actions": (jnp.asarray(actions) - norm.action_mean) / norm.action_std,
          "action_is_pad": jnp.asarray(is_pad)}


def recorded_observation(obs: Mapping, env) -> tuple[dict, jax.Array, jax.Array]:
  """(images camera -> [H, W, 1] uint8, pad_depth [4, N], state [14]) of a live env
  observation, exactly as mjx_tactile.demos records them."""
  max_depth = env.config.cameras.max_depth
  images = {c: cameras.depth_to_uint8(v, max_depth)[..., None]
            for c, v in obs.get("images", {}).items()}
  pad_depth = obs["tactile"][..., 0] / env.config.tactile.normal_stiffness
  return images, pad_depth, obs["qpos"]


def make_policy(env, model_config: config_dict.ConfigDict, norm: Normalization,
                tactile_max_depth: float):
  """(policy_init(params) -> EnsembleState, policy(params, obs, EnsembleState) ->
  (action [14], EnsembleState)) for one env: the chunk is predicted at every step and
  turned into the action by the config's ensemble (ACT's, TPE, or open loop)."""
  ensembler = act.make_ensembler(model_config)
  grid = env.tactile_sensors.grid_index(0)
  missing = [c for c in model_config.cameras
             if c != TACTILE and c not in env.observation_size.get("images", {})]
  if missing:
    raise ValueError(f"model cameras {missing} are not rendered by the env (its cameras: "
                     f"{', '.join(env.observation_size.get('images', {})) or 'none'})")

  def init(params):
    del params
    return ensembler.init(1, model_config.action_dim)

  def policy(params, obs, ensemble_state):
    images, pad_depth, state = recorded_observation(obs, env)
    images, state = model_inputs({c: v[None] for c, v in images.items()}, pad_depth[None],
                                 state[None], model_config, grid, tactile_max_depth, norm)
    chunk = act.predict_chunk(params, images, state, model_config)             # [1, n, 14]
    ensemble_state, action = ensembler.step(ensemble_state, chunk)
    action = action[0] * norm.action_std + norm.action_mean
    return jnp.clip(action, -1.0, 1.0), ensemble_state

  return init, policy


def make_evaluator(env, model_config: config_dict.ConfigDict, norm: Normalization,
                   tactile_max_depth: float, record: int = 0):
  """A jitted `(params, keys [E]) -> per-episode metrics` (and with `record` > 0 the
  first episodes' qpos [record, T, nq] and first state) of the policy in `env`: the last
  subtask is `success`, every subtask a flag."""
  init, policy = make_policy(env, model_config, norm, tactile_max_depth)
  run = evaluation.make_evaluator(
      lambda key, _: env.reset(key), env.step, policy, env.config.episode_length,
      env.config.ctrl_dt, peak=(), flags=tuple(env.SUBTASKS) + ("blowup",), record=record,
      record_fn=lambda s: s.pipeline_state.qpos, policy_init=init,
      success_key=env.SUBTASKS[-1])
  return lambda params, keys: run(params, (), keys)


def summarise(out: Mapping[str, np.ndarray], subtasks: tuple[str, ...]) -> dict:
  """Per-episode metrics [E] -> each subtask's success rate with its 95% Wilson
  interval, and the blow-up count."""
  n = len(np.asarray(out[subtasks[0]]))
  summary = {"episodes": n, "blowups": int(np.asarray(out["blowup"]).sum()),
             "subtasks": list(subtasks)}
  for name in subtasks:
    s = int(np.asarray(out[name]).astype(bool).sum())
    summary[name] = {"successes": s, "rate": s / n if n else float("nan"),
                     "ci95": list(evaluation.wilson_interval(s, n))}
  return summary


def evaluate(evaluator, params, episodes: int, batch: int, seed: int):
  """(summary of `episodes` closed-loop episodes, recorded qpos [R, T, nq] or None) of
  `evaluator` (make_evaluator's), run in batches of `batch` (one compile: the last batch
  is padded). The episodes are the same for every call with the same `seed`, so that
  variants and training steps are compared on the same draws."""
  keys = jax.random.split(jax.random.PRNGKey(seed), episodes)
  keys = keys[np.arange(episodes + -episodes % batch) % episodes]
  outs, recorded = [], None
  for i in range(0, len(keys), batch):
    result = jax.device_get(evaluator(params, keys[i:i + batch]))
    if isinstance(result, tuple):
      result, (qpos, _) = result
      recorded = qpos if recorded is None else recorded
    outs.append(result)
  out = {k: np.concatenate([o[k] for o in outs])[:episodes] for k in outs[0]}
  return out, recorded
