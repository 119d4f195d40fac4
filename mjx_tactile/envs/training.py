"""Training wrappers for brax PPO (`ppo.train(..., wrap_env_fn=wrap_for_training)`).

brax's own AutoResetWrapper restarts a finished env from the state it was first reset
to and keeps the finished episode's `info`. Here every episode is new: a finished env is
reset with a fresh key (a new hole placement, new noise), and its whole state, `info`
included, is replaced, except the episode bookkeeping that PPO reads for the finished
step (truncation, episode metrics).
"""

import jax
import jax.numpy as jnp
from brax.envs.base import Env, State, Wrapper
from brax.envs.wrappers.training import EpisodeWrapper, VmapWrapper

KEPT_ON_RESET = ("truncation", "episode_done", "episode_metrics")


class FreshAutoResetWrapper(Wrapper):
  """Batched auto-reset with a fresh episode per reset (wraps a VmapWrapper)."""

  def reset(self, rng: jax.Array) -> State:
    state = self.env.reset(rng)
    keys = jax.vmap(lambda k: jax.random.fold_in(k, 1))(rng)
    return state.replace(info={**state.info, "reset_key": keys})

  def step(self, state: State, action: jax.Array) -> State:
    stepped = self.env.step(state, action)
    split = jax.vmap(jax.random.split)(stepped.info["reset_key"])
    fresh = self.env.reset(split[:, 1])
    done = stepped.done > 0

    def pick(new, old):
      mask = jnp.reshape(done, done.shape + (1,) * (old.ndim - done.ndim))
      return jnp.where(mask, new, old)

    info = {k: (v if k in KEPT_ON_RESET else jax.tree.map(pick, fresh.info[k], v))
            for k, v in stepped.info.items() if k != "reset_key"}
    info["reset_key"] = split[:, 0]
    return stepped.replace(pipeline_state=jax.tree.map(pick, fresh.pipeline_state,
                                                       stepped.pipeline_state),
                           obs=jax.tree.map(pick, fresh.obs, stepped.obs), info=info)


def wrap_for_training(env: Env, episode_length: int, action_repeat: int = 1,
                      randomization_fn=None) -> Env:
  """EpisodeWrapper -> VmapWrapper -> FreshAutoResetWrapper (brax's `wrap_env_fn`)."""
  if randomization_fn is not None:
    raise ValueError("randomization_fn is not supported: PegInsertion randomises in reset")
  return FreshAutoResetWrapper(VmapWrapper(EpisodeWrapper(env, episode_length, action_repeat)))
