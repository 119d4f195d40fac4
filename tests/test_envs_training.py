"""FreshAutoResetWrapper: a finished episode restarts fresh, info included; PPO's
bookkeeping of the finished step is kept. Checked on a tiny pure-JAX env."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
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


def test_a_pooled_reset_takes_each_envs_starts_in_turn():
  """Pool of 3 per env: the starts are Counter's draws from the keys the wrapper splits
  (computed here directly); env 0 finishes every 2 steps and walks its pool 0, 1, 2, 0,
  while env 1, whose steps count from a later start, keeps its episode until it is done."""
  env = training.wrap_for_training(Counter(), episode_length=10, reset_pool=3)
  rng = jax.random.split(jax.random.PRNGKey(4), 2)
  state = jax.jit(env.reset)(rng)
  draws = np.array([[float(jax.random.uniform(k, ())) for k in jax.random.split(r, 4)]
                    for r in rng])                                    # [env, 1 + pool]
  np.testing.assert_array_equal(state.pipeline_state, draws[:, 0])
  step = jax.jit(env.step)
  action = jnp.ones((2, 2))
  for expected_slot in (0, 1, 2, 0):
    for _ in range(2):
      state = step(state, action)
    np.testing.assert_array_equal(state.done, 1.0)                     # both finish together
    np.testing.assert_array_equal(state.reward, 1.0)
    np.testing.assert_array_equal(state.pipeline_state, draws[:, 1 + expected_slot])
    np.testing.assert_array_equal(state.info["start"], draws[:, 1 + expected_slot])
    np.testing.assert_array_equal(state.info["count"], 0)
    np.testing.assert_array_equal(state.info["episode_metrics"]["sum_reward"], 2.0)
  # one step in: nobody finished, nothing taken from the pool
  state = step(state, action)
  np.testing.assert_array_equal(state.pipeline_state, draws[:, 1] + 1.0)
  np.testing.assert_array_equal(state.info["reset_next"], 4)


def test_a_pooled_reset_keeps_a_running_env_and_refuses_an_empty_pool():
  env = training.wrap_for_training(Counter(), episode_length=10, reset_pool=2)
  state = env.reset(jax.random.split(jax.random.PRNGKey(5), 2))
  state = state.replace(info={**state.info, "count": jnp.array([1, 0], jnp.int32)})
  stepped = env.step(state, jnp.zeros((2, 2)))
  np.testing.assert_array_equal(stepped.done, [1.0, 0.0])
  np.testing.assert_array_equal(stepped.info["reset_next"], [1, 0])
  np.testing.assert_array_equal(stepped.pipeline_state[1], state.pipeline_state[1] + 1.0)
  np.testing.assert_array_equal(stepped.pipeline_state[0],
                                state.info["reset_pool"].pipeline_state[0, 0])
  with pytest.raises(ValueError, match="ppo.reset_pool must be >= 1"):
    training.PooledAutoResetWrapper(Counter(), 0)


def test_the_placeholder_eval_env_resets_without_calling_the_env():
  calls = []

  class Recorded(Counter):
    def reset(self, rng):
      calls.append(rng)
      return super().reset(rng)

  keys = jax.random.split(jax.random.PRNGKey(1), 3)
  placeholder = training.wrap_for_training(training.ZeroResetEnv(Recorded()), episode_length=10)
  state = jax.jit(placeholder.reset)(keys)
  assert not calls
  np.testing.assert_array_equal(state.obs, np.zeros((3, 2)))
  np.testing.assert_array_equal(state.info["steps"], np.zeros(3))
  with pytest.raises(NotImplementedError, match="run_evals=False"):
    training.ZeroResetEnv(Counter()).step(state, jnp.zeros((3, 2)))
