"""The residual insertion task assembled: the env stack of
`mjx_tactile.envs.residual_insertion` with a frozen retrieval prior
(`models.retrieval_prior`), optionally over masked-trajectory-encoder features
(`models.encoder_prior`), and optimal-transport alignment to the demonstrations
(`models.optimal_transport`) as the expert reward.
"""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
from ml_collections import config_dict

from mjx_tactile.envs import residual_insertion as task_env
from models import encoder_prior, optimal_transport, retrieval_prior

ANCHORS = ("target", "measured")


def measured_anchor(base):
  """`state -> [6]` action that first moves PegInsertion `base`'s hand position target
  onto the measured hand position, so that a prior's delta is taken from where the hand
  is, as the demonstrations' measured deltas were. Without it a hand blocked by the
  surface keeps the deltas that did not happen, and the target ratchets into the surface."""
  scale = base.config.action_scale.position

  def correction(state):
    error = base.hand_tracking_error(state)
    return jnp.concatenate([error[:3] / scale, jnp.zeros(3)])
  return correction


def prior_fn(prior: retrieval_prior.RetrievalPrior,
             encoder: encoder_prior.WindowEncoder | None = None, anchor_fn=None):
  """`state -> (action [6], nearest distance [])` of `prior` queried on a TaskContext
  state: hand pose relative to the believed hole, tared taxels and F/T, audio, and (when
  the memory has an "encoder" input) the encoder's embedding of the history window.
  `anchor_fn(state) -> [6]`, when given, is added to the action (`measured_anchor`)."""
  def act(state):
    obs, info = state.obs, state.info
    query = retrieval_prior.query_inputs(
        task_env.hand_relative(obs, info), obs["tactile"] - info["tactile_rest"],
        obs["ft"] - info["ft_rest"], obs.get("audio"))
    if encoder is not None:
      window = task_env.encoder_window(info["history"], info, encoder.window, encoder.pad)
      query["encoder"] = encoder.encode(window)[0]
    action, distance = prior.act(query, jax.random.fold_in(info["rng"], info["step_count"]))
    if anchor_fn is not None:
      action = action + anchor_fn(state)
    return action, distance
  return act


def alignment_reward(cfg: config_dict.ConfigDict) -> task_env.AlignmentReward:
  """The OT step reward with the task's epsilon and Sinkhorn iterations."""
  return functools.partial(optimal_transport.ot_step_reward, epsilon=cfg.reward.ot_epsilon,
                           iterations=cfg.reward.ot_iterations)


def build(base, cfg: config_dict.ConfigDict, prior=None, demos=None, alpha: float | None = None,
          prior_gain: float = 1.0, encoder=None,
          anchor: str = "target") -> task_env.ResidualInsertion:
  """The full task over `base` (a PegInsertion). `prior` is a
  `models.retrieval_prior.RetrievalPrior`; with None (or prior_gain 0) there is no prior
  and the policy acts alone (alpha defaults to 1 then). `encoder`, a
  `models.encoder_prior.WindowEncoder`, embeds the history window for a prior whose
  memory has an "encoder" input. `demos` (robot-rate) are the expert reward's reference.
  `anchor` "measured" takes the prior's deltas from the measured hand position
  (`measured_anchor`), "target" from the actuator target."""
  if prior is not None and "encoder" in prior.names:
    if encoder is None:
      raise ValueError("the prior's memory holds encoder features: pass its WindowEncoder")
    if encoder.window > cfg.history:
      raise ValueError(f"history ({cfg.history}) must be >= the encoder window ({encoder.window})")
  check_anchor(anchor)
  anchor_fn = measured_anchor(base) if anchor == "measured" else None
  act = None if prior is None else prior_fn(prior, encoder, anchor_fn)
  reward = alignment_reward(cfg) if cfg.reward.scheme != "task" else None
  return task_env.stack(base, cfg, act, demos, reward, alpha, prior_gain)


_MODALITY_SUFFIX = {"T": "T", "A": "A", "TA": "T+A"}


@dataclasses.dataclass(frozen=True)
class Variant:
  """What one row of the main job trains and evaluates: the prior alone, PPO from scratch
  (no prior), or a residual over the prior; its reward scheme and its modality."""
  kind: str            # "prior", "ppo" or "residual"
  reward: str = "task"   # reward scheme: task_env.REWARD_SCHEMES
  modality: str = "T"  # "T", "A" or "T+A"

  @classmethod
  def parse(cls, name: str) -> "Variant":
    """'prior' (the T prior), 'prior_<A|TA>', 'ppo', or
    'residual_<task|expert|hybrid>[_<T|A|TA>]'."""
    if name in ("prior", "ppo"):
      return cls(name)
    parts = name.split("_")
    if len(parts) == 2 and parts[0] == "prior" and parts[1] in ("A", "TA"):
      return cls("prior", modality=_MODALITY_SUFFIX[parts[1]])
    if (len(parts) in (2, 3) and parts[0] == "residual" and parts[1] in task_env.REWARD_SCHEMES
        and (len(parts) == 2 or parts[2] in _MODALITY_SUFFIX)):
      return cls("residual", parts[1], _MODALITY_SUFFIX[parts[2]] if len(parts) == 3 else "T")
    raise ValueError(f"unknown variant {name!r}: use 'prior', prior_<A|TA>, 'ppo' or "
                     f"residual_<scheme>[_<modality>] with scheme in "
                     f"{task_env.REWARD_SCHEMES} and modality in T, A, TA")

  @property
  def needs_audio(self) -> bool:
    return self.modality in ("A", "T+A")

  @property
  def prior_name(self) -> str:
    """The name of the prior retrieving on this variant's modality."""
    return "prior" if self.modality == "T" else "prior_" + self.modality.replace("+", "")


def task_config(cfg: config_dict.ConfigDict, variant: Variant) -> config_dict.ConfigDict:
  """`cfg` (the task config) with the variant's reward scheme and modality. The PPO
  baseline keeps the prior fields in its observation, zeroed by prior_gain 0, so that
  every variant of a modality shares one observation layout and one evaluator."""
  task = config_dict.ConfigDict(cfg.to_dict())
  task.reward.scheme = variant.reward
  task.modality = variant.modality
  return task


@dataclasses.dataclass(frozen=True)
class Prior:
  """A modality's frozen prior with what built it."""
  policy: retrieval_prior.RetrievalPrior
  demos: object                                 # retarget.RobotRateDemos
  encoder: encoder_prior.WindowEncoder | None = None
  anchor: str = "target"                        # ANCHORS: what its deltas move from


def check_anchor(anchor: str) -> None:
  if anchor not in ANCHORS:
    raise ValueError(f"prior.anchor must be one of {ANCHORS}, got {anchor!r}")


def env_for_variant(base, task_cfg: config_dict.ConfigDict, variant: Variant, prior: Prior):
  """The env a variant trains and is evaluated on: the residual task over its modality's
  prior, or for PPO the prior-free task."""
  task = task_config(task_cfg, variant)
  if variant.kind == "ppo":
    return build(base, task, None, prior.demos if task.reward.scheme != "task" else None)
  return build(base, task, prior.policy, prior.demos, encoder=prior.encoder, anchor=prior.anchor)


def build_prior(demos, modality: str, k: int, mode: str,
                encoder: encoder_prior.WindowEncoder | None = None, windows: dict | None = None,
                chunk: int = 256, anchor: str = "target") -> Prior:
  """The frozen prior over robot-rate `demos` retrieving on `modality`. With `encoder`,
  its embeddings of `windows` (stream -> [M, H, ...], from
  `mjx_tactile.datasets.windows.memory_windows`) replace the raw taxels and F/T. `anchor`:
  see `build`."""
  check_anchor(anchor)
  steps = retrieval_prior.memory_steps(demos)
  if encoder is not None:
    encode = jax.jit(encoder.encode)
    steps["encoder"] = np.concatenate([
        np.asarray(encode({k_: v[i:i + chunk] for k_, v in windows.items()}))
        for i in range(0, len(windows["action"]), chunk)])
  policy = retrieval_prior.RetrievalPrior.create(
      steps, retrieval_prior.inputs_for(modality, encoder is not None), k=k, mode=mode)
  return Prior(policy, demos, encoder, anchor)
