"""Training wrappers for brax PPO (`ppo.train(..., wrap_env_fn=wrap_for_training)`).

brax's own AutoResetWrapper restarts a finished env from the state it was first reset
to and keeps the finished episode's `info`. Here every episode is new: a finished env is
reset with a fresh key (a new hole placement, new noise), and its whole state, `info`
included, is replaced, except the episode bookkeeping that PPO reads for the finished
step (truncation, episode metrics). `PooledAutoResetWrapper` does the same from starts
drawn once per env, so that the training step compiles no reset.
"""

import functools

import jax
import jax.numpy as jnp
from brax.envs.base import Env, State, Wrapper
from brax.envs.wrappers.training import EpisodeWrapper, VmapWrapper

KEPT_ON_RESET = ("truncation", "episode_done", "episode_metrics")


def _where_done(done: jax.Array, new: jax.Array, old: jax.Array) -> jax.Array:
  """`new` where the env is done ([B] mask broadcast over `old`'s trailing axes), else `old`."""
  return jnp.where(jnp.reshape(done, done.shape + (1,) * (old.ndim - done.ndim)), new, old)


def _restart_finished(stepped: State, fresh: State) -> State:
  """`stepped` [B] with every finished env's pipeline state, obs and info taken from
  `fresh` [B], except the KEPT_ON_RESET info that PPO reads for the finished step."""
  pick = functools.partial(_where_done, stepped.done > 0)
  info = {k: (v if k in KEPT_ON_RESET else jax.tree.map(pick, fresh.info[k], v))
          for k, v in stepped.info.items()}
  return stepped.replace(pipeline_state=jax.tree.map(pick, fresh.pipeline_state,
                                                     stepped.pipeline_state),
                         obs=jax.tree.map(pick, fresh.obs, stepped.obs), info=info)


def _without(state: State, keys: tuple[str, ...]) -> State:
  return state.replace(info={k: v for k, v in state.info.items() if k not in keys})


class FreshAutoResetWrapper(Wrapper):
  """Batched auto-reset with a fresh episode per reset (wraps a VmapWrapper)."""

  def reset(self, rng: jax.Array) -> State:
    state = self.env.reset(rng)
    keys = jax.vmap(lambda k: jax.random.fold_in(k, 1))(rng)
    return state.replace(info={**state.info, "reset_key": keys})

  def step(self, state: State, action: jax.Array) -> State:
    stepped = self.env.step(state, action)
    split = jax.vmap(jax.random.split)(stepped.info["reset_key"])
    restarted = _restart_finished(_without(stepped, ("reset_key",)),
                                  self.env.reset(split[:, 1]))
    return restarted.replace(info={**restarted.info, "reset_key": split[:, 0]})


class ZeroResetEnv(Wrapper):
  """A stand-in `eval_env` for brax PPO with run_evals=False. brax still builds an
  Evaluator then, whose constructor compiles and runs the eval env's reset for its envs:
  for PegInsertion a program around `mjx.forward`, 72 s on 2 loaded CPU cores (NOTES,
  Session 58). This reset returns zero observations of `env`'s size and traces nothing
  of `env`; it never steps."""

  def reset(self, rng: jax.Array) -> State:
    del rng
    size = self.env.observation_size
    obs = (jnp.zeros(size) if isinstance(size, int)
           else jax.tree.map(lambda shape: jnp.zeros(shape), size,
                             is_leaf=lambda x: isinstance(x, tuple)))
    return State(pipeline_state=None, obs=obs, reward=jnp.zeros(()), done=jnp.zeros(()),
                 metrics={}, info={})

  def step(self, state: State, action: jax.Array) -> State:
    raise NotImplementedError("ZeroResetEnv stands in for an evaluation brax never runs "
                              "(run_evals=False); it has no step")


POOL_KEYS = ("reset_pool", "reset_next")


class PooledAutoResetWrapper(Wrapper):
  """Batched auto-reset from `pool_size` fresh starts per env, drawn once by `reset`: a
  finished env takes the next start of its pool, in turn. The step then holds no reset
  (PegInsertion's holds a full `mjx.forward`): the residual task's training step took
  41-47 s to trace and compile on CPU with a fresh reset, 24-30 s pooled (NOTES, Session
  56). Each env sees `pool_size` distinct starts over a run instead of a new one per
  episode, and the pool's states stay in memory ([B, pool_size] copies of the env
  state)."""

  def __init__(self, env: Env, pool_size: int):
    super().__init__(env)
    if pool_size < 1:
      raise ValueError(f"ppo.reset_pool must be >= 1 for a pooled reset, got {pool_size}")
    self.pool_size = pool_size

  def reset(self, rng: jax.Array) -> State:
    keys = jax.vmap(lambda k: jax.random.split(k, self.pool_size + 1))(rng)   # [B, P + 1, 2]
    # one reset over all the starts (a second call would compile the reset again)
    starts = jax.vmap(self.env.reset, in_axes=1, out_axes=1)(keys)           # [B, P + 1, ...]
    state = jax.tree.map(lambda x: x[:, 0], starts)
    return state.replace(info={**state.info,
                               "reset_pool": jax.tree.map(lambda x: x[:, 1:], starts),
                               "reset_next": jnp.zeros(rng.shape[:1], jnp.int32)})

  def step(self, state: State, action: jax.Array) -> State:
    pool, taken = state.info["reset_pool"], state.info["reset_next"]
    stepped = self.env.step(_without(state, POOL_KEYS), action)
    slot = taken % self.pool_size
    fresh = jax.tree.map(lambda x: jax.vmap(lambda per_env, i: per_env[i])(x, slot), pool)
    restarted = _restart_finished(stepped, fresh)
    return restarted.replace(info={**restarted.info, "reset_pool": pool,
                                   "reset_next": taken + (stepped.done > 0).astype(jnp.int32)})


def wrap_for_training(env: Env, episode_length: int, action_repeat: int = 1,
                      randomization_fn=None, reset_pool: int = 0) -> Env:
  """EpisodeWrapper -> VmapWrapper -> FreshAutoResetWrapper (brax's `wrap_env_fn`), or
  PooledAutoResetWrapper with `reset_pool` starts per env when it is > 0."""
  if randomization_fn is not None:
    raise ValueError("randomization_fn is not supported: PegInsertion randomises in reset")
  batched = VmapWrapper(EpisodeWrapper(env, episode_length, action_repeat))
  if reset_pool:
    return PooledAutoResetWrapper(batched, reset_pool)
  return FreshAutoResetWrapper(batched)
