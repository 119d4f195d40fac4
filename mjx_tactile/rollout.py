"""Jitted batch rollouts: vmap over B envs, `lax.scan` over T policy steps, auto-reset."""

from typing import Any, Callable

import jax
from brax.envs.base import Env, State
from flax import struct

from core.trees import tree_where

PolicyFn = Callable[[Any, jax.Array], jax.Array]  # (obs, rng) -> action [A]


@struct.dataclass
class Trajectory:
  obs: Any              # pytree of [T, B, ...] observations the actions were taken on
  action: jax.Array     # [T, B, A]
  reward: jax.Array     # [T, B]
  done: jax.Array       # [T, B]
  metrics: dict         # each [T, B]


def make_rollout(env: Env, policy_fn: PolicyFn, batch: int, steps: int):
  """A jitted `rng -> (final State [B], Trajectory [T, B])` for `batch` envs, `steps` steps.

  Envs that finish (done) restart from their own first state, as Brax's AutoResetWrapper
  does, so the batch always holds live episodes.
  """

  def run(rng: jax.Array):
    rng_reset, rng_policy = jax.random.split(rng)
    first = jax.vmap(env.reset)(jax.random.split(rng_reset, batch))

    def body(carry, rng_t):
      state = carry
      action = jax.vmap(policy_fn)(state.obs, jax.random.split(rng_t, batch))
      next_state = jax.vmap(env.step)(state, action)
      record = Trajectory(obs=state.obs, action=action, reward=next_state.reward,
                          done=next_state.done, metrics=next_state.metrics)
      restarted = tree_where(next_state.done > 0, first, next_state)
      return restarted, record

    final, traj = jax.lax.scan(body, first, jax.random.split(rng_policy, steps))
    return final, traj

  return jax.jit(run)


def rollout(env: Env, policy_fn: PolicyFn, rng: jax.Array, batch: int, steps: int
            ) -> tuple[State, Trajectory]:
  """Roll `policy_fn` out in `batch` envs for `steps` policy steps; returns (final, traj)."""
  return make_rollout(env, policy_fn, batch, steps)(rng)
