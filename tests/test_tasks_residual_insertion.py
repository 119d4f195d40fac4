"""The residual task assembled: variant names, and the prior's measured anchor."""

import types

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import mjx_tactile
from mjx_tactile.scenes.peg_insertion import HAND_JOINTS
from tasks import residual_insertion as task
from tasks.residual_insertion import Variant


def test_variant_names_parse_to_kind_reward_and_modality():
  assert Variant.parse("prior") == Variant("prior", "task", "T")
  assert Variant.parse("prior_TA").modality == "T+A"
  assert Variant.parse("residual_expert_A") == Variant("residual", "expert", "A")
  assert Variant.parse("residual_hybrid") == Variant("residual", "hybrid", "T")
  assert [Variant.parse(n).prior_name for n in ("residual_task", "residual_hybrid_A",
                                                "residual_hybrid_TA", "ppo")] == [
      "prior", "prior_A", "prior_TA", "prior"]
  assert Variant.parse("residual_hybrid_TA").needs_audio and not Variant.parse("ppo").needs_audio
  for bad in ("prior_T", "prior_B", "prior_A_TA", "ppo_A", "residual_hybrid_X", "residual_fancy"):
    with pytest.raises(ValueError, match="unknown variant"):
      Variant.parse(bad)


def test_the_measured_anchor_takes_the_priors_delta_from_the_measured_hand_position():
  """A hand blocked 3 mm above its target: target + (delta + correction) * scale lands on
  measured + delta, where the target anchor would sink 1 mm further."""
  scale = 0.004
  measured = np.array([0.001, -0.002, 0.010, 0.01, 0.0, 0.0], np.float32)
  target = np.array([0.001, -0.001, 0.007, 0.02, 0.0, 0.0], np.float32)
  base = types.SimpleNamespace(
      config=types.SimpleNamespace(action_scale=types.SimpleNamespace(position=scale)),
      hand_tracking_error=lambda state: state.pipeline_state.qpos - state.info["target"])
  state = types.SimpleNamespace(pipeline_state=types.SimpleNamespace(qpos=jnp.asarray(measured)),
                                info={"target": jnp.asarray(target)})
  correction = np.asarray(task.measured_anchor(base)(state))
  delta = np.array([0.0, 0.0, -0.25, 0.0, 0.0, 0.0], np.float32)   # 1 mm down
  new_target = target[:3] + (delta[:3] + correction[:3]) * scale
  np.testing.assert_allclose(new_target, measured[:3] + delta[:3] * scale, atol=1e-7)
  np.testing.assert_array_equal(correction[3:], 0.0)   # rotations keep their target

  class Prior:   # the retrieval prior's interface: act(query, key) -> (action, distance)
    def act(self, query, key):
      return jnp.asarray(delta), jnp.zeros(())
  state.obs = {"ee_pose": jnp.zeros(7), "tactile": jnp.zeros((2, 9, 3)), "ft": jnp.zeros(6)}
  state.info.update(tactile_rest=jnp.zeros((2, 9, 3)), ft_rest=jnp.zeros(6),
                    hole_estimate=jnp.zeros(3), rng=jax.random.PRNGKey(0),
                    step_count=jnp.zeros((), jnp.int32))
  with_anchor = task.prior_fn(Prior(), None, task.measured_anchor(base))
  without = task.prior_fn(Prior(), None)
  np.testing.assert_allclose(np.asarray(with_anchor(state)[0]), delta + correction, atol=1e-6)
  np.testing.assert_allclose(np.asarray(without(state)[0]), delta)
  with pytest.raises(ValueError, match="prior.anchor must be one of"):
    task.check_anchor("hand")


def test_hand_tracking_error_reads_the_hand_joints_against_their_targets():
  env = mjx_tactile.make("PegInsertion")
  m = env._mj_model
  qpos = np.arange(m.nq, dtype=np.float32) * 0.001
  target = np.linspace(-0.01, 0.01, 6).astype(np.float32)
  state = types.SimpleNamespace(pipeline_state=types.SimpleNamespace(qpos=qpos),
                                info={"target": target})
  adr = [m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j)] for j in HAND_JOINTS]
  np.testing.assert_allclose(np.asarray(env.hand_tracking_error(state)), qpos[adr] - target)
