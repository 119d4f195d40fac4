"""The residual wrapper: a zero residual reproduces the prior exactly."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.base import Env, State

from mjx_tactile.envs.residual_wrapper import ResidualWrapper

pytestmark = pytest.mark.slow   # compiles the peg env's step


def _prior(state):
  """A frozen state-feedback prior: descend, and steer by the left pad's shear."""
  shear = jnp.mean(state.obs["tactile"][0, :, 1])
  descend = jnp.array([0.0, 0.0, -0.8, 0.0, 0.0, 0.0])
  return jnp.clip(descend + shear * jnp.array([0.1, 0, 0, 0, 0, 0]), -1, 1)


def test_zero_residual_is_exactly_the_prior(env):
  wrapped = ResidualWrapper(env, _prior, alpha=0.3)

  def run_wrapped(rng):
    state = wrapped.reset(rng)
    def body(s, _):
      s = wrapped.step(s, jnp.zeros(6))
      return s, (s.pipeline_state.qpos, s.info["executed_action"])
    return jax.lax.scan(body, state, None, length=3)[1]

  def run_prior(rng):
    state = env.reset(rng)
    def body(s, _):
      a = _prior(s)
      s = env.step(s, a)
      return s, (s.pipeline_state.qpos, a)
    return jax.lax.scan(body, state, None, length=3)[1]

  rng = jax.random.PRNGKey(0)
  (q_w, a_w), (q_p, a_p) = jax.jit(run_wrapped)(rng), jax.jit(run_prior)(rng)
  np.testing.assert_array_equal(np.asarray(a_w), np.asarray(a_p))
  np.testing.assert_array_equal(np.asarray(q_w), np.asarray(q_p))


class _Recorder(Env):
  """A stand-in env that keeps the action it was stepped with (no physics to compile)."""

  def reset(self, rng):
    return State(pipeline_state=jnp.zeros(()), obs=jnp.zeros(2), reward=jnp.zeros(()),
                 done=jnp.zeros(()), metrics={}, info={"last": jnp.zeros(6)})

  def step(self, state, action):
    return state.replace(info={**state.info, "last": action})

  observation_size, action_size, backend = 2, 6, "none"


def test_residual_is_scaled_and_clipped_and_alpha_checked(env):
  wrapped = ResidualWrapper(_Recorder(), lambda s: jnp.full(6, 0.9), alpha=0.5)
  state = wrapped.reset(jax.random.PRNGKey(1))
  out = jax.jit(wrapped.step)(state, jnp.array([0.1, -1.0, 1.0, 0.0, 0.0, 0.0]))
  expected = [0.95, 0.4, 1.0, 0.9, 0.9, 0.9]
  np.testing.assert_allclose(out.info["executed_action"], expected, rtol=1e-6)
  np.testing.assert_allclose(out.info["last"], expected, rtol=1e-6)   # what the env got
  # prior_gain 0: the policy acts alone, and the prior's fields read zero
  alone = ResidualWrapper(_Recorder(), lambda s: (jnp.full(6, 0.9), jnp.ones(())), alpha=1.0,
                          prior_gain=0.0)
  out = alone.step(alone.reset(jax.random.PRNGKey(2)), jnp.full(6, 0.25))
  np.testing.assert_allclose(out.info["executed_action"], 0.25)
  assert float(out.info["prior_distance"]) == 0.0
  # reset_with overrides alpha for one episode (the evaluator's prior-alone run)
  s = wrapped.reset_with(jax.random.PRNGKey(3), 0.0, 1.0)
  np.testing.assert_allclose(wrapped.step(s, jnp.ones(6)).info["executed_action"], 0.9)
  with pytest.raises(ValueError, match="alpha"):
    ResidualWrapper(env, _prior, alpha=1.5)
  with pytest.raises(ValueError, match="prior_gain"):
    ResidualWrapper(env, _prior, alpha=0.5, prior_gain=0.5)
