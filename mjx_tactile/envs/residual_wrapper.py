"""Residual wrapper: executed action = clip(prior_gain * prior(state) + alpha * residual, -1, 1).

The prior is a frozen, pure JAX function of the env state (a retrieval policy over the
observation history, say) evaluated inside the jitted step, so an RL agent sees an
ordinary env whose action is the residual. A zero residual reproduces the prior exactly.
`alpha` and `prior_gain` live in `state.info` (set at reset from the constructor), so one
compiled rollout can evaluate the prior alone (alpha 0), a residual, or a policy with no
prior (prior_gain 0). The prior's action and retrieval distance are exposed in
`state.info["prior_action"]` and `["prior_distance"]` for observation builders.
"""

from typing import Callable

import jax
import jax.numpy as jnp
from brax.envs.base import Env, State, Wrapper

# env state -> prior action [A] in [-1, 1], or (action [A], retrieval distance [])
PriorFn = Callable[[State], jax.Array | tuple[jax.Array, jax.Array]]


class ResidualWrapper(Wrapper):

  def __init__(self, env: Env, prior_fn: PriorFn, alpha: float, prior_gain: float = 1.0):
    if not 0.0 <= alpha <= 1.0:
      raise ValueError(f"alpha (the residual scale) must be in [0, 1], got {alpha}")
    if prior_gain not in (0.0, 1.0):
      raise ValueError(f"prior_gain must be 0 (no prior) or 1, got {prior_gain}")
    super().__init__(env)
    self._prior_fn = prior_fn
    self._alpha = alpha
    self._prior_gain = prior_gain

  def _prior(self, state: State, gain: jax.Array) -> dict:
    out = self._prior_fn(state)
    action, distance = out if isinstance(out, tuple) else (out, jnp.zeros(()))
    return {"prior_action": gain * action, "prior_distance": gain * distance}

  def reset(self, rng: jax.Array) -> State:
    return self.reset_with(rng, self._alpha, self._prior_gain)

  def reset_with(self, rng: jax.Array, alpha, prior_gain,
                 randomization: dict | None = None) -> State:
    """`reset` with alpha and prior_gain given as (traceable) values for this episode, and
    optionally the base env's runtime randomization (PegInsertion.reset)."""
    state = self.env.reset(rng, randomization) if randomization else self.env.reset(rng)
    gain = jnp.asarray(prior_gain, jnp.float32)
    prior = self._prior(state, gain)
    return state.replace(info={
        **state.info, **prior, "alpha": jnp.asarray(alpha, jnp.float32),
        "prior_gain": gain, "executed_action": jnp.zeros_like(prior["prior_action"])})

  def step(self, state: State, residual: jax.Array) -> State:
    # the prior of this state was computed once, when the state was made
    action = jnp.clip(state.info["prior_action"] + state.info["alpha"] * residual, -1.0, 1.0)
    nxt = self.env.step(state, action)
    return nxt.replace(info={**nxt.info, **self._prior(nxt, state.info["prior_gain"]),
                             "executed_action": action})
