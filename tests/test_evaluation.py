"""The batched evaluator library: Wilson intervals, scene groups, and the per-episode
metrics of a jitted rollout against a hand-computed toy env."""

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import State

from mjx_tactile import evaluation
from mjx_tactile.envs.peg_insertion import RUNTIME_RANDOMIZATION


def test_wilson_interval_matches_the_formula():
  lo, hi = evaluation.wilson_interval(8, 10)
  z = 1.959964
  p, n = 0.8, 10
  c = (p + z * z / (2 * n)) / (1 + z * z / n)
  h = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
  np.testing.assert_allclose([lo, hi], [c - h, c + h])
  # at 0 or n successes the bounds hold the rate exactly (1000 episodes left 2e-19)
  assert evaluation.wilson_interval(0, 1000)[0] == 0.0
  assert evaluation.wilson_interval(1000, 1000)[1] == 1.0


def test_conditions_of_one_scene_share_an_evaluator_group():
  conditions = [("seen", {"scene.peg_size": 0.015}), ("seen", {"scene.peg_size": 0.02}),
                ("unseen", {"scene.peg_size": 0.01}),
                ("unseen", {"scene.peg_size": 0.015, "randomization.hole_tilt_max": 0.05}),
                ("unseen", {"scene.peg_size": 0.015,
                            "randomization.grasp_misalignment_max": 0.17})]
  groups = evaluation.scene_groups(conditions, RUNTIME_RANDOMIZATION)
  assert [[c for _, c in g] for g in groups] == [
      [conditions[0][1], conditions[3][1], conditions[4][1]], [conditions[1][1]],
      [conditions[2][1]]]
  assert [s for s, _ in groups[0]] == ["seen", "unseen", "unseen"]


def _counter_env():
  """A 1-D toy env: x moves by the action; success once x >= 3; `force` is |action|;
  done (a safety stop) when the action exceeds 2."""
  def reset(key, start):
    del key
    x = jnp.asarray(start, jnp.float32)
    return State(pipeline_state=None, obs=x[None], reward=jnp.zeros(()), done=jnp.zeros(()),
                 metrics={"success": jnp.zeros(()), "force": jnp.zeros(()),
                          "safety_stop": jnp.zeros(()), "blowup": jnp.zeros(())},
                 info={"step_count": jnp.zeros((), jnp.int32)})

  def step(state, action):
    x = state.obs[0] + action
    stop = (action > 2.0).astype(jnp.float32)
    return state.replace(obs=x[None], done=stop, info={"step_count": state.info["step_count"] + 1},
                         metrics={"success": (x >= 3.0).astype(jnp.float32),
                                  "force": jnp.abs(action),
                                  "safety_stop": stop, "blowup": jnp.zeros(())})
  return reset, step


def test_episode_metrics_count_only_the_live_steps():
  reset, step = _counter_env()
  policy = lambda speed, obs: speed        # constant speed
  run = evaluation.make_evaluator(reset, step, policy, episode_length=6, ctrl_dt=0.5)
  keys = jax.random.split(jax.random.PRNGKey(0), 2)
  # speed 1 from 0: x = 1, 2, 3 -> success at step 3 (1.5 s), peak force 1, no stop
  out = jax.device_get(run(jnp.float32(1.0), jnp.float32(0.0), keys))
  np.testing.assert_array_equal(out["success"], [True, True])
  np.testing.assert_allclose(out["time_to_insert"], [1.5, 1.5])
  np.testing.assert_allclose(out["peak_force"], [1.0, 1.0])
  assert not out["safety_stop"].any()
  # speed 2.5: the first step stops the episode (x = 2.5, no success); nothing after counts
  out = jax.device_get(run(jnp.float32(2.5), jnp.float32(0.0), keys))
  assert not out["success"].any() and out["safety_stop"].all()
  assert np.isnan(out["time_to_insert"]).all()
  np.testing.assert_allclose(out["peak_force"], [2.5, 2.5])
  merged = evaluation.evaluate(run, jnp.float32(1.0), jnp.float32(2.0),
                               jax.random.split(jax.random.PRNGKey(1), 5), batch=2)
  np.testing.assert_allclose(merged["time_to_insert"], np.full(5, 0.5))   # x = 3 at step 1
  summary = evaluation.summarise(merged)
  assert summary["successes"] == 5 and summary["episodes"] == 5 and summary["safety_stops"] == 0
  # 5 episodes in batches of 2: the last batch is padded, so batch 2 stays the one compile
  assert run._cache_size() == 1


def test_evaluate_pads_the_last_batch_and_keeps_each_episode_its_own_key():
  """Per-episode results of batched `evaluate` equal one call over all keys, in order,
  for every batch size (3 and 4 leave a short last batch, 9 is more than the episodes)."""
  def run(params, args, keys):
    return {"first": keys[:, 0] + params, "seen": jnp.full(keys.shape[0], args)}
  keys = jax.random.split(jax.random.PRNGKey(2), 7)
  whole = jax.device_get(run(jnp.uint32(1), jnp.int32(keys.shape[0]), keys))
  for batch in (3, 4, 7, 9):
    shapes = []
    counted = lambda p, a, k: (shapes.append(k.shape[0]), run(p, jnp.int32(k.shape[0]), k))[1]
    merged = evaluation.evaluate(counted, jnp.uint32(1), None, keys, batch)
    np.testing.assert_array_equal(merged["first"], whole["first"])
    assert set(shapes) == {min(batch, 7)} and len(merged["seen"]) == 7


def test_evaluate_slices_a_pytree_of_per_episode_values_with_its_keys():
  """Keys with per-episode reset values (train.tameso's directions): each episode keeps
  its own key and value through batching and the padded last batch."""
  def run(params, args, episodes):
    return {"first": episodes["key"][:, 0] + params, "value": episodes["value"] * args}
  keys = jax.random.split(jax.random.PRNGKey(3), 7)
  episodes = {"key": keys, "value": np.arange(7, dtype=np.float32)}
  for batch in (3, 7):
    merged = evaluation.evaluate(run, jnp.uint32(1), jnp.float32(2.0), episodes, batch)
    np.testing.assert_array_equal(merged["first"], np.asarray(keys[:, 0]) + 1)
    np.testing.assert_array_equal(merged["value"], 2.0 * np.arange(7))


def test_a_stateful_policy_carries_its_state_and_freezes_with_the_episode():
  """A policy whose action is the step count it has seen (its state), so x after k steps
  is 1 + 2 + ... + k; the success key is configurable; the state stops at the stop."""
  reset, step = _counter_env()

  def policy(offset, obs, seen):
    del obs
    return seen + 1.0 + offset, seen + 1.0

  run = evaluation.make_evaluator(reset, step, policy, episode_length=4, ctrl_dt=1.0,
                                  policy_init=lambda offset: jnp.zeros(()),
                                  success_key="success", record=1,
                                  record_fn=lambda s: s.obs[0])
  out, (xs, first) = jax.device_get(run(jnp.float32(0.0), jnp.float32(0.0),
                                        jax.random.split(jax.random.PRNGKey(0), 1)))
  # actions 1, 2, 3 (> 2: a stop at step 3, x = 6, kept after): x = 1, 3, 6, 6
  np.testing.assert_allclose(xs[0], [1.0, 3.0, 6.0, 6.0])
  assert first[0] == 0.0 and out["safety_stop"][0]
  np.testing.assert_allclose(out["time_to_insert"], [2.0])      # x = 3 at step 2
  np.testing.assert_allclose(out["peak_force"], [3.0])


def test_precompiled_runs_its_signature_without_compiling_and_sends_others_to_jit():
  jitted = jax.jit(lambda params, args, keys: {"y": params["w"] * args[0] + keys.sum()})
  params, args = {"w": jnp.arange(3.0)}, (np.float32(2.0),)
  run = evaluation.precompiled(jitted, params, args, jnp.ones(4))
  got = run({"w": jnp.array([1.0, 2.0, 3.0])}, (np.float32(0.5),), np.full(4, 2.0, np.float32))
  np.testing.assert_allclose(got["y"], [8.5, 9.0, 9.5])   # 0.5 w + 8, by hand
  assert jitted._cache_size() == 0                        # the ahead-of-time program ran
  other = run({"w": jnp.array([1.0, 2.0, 3.0])}, (np.float32(0.5),), np.full(2, 2.0, np.float32))
  np.testing.assert_allclose(other["y"], [4.5, 5.0, 5.5])  # another batch: jit compiles it
  assert jitted._cache_size() == 1
  run(params, (np.float32(2.0),), jnp.full(4, 1.0))        # a weak-typed array: jit too
  assert jitted._cache_size() == 2
