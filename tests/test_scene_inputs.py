"""Scenes as program inputs (mjx_env.MjxEnv.scene_inputs): one compiled PegInsertion
program serves pegs of other sizes and gives each scene what its own program gives."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mjx_tactile
from tests.conftest import TINY_ENV

ACTIONS = jnp.tile(jnp.array([0.2, -0.1, -1.0, 0.0, 0.0, 0.1]), (3, 1))   # [T, 6]


def _rollout(env, key):
  def step(state, action):
    state = env.step(state, action)
    return state, (state.obs["tactile"], state.pipeline_state.qpos, state.reward)
  return jax.lax.scan(step, env.reset(key), ACTIONS)[1]


@pytest.fixture(scope="module")
def small():
  return mjx_tactile.make("PegInsertion", **TINY_ENV, **{"scene.peg_size": 0.010})


def test_what_may_share_a_program_and_why_not(env, small):
  assert small.shares_programs_with(env)        # 10 and 20 mm pegs
  cube = mjx_tactile.make("PegInsertion", **TINY_ENV, **{"scene.peg_shape": "cube"})
  assert any(w.startswith("config scene.peg_shape") for w in small.program_differences(cube))
  stiffer = mjx_tactile.make("PegInsertion", **TINY_ENV, **{"tactile.normal_stiffness": 3e4})
  assert small.program_differences(stiffer) == [
      "config tactile.normal_stiffness: 20000.0 against 30000.0"]
  explore = mjx_tactile.make("ExploratoryInsertion")
  assert small.program_differences(explore) == [
      "class PegInsertion against ExploratoryInsertion"]
  heavier = mjx_tactile.make("ExploratoryInsertion", **{"scene.peg_size": 0.025,
                                                         "scene.shaft_density": 3 * 7800.0})
  assert explore.shares_programs_with(heavier)   # the generator's sizes and masses
  wipe = mjx_tactile.make("ContourWipe")
  assert wipe.program_differences(wipe) == ["ContourWipe names no SCENE_VALUE_FIELDS"]
  # the structure: without the reference's trace-free statics the 20 mm inputs differ
  assert (jax.tree.structure(env.scene_inputs())
          != jax.tree.structure(small.scene_inputs()))
  assert (jax.tree.structure(env.scene_inputs(reference=small))
          == jax.tree.structure(small.scene_inputs()))


def test_the_bound_scene_sets_the_hole_radius_of_success(env, small):
  tip = jnp.array([0.0085, 0.0, -0.02])   # inside the 20 mm peg's hole, outside the 10 mm's
  success = jax.jit(lambda inputs: _bound(small, inputs, lambda: small._success(tip)))
  assert bool(success(env.scene_inputs(reference=small)))
  assert not bool(success(small.scene_inputs()))
  assert small._hole_inner_radius == pytest.approx(0.0055)   # restored after the trace


def _bound(env, inputs, fn):
  with env.bound_to(inputs):
    return fn()


@pytest.mark.slow   # one compile of reset + 3 steps, and the `env` fixture's own programs
def test_one_program_for_two_peg_sizes_equals_each_scenes_own(env, jit_reset, jit_step, small):
  key = jax.random.PRNGKey(3)
  shared = jax.jit(lambda inputs, key: _bound(small, inputs, lambda: _rollout(small, key)))
  got_20 = shared(env.scene_inputs(reference=small), key)
  got_10 = shared(small.scene_inputs(), key)
  assert shared._cache_size() == 1
  state, want = jit_reset(key), []
  for action in ACTIONS:
    state = jit_step(state, action)
    want.append((state.obs["tactile"], state.pipeline_state.qpos, state.reward))
  for got, wanted in zip(got_20, zip(*want)):
    np.testing.assert_allclose(got, np.stack(wanted), rtol=1e-5, atol=1e-7)
  # the sizes do differ in what the pads feel and where the peg sits
  assert np.abs(np.asarray(got_20[0]) - np.asarray(got_10[0])).max() > 1e-3
  assert np.all(np.isfinite(np.asarray(got_10[1])))
