"""Residual wrapper: executed action = clip(prior(state) + alpha * residual, -1, 1).

The prior is a frozen, pure JAX function of the env state (a retrieval policy over the
observation history, say) evaluated inside the jitted step, so an RL agent sees an
ordinary env whose action is the residual. A zero residual reproduces the prior exactly.
The prior's action is exposed in `state.info["prior_action"]` for observation builders.
"""

from typing import Callable

import jax
import jax.numpy as jnp
from brax.envs.base import Env, State, Wrapper

PriorFn = Callable[[State], jax.Array]   # env state -> prior action [A] in [-1, 1]


class ResidualWrapper(Wrapper):

  def __init__(self, env: Env, prior_fn: PriorFn, alpha: float):
    if not 0.0 <= alpha <= 1.0:
      raise ValueError(f"alpha (the residual scale) must be in [0, 1], got {alpha}")
    super().__init__(env)
    self._prior_fn = prior_fn
    self._alpha = alpha

  def reset(self, rng: jax.Array) -> State:
    state = self.env.reset(rng)
    prior = self._prior_fn(state)
    return state.replace(info={**state.info, "prior_action": prior,
                               "executed_action": jnp.zeros_like(prior)})

  def step(self, state: State, residual: jax.Array) -> State:
    # the prior of this state was computed once, when the state was made
    action = jnp.clip(state.info["prior_action"] + self._alpha * residual, -1.0, 1.0)
    nxt = self.env.step(state, action)
    return nxt.replace(info={**nxt.info, "prior_action": self._prior_fn(nxt),
                             "executed_action": action})
