"""PegInsertion env: construction errors, jit smoke, blow-up recovery, rollouts."""

import chex
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import mjx_tactile


def test_registry_and_overrides():
  assert "PegInsertion" in mjx_tactile.registered()
  cfg = mjx_tactile.get_default_config("PegInsertion")
  assert cfg.scene.clearance == pytest.approx(0.001)
  env = mjx_tactile.make("PegInsertion", **{"scene.peg_size": 0.015, "scene.peg_shape": "cube"})
  assert env.config.scene.peg_size == pytest.approx(0.015)
  assert env.mj_model.geom("peg_shaft").type == mujoco.mjtGeom.mjGEOM_BOX


@pytest.mark.parametrize("overrides,match", [
    ({"no_such_key": 1}, "unknown config key 'no_such_key'; valid keys: .*scene.clearance"),
    ({"scene.clearance": -0.001}, "clearance must be >= 0"),
    ({"scene.peg_size": 0.02, "scene.hole_peg_size": 0.015}, "wider than its hole"),
    ({"scene.tactile_layout": "uskin", "scene.pad_half_width": 0.01},
     "does not fit|pad_half_width"),
    ({"ctrl_dt": 0.5}, r"ctrl_dt must be in \[1/60, 0.2\]"),
    ({"grasp_offset.z": 0.01}, "grasp_offset"),
    ({"ctrl_dt": 0.021}, "multiple of scene.timestep"),
    ({"randomization.hole_offset_max": 0.05}, "hole_offset"),
    ({"audio": 3}, "must be a bool"),
    ({"episode_length": "long"}, "must be a number"),
    ({"tactile.normal_stiffness": -1.0}, r"tactile.normal_stiffness must be > 0, got -1.0"),
    ({"tactile.friction": -0.5}, r"tactile.friction must be >= 0"),
    ({"scene.solver_iterations": 0}, r"scene.solver_iterations must be an integer >= 1, got 0"),
    ({"scene.solver_ls_iterations": 0}, r"scene.solver_ls_iterations must be an integer >= 1"),
    ({"action_scale.position": 0.0}, r"action_scale.position must be > 0"),
    ({"success_depth": 0.05}, r"success_depth must be in \(0, scene.hole_depth=0.02\] m"),
])
def test_bad_input_names_the_field(overrides, match):
  with pytest.raises(ValueError, match=match):
    mjx_tactile.make("PegInsertion", **overrides)
  with pytest.raises(ValueError, match="unknown env"):
    mjx_tactile.make("Nope")


def test_reset_and_step_shapes_and_finiteness(env, jit_reset, jit_step):
  state = jit_reset(jax.random.PRNGKey(0))
  sizes = env.observation_size
  assert set(state.obs) == set(sizes) == {"tactile", "ft", "ee_pose", "gripper_pose"}
  for key, shape in sizes.items():
    chex.assert_shape(state.obs[key], shape)
  assert sizes["tactile"] == (2, 9, 3) and env.action_size == 6
  r = np.hypot(*np.asarray(state.info["hole_pos"][:2]))
  assert 0.003 - 1e-7 <= r <= 0.010 + 1e-7
  for _ in range(2):
    state = jit_step(state, jnp.array([0.0, 0.0, -1.0, 0.0, 0.0, 0.0]))
  chex.assert_tree_all_finite(state.obs)
  chex.assert_tree_all_finite(state.reward)
  # the pads grip the handle, so both pads read a normal force
  fn = np.asarray(state.obs["tactile"][..., 0])
  assert (fn.max(axis=1) > 0).all()
  # the hand went down by about 2 x 2 mm
  np.testing.assert_allclose(state.info["target"][2], -0.004, atol=1e-7)


def test_reset_is_deterministic_in_the_key(jit_reset):
  a, b = jit_reset(jax.random.PRNGKey(3)), jit_reset(jax.random.PRNGKey(3))
  np.testing.assert_array_equal(a.info["hole_pos"], b.info["hole_pos"])
  c = jit_reset(jax.random.PRNGKey(4))
  assert not np.allclose(a.info["hole_pos"], c.info["hole_pos"])


def test_forced_blowup_resets_cleanly(jit_reset, jit_step):
  state = jit_reset(jax.random.PRNGKey(1))
  data = state.pipeline_state
  bad = state.replace(pipeline_state=data.replace(qvel=data.qvel.at[3].set(jnp.nan)))
  out = jit_step(bad, jnp.zeros(6))
  assert float(out.done) == 1.0 and float(out.metrics["blowup"]) == 1.0
  chex.assert_tree_all_finite(out.obs)
  chex.assert_tree_all_finite(out.pipeline_state.qpos)
  assert np.isfinite(float(out.reward)) and float(out.reward) < 0
  np.testing.assert_allclose(out.pipeline_state.qpos, state.info["init_qpos"], atol=1e-6)
  chex.assert_tree_all_finite(out.pipeline_state)   # no NaN left anywhere in its Data
  # and it goes on stepping from there exactly as from its reset
  after, fresh = jit_step(out, jnp.zeros(6)), jit_step(state, jnp.zeros(6))
  chex.assert_tree_all_finite(after.pipeline_state.qvel)
  assert float(after.metrics["blowup"]) == 0.0
  np.testing.assert_allclose(after.pipeline_state.qpos, fresh.pipeline_state.qpos, atol=1e-6)
  np.testing.assert_allclose(after.pipeline_state.qvel, fresh.pipeline_state.qvel, atol=1e-5)
  for key in after.obs:
    np.testing.assert_allclose(after.obs[key], fresh.obs[key], atol=1e-5, err_msg=key)


@pytest.mark.slow
def test_rollout_inserts_a_centred_peg_and_auto_resets():
  env = mjx_tactile.make("PegInsertion", ctrl_dt=0.02, **{
      "randomization.hole_offset_min": 0.0, "randomization.hole_offset_max": 0.0,
      "randomization.hole_tilt_max": 0.0, "randomization.grasp_misalignment_max": 0.0})
  down = lambda obs, rng: jnp.array([0.0, 0.0, -1.0, 0.0, 0.0, 0.0])
  batch, steps = 2, 24
  final, traj = mjx_tactile.rollout(env, down, jax.random.PRNGKey(0), batch, steps)
  chex.assert_shape(traj.action, (steps, batch, 6))
  chex.assert_shape(traj.reward, (steps, batch))
  chex.assert_shape(traj.obs["tactile"], (steps, batch, 2, 9, 3))
  success = np.asarray(traj.metrics["success"])
  assert success.any(axis=0).all(), "straight down into a centred hole must succeed"
  # the step after success starts a fresh episode: the peg is back above the hole
  t = int(np.argmax(success[:, 0]))
  depth = np.asarray(traj.metrics["insertion_depth"])[:, 0]
  assert depth[t] >= env.config.success_depth
  if t + 1 < steps:
    assert depth[t + 1] < 0
  # insertion depth is the tip below the hole surface: start_height above it at reset, and
  # after the first 2 mm step down the tip has moved by at most that much
  start = -env.config.scene.start_height
  assert start - 1e-4 <= depth[0] <= start + 0.002 + 1e-4


@pytest.mark.slow
def test_audio_observation_when_enabled():
  env = mjx_tactile.make("PegInsertion", audio=True, ctrl_dt=0.02)
  assert env.observation_size["audio"] == (44, 64)
  state = jax.jit(env.reset)(jax.random.PRNGKey(0))
  chex.assert_shape(state.obs["audio"], (44, 64))
  chex.assert_tree_all_finite(state.obs["audio"])
  silence = float(np.log(1e-6))
  assert float(state.obs["audio"].max()) == pytest.approx(silence)   # no contact yet
  # straight down onto the top face of the offset hole: the impact is heard
  step = jax.jit(env.step)
  loudest = []
  for _ in range(12):
    state = step(state, jnp.array([0.0, 0.0, -1.0, 0.0, 0.0, 0.0]))
    loudest.append(float(state.obs["audio"].max()))
  assert max(loudest) > silence + 5, loudest


def test_reset_holds_what_draw_episode_draws(env, jit_reset):
  key = jax.random.PRNGKey(7)
  state, drawn = jit_reset(key), jax.jit(env.draw_episode)(key)
  for name, value in drawn.items():
    np.testing.assert_allclose(state.info[name], value, atol=1e-7, err_msg=name)
  np.testing.assert_allclose(state.pipeline_state.mocap_pos[0], drawn["hole_pos"])
  assert float(jnp.abs(drawn["hole_pos"][:2]).max()) > 0


def test_randomization_stays_in_its_ranges():
  """The draws alone (`draw_episode`, what reset builds its episode from)."""
  unseen = mjx_tactile.make("PegInsertion", **{
      "randomization.hole_tilt_max": float(np.deg2rad(3.0)),
      "randomization.grasp_misalignment_max": float(np.deg2rad(10.0))})
  keys = jax.random.split(jax.random.PRNGKey(5), 64)
  info = jax.jit(jax.vmap(unseen.draw_episode))(keys)
  r = np.hypot(info["hole_pos"][:, 0], info["hole_pos"][:, 1])
  assert r.min() >= 0.003 - 1e-7 and r.max() <= 0.010 + 1e-7
  tilt = 2 * np.arccos(np.clip(np.asarray(info["hole_quat"][:, 0]), -1, 1))
  assert tilt.max() <= np.deg2rad(3.0) + 1e-6 and tilt.max() > np.deg2rad(1.0)
  yaw = np.abs(np.asarray(info["grasp_yaw"]))
  assert yaw.max() <= np.deg2rad(10.0) + 1e-6 and yaw.max() > np.deg2rad(5.0)
  # directions cover the circle
  angles = np.arctan2(info["hole_pos"][:, 1], info["hole_pos"][:, 0])
  assert np.histogram(angles, bins=4, range=(-np.pi, np.pi))[0].min() > 0

  # the seen env given the unseen values at runtime draws the same episodes (one compile
  # for every condition of a scene, as train.residual's evaluation uses it)
  seen = mjx_tactile.make("PegInsertion")
  runtime = {k: np.float32(v) for k, v in unseen.randomization_values().items()}
  assert runtime["hole_tilt_max"] > 0 and seen.randomization_values()["hole_tilt_max"] == 0
  reset_at = jax.jit(jax.vmap(seen.draw_episode, in_axes=(0, None)))
  again = reset_at(keys, runtime)
  for key in ("hole_pos", "hole_quat", "grasp_yaw"):
    np.testing.assert_allclose(again[key], info[key], atol=1e-7, err_msg=key)
  with pytest.raises(ValueError, match="peg_size.*allowed"):
    seen.randomization_values({"peg_size": 0.01})
  # a fixed offset direction (train.tameso's four starts) keeps each episode's magnitude
  fixed = {**runtime, "hole_offset_direction": np.float32(np.pi / 2)}
  turned = reset_at(keys, fixed)["hole_pos"]
  np.testing.assert_allclose(turned[:, 0], 0.0, atol=1e-7)
  np.testing.assert_allclose(turned[:, 1], r, rtol=1e-5)
  # min = max: exactly seed 001's 3 deg tilt (random axis) and 10 deg misalignment (either
  # sign); min = 0 keeps the symmetric draw, both signs
  assert (np.asarray(info["grasp_yaw"]) > 0).any() and (np.asarray(info["grasp_yaw"]) < 0).any()
  exact = {**runtime, "hole_tilt_min": runtime["hole_tilt_max"],
           "grasp_misalignment_min": runtime["grasp_misalignment_max"]}
  fixed_info = reset_at(keys, exact)
  tilt = 2 * np.arccos(np.clip(np.asarray(fixed_info["hole_quat"][:, 0], np.float64), -1, 1))
  np.testing.assert_allclose(tilt, np.deg2rad(3.0), atol=2e-4)
  yaw = np.asarray(fixed_info["grasp_yaw"])
  np.testing.assert_allclose(np.abs(yaw), np.deg2rad(10.0), rtol=1e-6)
  assert (yaw > 0).sum() > 16 and (yaw < 0).sum() > 16
  axis = np.asarray(fixed_info["hole_quat"][:, 1:3])
  assert np.histogram(np.arctan2(axis[:, 1], axis[:, 0]), bins=4,
                      range=(-np.pi, np.pi))[0].min() > 0
  with pytest.raises(ValueError, match="hole_tilt_min/max"):
    mjx_tactile.make("PegInsertion", **{"randomization.hole_tilt_min": 0.02,
                                        "randomization.hole_tilt_max": 0.01})


def test_scene_tactile_matches_c_mujoco_with_the_peg_on_the_rim(env):
  m = env.mj_model
  d = mujoco.MjData(m)
  d.mocap_pos[0] = [0.006, 0.002, 0.0]
  d.ctrl[:6] = [0.0, 0.0, -0.012, 0.03, -0.02, 0.0]
  for _ in range(300):
    mujoco.mj_step(m, d)
  mujoco.mj_forward(m, d)
  sensors = env.tactile_sensors
  adr = m.sensor("tactile_left").adr[0]
  n = sum(3 * k for k in sensors.num_taxels)
  ref = d.sensordata[adr:adr + n]
  from mujoco import mjx

  @jax.jit
  def forward(dx):
    dx = mjx.forward(env.mjx_model, dx)
    return dx, sensors.sensordata(dx), env._hole_force(dx)

  _, out, hole_force = forward(mjx.put_data(m, d))
  assert ref[:9].max() > 3e-4   # the peg pressed into the rim tilts in the grasp
  np.testing.assert_allclose(np.asarray(out), ref, atol=1e-5, rtol=1e-4)

  # the contact microphone's signal: the normal force of the peg-hole contacts, as C
  # MuJoCo solves and decodes it (mj_contactForce) in the same state
  hole, peg = m.body("hole").id, m.body("peg").id

  def c_normal_force(data):
    f, total = np.zeros(6), 0.0
    for i, c in enumerate(data.contact[:data.ncon]):
      if {m.geom_bodyid[c.geom1], m.geom_bodyid[c.geom2]} == {hole, peg}:
        mujoco.mj_contactForce(m, data, i, f)
        total += f[0]
    return total

  assert c_normal_force(d) > 0.5
  np.testing.assert_allclose(float(hole_force), c_normal_force(d), rtol=0.02)
