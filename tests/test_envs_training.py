"""FreshAutoResetWrapper: a finished episode restarts fresh, info included; PPO's
bookkeeping of the finished step is kept. Checked on a tiny pure-JAX env."""

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env, State

from mjx_tactile.envs import training


class Counter(Env):
  """x drawn at reset from the key; done after 2 steps; info carries a nested dict."""

  def reset(self, rng):
    x = jax.random.uniform(rng, ())
    info = {"count": jnp.zeros((), jnp.int32), "start": x, "nested": {"last": jnp.zeros(2)}}
    return State(pipeline_state=x, obs=jnp.stack([x, 0.0]), reward=jnp.zeros(()),
                 done=jnp.zeros(()), metrics={"m": jnp.zeros(())}, info=info)

  def step(self, state, action):
    count = state.info["count"] + 1
    info = {**state.info, "count": count, "nested": {"last": action}}
    return state.replace(pipeline_state=state.pipeline_state + 1.0,
                         obs=jnp.stack([state.pipeline_state + 1.0, count.astype(jnp.float32)]),
                         reward=jnp.ones(()), done=(count >= 2).astype(jnp.float32),
                         metrics={"m": jnp.ones(())}, info=info)

  @property
  def observation_size(self):
    return 2

  @property
  def action_size(self):
    return 2

  @property
  def backend(self):
    return "none"


def test_finished_envs_restart_with_a_fresh_draw_and_fresh_info():
  env = training.wrap_for_training(Counter(), episode_length=10)
  state = jax.jit(env.reset)(jax.random.split(jax.random.PRNGKey(0), 3))
  step = jax.jit(env.step)
  starts = [np.asarray(state.info["start"])]
  action = jnp.ones((3, 2))
  for _ in range(2):
    state = step(state, action)
  # the step that finished: done and reward kept for PPO; the state itself is fresh
  np.testing.assert_array_equal(state.done, 1.0)
  np.testing.assert_array_equal(state.reward, 1.0)
  np.testing.assert_array_equal(state.info["count"], 0)
  np.testing.assert_array_equal(state.info["nested"]["last"], 0.0)
  np.testing.assert_array_equal(state.info["truncation"], 0.0)
  np.testing.assert_array_equal(state.info["episode_metrics"]["sum_reward"], 2.0)
  starts.append(np.asarray(state.info["start"]))
  np.testing.assert_array_equal(state.pipeline_state, starts[-1])   # at the new start
  assert np.all(starts[0] != starts[1])                              # a new draw
  for _ in range(2):
    state = step(state, action)
  starts.append(np.asarray(state.info["start"]))
  assert np.all(starts[1] != starts[2])                              # and again


def test_truncation_is_kept_for_the_finished_step():
  env = training.wrap_for_training(Counter(), episode_length=1)
  state = env.reset(jax.random.split(jax.random.PRNGKey(1), 2))
  state = env.step(state, jnp.zeros((2, 2)))
  np.testing.assert_array_equal(state.info["truncation"], 1.0)
  np.testing.assert_array_equal(state.info["count"], 0)
