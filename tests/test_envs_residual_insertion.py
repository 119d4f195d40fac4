"""The residual insertion env's reward, safety and history pieces against hand-computed
references."""

import jax
import jax.numpy as jnp
import numpy as np

from mjx_tactile.datasets import windows
from mjx_tactile.envs import residual_insertion
from tests.residual_fixtures import synthetic_demos


def test_a_stop_forfeits_the_standing_still_ot_reward_for_every_step_it_cuts_off():
  from models import optimal_transport
  end = jnp.array([0.0, 0.0, -1.5, 0.2, 0.2])      # a finished demonstration: peg home
  here = jnp.array([0.3, -0.4, 1.0, 0.0, 0.0])     # where the robot stopped
  # standing still against a finished demonstration: every window step costs |here - end|
  standing = optimal_transport.ot_step_reward(jnp.tile(here, (8, 1)), jnp.ones(8, bool),
                                              jnp.tile(end, (8, 1)), 0.05, 30)
  distance = np.sqrt(0.3 ** 2 + 0.4 ** 2 + 2.5 ** 2 + 2 * 0.2 ** 2)
  np.testing.assert_allclose(float(standing), -distance, rtol=1e-5)
  charged = residual_insertion.stop_charge(jnp.array([-distance, -distance, -1.0]),
                                      jnp.array([True, False, True]), jnp.array([70, 70, 3]))
  np.testing.assert_allclose(charged, [-70 * distance, 0.0, -3.0], rtol=1e-6)
  assert residual_insertion.default_config().reward.charge_stopped_steps


def test_a_stop_gives_back_the_progress_reward_so_a_stopped_episode_earns_none():
  potentials = jnp.array([-3.0, -2.5, -1.0, -0.8])   # tip approaching the goal
  never = jnp.zeros(3, bool)

  def episode(stopped, blowup, forfeit=True):
    return residual_insertion.progress_reward(potentials[1:], potentials[:-1], potentials[0],
                                         stopped, blowup, forfeit)
  np.testing.assert_allclose(episode(never, never), [0.5, 1.5, 0.2], rtol=1e-6)
  stop_last = jnp.array([False, False, True])
  # the stop step pays back 0.5 + 1.5 and earns nothing of its own 0.2
  np.testing.assert_allclose(episode(stop_last, never), [0.5, 1.5, -2.0], rtol=1e-6)
  assert float(jnp.sum(episode(stop_last, never))) == 0.0
  np.testing.assert_allclose(episode(stop_last, stop_last), [0.5, 1.5, -2.0], rtol=1e-6)
  np.testing.assert_allclose(episode(stop_last, stop_last, forfeit=False), [0.5, 1.5, 0.0])
  np.testing.assert_allclose(episode(stop_last, never, forfeit=False), [0.5, 1.5, 0.2], rtol=1e-6)
  assert residual_insertion.default_config().reward.forfeit_progress_on_stop


def test_contact_load_is_the_largest_tared_wrist_or_pad_shear_force():
  tactile = jnp.zeros((2, 9, 3)).at[0, :, 1].set(0.5).at[1, 0, 2].set(-2.0)   # pad shears
  obs = {"ft": jnp.array([3.0, 4.0, 1.0, 0, 0, 0]), "tactile": tactile}
  info = {"ft_rest": jnp.array([0.0, 0.0, 1.0, 0, 0, 0]), "shear_rest": jnp.zeros((2, 2))}
  # wrist |(3, 4, 0)| = 5; pad 0: |(4.5, 0)| = 4.5; pad 1: |(0, -2)| = 2
  np.testing.assert_allclose(residual_insertion.contact_load(obs, info), 5.0, rtol=1e-6)
  obs["tactile"] = tactile.at[0, :, 1].set(1.0)    # pad 0 now carries 9 N
  np.testing.assert_allclose(residual_insertion.contact_load(obs, info), 9.0, rtol=1e-6)


def test_a_load_over_the_limit_is_counted_and_ends_the_episode_only_when_asked():
  load = jnp.array([4.0, 10.0, 10.5, 30.0, 30.0])
  blowup = jnp.array([False, False, False, False, True])
  for terminate in (True, False):
    unsafe, stopped = residual_insertion.force_stop(load, blowup, 10.0, terminate)
    # over the limit strictly, and a blow-up's load is not a safety stop
    np.testing.assert_array_equal(unsafe, [False, False, True, True, False])
    # a blow-up always ends the episode; an unsafe step only with terminate_on_force
    np.testing.assert_array_equal(stopped, [False, False, terminate, terminate, True])
  assert residual_insertion.default_config().terminate_on_force   # train.residual's safety


# -- the masked-trajectory-encoder prior -------------------------------------------------

def test_encoder_window_from_the_env_history_equals_the_memory_window():
  demos = synthetic_demos(np.random.default_rng(3), d=1, t=6)
  actions = np.random.default_rng(4).uniform(-1, 1, (1, 6, 6)).astype(np.float32)
  demos = demos.replace(action=actions)
  window, t = 4, 2                                   # a window reaching before the start
  memory = windows.memory_windows(demos, window, pad=1)
  # the env's history after t steps: frames (obs_j, action that led to obs_j), oldest
  # first, the reset frame repeated before the start with zero actions
  frames = [max(j, 0) for j in range(t - 5, t + 1)]   # history of 6 frames
  hole = np.asarray(demos.hole_pos[0])
  history = {
      "tactile": demos.tactile[0][frames], "ft": demos.ft[0][frames],
      "ee_pose": np.concatenate([demos.hand_rel[0][frames] + hole, demos.hand_quat[0][frames]], -1),
      "gripper_pose": demos.gripper_rel[0][frames] + np.concatenate([hole, np.zeros(4)]),
      "action": np.stack([demos.action[0][j - 1] if j > 0 and j - 1 >= 0 and k >= 5 - t
                          else np.zeros(6) for k, j in enumerate(range(t - 5, t + 1))])}
  info = {"hole_estimate": hole, "tactile_rest": np.zeros((2, 9, 3)), "ft_rest": np.zeros(6)}
  query = residual_insertion.encoder_window(jax.tree.map(jnp.asarray, history), info, window, pad=1)
  for k in windows.STREAMS:
    expected = memory[k][t].copy()
    if k == "action":
      expected[-1] = 0.0                             # unknown now; the encoder masks it
    np.testing.assert_allclose(query[k][0], expected, atol=1e-6, err_msg=k)
