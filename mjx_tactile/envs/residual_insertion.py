"""The residual-RL insertion task env (MimicTouch appendix E, in simulation).

  PegInsertion (robot) -> TaskContext -> ResidualWrapper(prior_fn) -> ResidualInsertion

`TaskContext` adds what a real cell knows: a hole-position estimate with a few mm of
error (a human, and the expert, know roughly where the hole is), F/T, taxel and
pad-shear tares taken at reset, and a short history of observations and executed actions.
`ResidualInsertion` gives the reward (task-based, expert-aligned optimal transport, or
both), the safety limit (penalise and terminate above `force_limit` on the pads or at the
wrist), and a flat observation vector for brax's MLP networks.

The prior and the trajectory-alignment reward are functions passed in (`stack`), so this
module knows no model: `tasks.residual_insertion` joins it with the retrieval prior, the
window encoder and optimal transport.

Shapes: P pads, N taxels per pad, H history steps, D demonstrations, T demo steps.
"""

import functools
from typing import Callable

import jax
import jax.numpy as jnp
from brax.envs.base import Env, State, Wrapper
from ml_collections import config_dict

from core.numerics import safe_norm
from mjx_tactile.envs.residual_wrapper import PriorFn, ResidualWrapper

# (agent features [W, F] oldest first, valid [W], demonstration segment [V, F]) -> reward []
AlignmentReward = Callable[[jax.Array, jax.Array, jax.Array], jax.Array]

REWARD_SCHEMES = ("task", "expert", "hybrid")
MODALITIES = ("none", "T", "A", "T+A")


def default_config() -> config_dict.ConfigDict:
  return config_dict.create(
      hole_estimate_noise=0.002,   # m, std of the believed hole position per axis
      hole_estimate_clip=0.004,    # m, clip of that error
      history=8,                   # steps of observations and actions kept in info
      alpha=0.5,                   # residual scale
      modality="T",                # what the policy observes beyond poses: none, T, A, T+A
      observe_prior=True,          # prior action and retrieval distance in the observation
      reward=config_dict.create(
          scheme="hybrid",         # task, expert, or hybrid
          progress=20.0,           # x change of -(tip to goal distance) / progress_scale
          progress_scale=0.01,     # m
          success=20.0,
          force=0.2,               # x max(0, force - force_limit / 2) / force_limit
          jerk=0.05,               # x |a_t - 2 a_{t-1} + a_{t-2}|^2 of executed actions
          safety=-10.0,            # once, when the force limit is crossed
          blowup=-10.0,
          expert=0.2,              # x the OT step reward: the prior's OT return is then ~-9 an
                                   # episode (median), ROT's scale; at 1.0 it outweighed the task
          ot_window=8,             # agent steps aligned to the demonstration
          ot_demos=3,              # nearest demonstrations (by hole offset) compared
          ot_epsilon=0.05,
          ot_iterations=30,
          # a safety stop or blow-up also charges the expert term for every step it cuts
          # off, as if the stopped robot stood there while the demonstrations finish: OT
          # rewards are <= 0, so without this, stopping early is what PPO learns
          charge_stopped_steps=True,
          # ... and gives back the progress reward it has earned, so that an episode's
          # shaping sums to zero unless it ends in time (Ng et al.'s constant terminal
          # potential); without this, diving into the surface until the force limit
          # earns ~+20 a cm of descent, which is what PPO from scratch learns
          forfeit_progress_on_stop=True,
      ),
      force_limit=10.0,            # N, on each pad's shear load and at the wrist
      terminate_on_force=True,
  )


def validate(cfg: config_dict.ConfigDict) -> None:
  if cfg.reward.scheme not in REWARD_SCHEMES:
    raise ValueError(f"reward.scheme must be one of {REWARD_SCHEMES}, got {cfg.reward.scheme!r}")
  if cfg.modality not in MODALITIES:
    raise ValueError(f"modality must be one of {MODALITIES}, got {cfg.modality!r}")
  if not 0.0 <= cfg.alpha <= 1.0:
    raise ValueError(f"alpha must be in [0, 1], got {cfg.alpha}")
  if cfg.history < max(3, cfg.reward.ot_window):
    raise ValueError(f"history ({cfg.history}) must be >= max(3, reward.ot_window "
                     f"= {cfg.reward.ot_window})")
  if cfg.force_limit <= 0:
    raise ValueError(f"force_limit must be > 0 N, got {cfg.force_limit}")


def stop_charge(end_reward: jax.Array, stopped: jax.Array, steps_left: jax.Array) -> jax.Array:
  """[] what an episode that stopped early (`stopped`) forfeits in expert-aligned reward:
  `end_reward`, the OT reward of standing still where it stopped once the demonstrations
  have finished, for each of the `steps_left` steps it cuts off."""
  return jnp.where(stopped, steps_left * end_reward, 0.0)


def progress_reward(potential: jax.Array, prev_potential: jax.Array, start_potential: jax.Array,
                    stopped: jax.Array, blowup: jax.Array, forfeit: bool) -> jax.Array:
  """[] the shaping term of one step before its weight: the change of potential; nothing
  on a blow-up (its state is not physical); with `forfeit`, on a stop, minus all the
  progress earned before it (`prev_potential - start_potential`)."""
  change = jnp.where(blowup, 0.0, potential - prev_potential)
  if forfeit:
    change = jnp.where(stopped, start_potential - prev_potential, change)
  return change


def pad_shear(tactile: jax.Array) -> jax.Array:
  """[P, 2] total tangential force of each pad from taxel forces [P, N, 3]."""
  return jnp.sum(tactile[..., 1:], axis=-2)


def contact_load(obs: dict, info: dict) -> jax.Array:
  """[] the largest of the wrist force change and each pad's shear-load change, N."""
  wrist = safe_norm(obs["ft"][:3] - info["ft_rest"][:3])
  pads = safe_norm(pad_shear(obs["tactile"]) - info["shear_rest"])
  return jnp.maximum(wrist, jnp.max(pads))


def force_stop(load: jax.Array, blowup: jax.Array, force_limit: float,
               terminate_on_force: bool) -> tuple[jax.Array, jax.Array]:
  """(unsafe [], stopped []) of one step: `unsafe`, the load crossed `force_limit` (counted
  as a safety stop whether or not it ends the episode; a blow-up's load is not); `stopped`,
  the episode ends here by a stop: an unsafe step when `terminate_on_force`, or a blow-up."""
  unsafe = (load > force_limit) & ~blowup
  return unsafe, (unsafe & terminate_on_force) | blowup


class TaskContext(Wrapper):
  """Hole estimate, tares and an H-step history (`info["history"]`, oldest first)."""

  def __init__(self, env: Env, cfg: config_dict.ConfigDict):
    super().__init__(env)
    self._cfg = cfg

  def _frame(self, obs: dict, action: jax.Array) -> dict:
    frame = {"tactile": obs["tactile"], "ft": obs["ft"], "ee_pose": obs["ee_pose"],
             "gripper_pose": obs["gripper_pose"], "action": action}
    if "audio" in obs:
      frame["audio"] = jnp.mean(obs["audio"], axis=0)
    return frame

  def reset(self, rng: jax.Array, randomization: dict | None = None) -> State:
    rng_env, rng_hole = jax.random.split(rng)
    state = self.env.reset(rng_env, randomization) if randomization else self.env.reset(rng_env)
    error = jnp.clip(self._cfg.hole_estimate_noise * jax.random.normal(rng_hole, (2,)),
                     -self._cfg.hole_estimate_clip, self._cfg.hole_estimate_clip)
    hole_estimate = state.info["hole_pos"].at[:2].add(error)
    frame = self._frame(state.obs, jnp.zeros(6))
    h = self._cfg.history
    history = jax.tree.map(lambda x: jnp.broadcast_to(x, (h,) + x.shape), frame)
    history["valid"] = jnp.zeros(h, bool).at[-1].set(True)
    info = {**state.info, "hole_estimate": hole_estimate, "ft_rest": state.obs["ft"],
            "shear_rest": pad_shear(state.obs["tactile"]), "tactile_rest": state.obs["tactile"],
            "history": history}
    return state.replace(info=info)

  def step(self, state: State, action: jax.Array) -> State:
    nxt = self.env.step(state, action)
    frame = self._frame(nxt.obs, action)
    frame["valid"] = jnp.ones((), bool)
    roll = lambda hist, new: jnp.concatenate([hist[1:], new[None]], axis=0)
    history = jax.tree.map(roll, state.info["history"], frame)
    return nxt.replace(info={**nxt.info, "history": history})


def hand_relative(obs: dict, info: dict) -> jax.Array:
  """[3] hand position minus the believed hole position, m."""
  return obs["ee_pose"][:3] - info["hole_estimate"]


def encoder_window(history: dict, info: dict, window: int, pad: int) -> dict:
  """The window ending now from a TaskContext history (stream -> [1, H, ...]). A history
  frame holds an observation and the action that led to it; a window pairs each
  observation with the action taken after it, so actions shift by one and the current
  one (unknown yet, and masked by the encoder) is zero."""
  h = jax.tree.map(lambda x: x[-window:], history)
  hole = info["hole_estimate"]
  action = jnp.concatenate([h["action"][1:], jnp.zeros((1, 6))], axis=0)
  out = {"taxels": h["tactile"][:, pad] - info["tactile_rest"][pad], "action": action,
         "ft": h["ft"] - info["ft_rest"],
         "arm": jnp.concatenate([h["ee_pose"][:, :3] - hole, h["ee_pose"][:, 3:]], -1),
         "gripper": jnp.concatenate([h["gripper_pose"][:, :3] - hole, h["gripper_pose"][:, 3:]],
                                    -1)}
  return jax.tree.map(lambda x: x[None], out)


def ot_features(hand_rel: jax.Array, tactile: jax.Array, tactile_rest: jax.Array) -> jax.Array:
  """[..., 5] features the expert-aligned reward compares: hand position relative to the
  hole (cm) and each pad's normal-force change (per 10 N)."""
  normal = jnp.sum(tactile[..., 0], axis=-1) - tactile_rest
  return jnp.concatenate([100.0 * hand_rel, normal / 10.0], axis=-1)


class ResidualInsertion(Wrapper):
  """Reward, safety and the flat observation over a ResidualWrapper'd TaskContext.

  `demos`: the expert-aligned reward's reference, from `retarget.load_robot_rate`:
  hand_rel [D, T, 3], tactile [D, T, P, N, 3], hole_pos [D, 3]. `alignment_reward` scores
  the newest step of the agent's window against a demonstration segment (optimal
  transport in `tasks.residual_insertion`).
  """

  def __init__(self, env: Env, base, cfg: config_dict.ConfigDict, demos=None,
               alignment_reward: AlignmentReward | None = None):
    validate(cfg)
    super().__init__(env)
    self._base = base     # the PegInsertion at the bottom of the stack
    self._cfg = cfg
    episode_length = base.config.episode_length
    self._episode_length = episode_length
    self._goal = jnp.array([0.0, 0.0, -base.config.success_depth])
    if cfg.reward.scheme != "task":
      if demos is None or alignment_reward is None:
        raise ValueError(f"reward.scheme {cfg.reward.scheme!r} needs demonstrations and an "
                         "alignment reward")
      self._alignment_reward = alignment_reward
      rest = demos.tactile[:, :1, :, :, 0].sum(-1)                     # [D, 1, P]
      feats = ot_features(jnp.asarray(demos.hand_rel), jnp.asarray(demos.tactile), rest)
      self._demo_features = feats                                      # [D, T, 5]
      self._demo_hole = jnp.asarray(demos.hole_pos[:, :2])
      self._ot_demos = min(cfg.reward.ot_demos, int(feats.shape[0]))

  @functools.cached_property
  def observation_size(self) -> int:
    obs = jax.eval_shape(lambda rng: self.reset(rng).obs, jax.ShapeDtypeStruct((2,), jnp.uint32))
    return int(obs.shape[0])

  def _flat(self, obs: dict, info: dict) -> jax.Array:
    cfg = self._cfg
    parts = [100.0 * hand_relative(obs, info), obs["ee_pose"][3:],
             100.0 * (obs["gripper_pose"][:3] - obs["ee_pose"][:3]), obs["gripper_pose"][3:],
             jnp.atleast_1d(info["step_count"] / self._episode_length)]
    if cfg.modality in ("T", "T+A"):
      parts += [obs["tactile"].reshape(-1) / 10.0, (obs["ft"] - info["ft_rest"]) / 10.0]
    if cfg.modality in ("A", "T+A"):
      parts.append(jnp.mean(obs["audio"], axis=0) / 10.0)
    if cfg.observe_prior:
      parts += [info["prior_action"], jnp.atleast_1d(info["prior_distance"])]
    return jnp.concatenate([jnp.ravel(p).astype(jnp.float32) for p in parts])

  def _potential(self, state: State) -> jax.Array:
    tip = self._base.tip_in_hole_frame(state)
    return -safe_norm(tip - self._goal) / self._cfg.reward.progress_scale

  def _nearest_demos(self, hole_pos: jax.Array) -> jax.Array:
    d = jnp.sum((self._demo_hole - hole_pos[:2]) ** 2, axis=-1)
    return jnp.argsort(d)[:self._ot_demos]

  def _expert_reward(self, state: State, stopped: jax.Array) -> jax.Array:
    """[] the OT reward of the newest step, plus the stop charge if the episode `stopped`
    early here: the OT reward of standing still at this step against a finished
    demonstration (a window of one repeated point against another, so the transport cost
    is their distance; the nearest of the episode's demonstrations counts), for each step
    cut off."""
    r = self._cfg.reward
    hist = state.info["history"]
    w = r.ot_window
    hand_rel = hist["ee_pose"][-w:, :3] - state.info["hole_pos"]
    feats = ot_features(hand_rel, hist["tactile"][-w:],
                        jnp.sum(state.info["tactile_rest"][..., 0], -1))
    valid = hist["valid"][-w:]
    t = state.info["step_count"]
    horizon = self._demo_features.shape[1]
    idx = jnp.clip(t - w + 1 + jnp.arange(w), 0, horizon - 1)

    def one(d):
      return self._alignment_reward(feats, valid, self._demo_features[d, idx])
    reward = jnp.max(jax.vmap(one)(state.info["demo_index"]))
    if not r.charge_stopped_steps:
      return reward
    ends = self._demo_features[state.info["demo_index"], -1]
    standing = -jnp.min(safe_norm(ends - feats[-1][None]))
    return reward + stop_charge(standing, stopped, self._episode_length - t)

  def reset(self, rng: jax.Array) -> State:
    return self._finish_reset(self.env.reset(rng))

  def reset_with(self, rng: jax.Array, alpha, prior_gain,
                 randomization: dict | None = None) -> State:
    """An episode with its own residual scale and prior gain (one compile evaluates the
    prior alone, residual policies and prior-free policies) and optionally its own runtime
    randomization (one compile evaluates every condition of one scene)."""
    return self._finish_reset(self.env.reset_with(rng, alpha, prior_gain, randomization))

  def _finish_reset(self, state: State) -> State:
    info = {**state.info, "potential": jnp.zeros(())}
    info["potential"] = self._potential(state.replace(info=info))
    info["potential_start"] = info["potential"]
    if self._cfg.reward.scheme != "task":
      info["demo_index"] = self._nearest_demos(info["hole_pos"])
    metrics = {**state.metrics, "force": jnp.zeros(()), "safety_stop": jnp.zeros(()),
               "reward_task": jnp.zeros(()), "reward_expert": jnp.zeros(())}
    return state.replace(obs=self._flat(state.obs, info), info=info, metrics=metrics)

  def step(self, state: State, residual: jax.Array) -> State:
    cfg, r = self._cfg, self._cfg.reward
    nxt = self.env.step(state, residual)
    blowup = nxt.metrics["blowup"] > 0
    success = nxt.metrics["success"] > 0
    force = contact_load(nxt.obs, nxt.info)
    unsafe, stopped = force_stop(force, blowup, cfg.force_limit, cfg.terminate_on_force)
    potential = self._potential(nxt)
    actions = nxt.info["history"]["action"]
    jerk = jnp.sum((actions[-1] - 2 * actions[-2] + actions[-3]) ** 2)
    progress = progress_reward(potential, state.info["potential"], state.info["potential_start"],
                               stopped, blowup, r.forfeit_progress_on_stop)
    task = (r.progress * progress + r.success * success - r.jerk * jerk
            - r.force * jnp.maximum(force - cfg.force_limit / 2, 0.0) / cfg.force_limit
            + r.safety * unsafe + r.blowup * blowup)
    expert = self._expert_reward(nxt, stopped) if r.scheme != "task" else jnp.zeros(())
    reward = {"task": task, "expert": r.expert * expert,
              "hybrid": task + r.expert * expert}[r.scheme]
    reward = jnp.where(jnp.isfinite(reward), reward, r.blowup)
    done = jnp.maximum(nxt.done, stopped.astype(jnp.float32))
    info = {**nxt.info, "potential": potential}
    metrics = {**nxt.metrics, "force": force, "safety_stop": unsafe.astype(jnp.float32),
               "reward_task": task, "reward_expert": expert}
    return nxt.replace(obs=self._flat(nxt.obs, info), reward=reward, done=done, info=info,
                       metrics=metrics)


def stack(base, cfg: config_dict.ConfigDict, prior_fn: PriorFn | None = None, demos=None,
          alignment_reward: AlignmentReward | None = None, alpha: float | None = None,
          prior_gain: float = 1.0) -> ResidualInsertion:
  """The task stack over `base` (a PegInsertion). `prior_fn(state) -> (action [6],
  distance [])` is evaluated on the TaskContext state (its `info` holds the hole estimate,
  tares and history); with None (or prior_gain 0) there is no prior and the policy acts
  alone (alpha defaults to 1 then)."""
  validate(cfg)
  if cfg.modality in ("A", "T+A") and not base.config.audio:
    raise ValueError(f"modality {cfg.modality!r} needs the env's audio: set env audio=True")
  context = TaskContext(base, cfg)
  if prior_fn is None:
    prior_gain = 0.0

    def prior_fn(state):
      return jnp.zeros(6), jnp.zeros(())
  if alpha is None:
    alpha = cfg.alpha if prior_gain else 1.0
  residual = ResidualWrapper(context, prior_fn, alpha=alpha, prior_gain=prior_gain)
  return ResidualInsertion(residual, base, cfg, demos, alignment_reward)
