"""ContourWipe (seed 004): the scene against C MuJoCo (tactile sensor, camera rays), the
action's mapping to the hand's targets, the outcome classifier on hand-built traces, bad
configs, and every part and pose stepping in MJX."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from mjx_tactile import envs, tactile
from mjx_tactile.envs import contour_wipe as cw
from mjx_tactile.scenes import contour_wipe as scene


def _scene_cfg(part):
  cfg = scene.default_config()
  cfg.part = part
  return cfg


def _pressed(part: str, depth: float = 0.006, seconds: float = 0.4):
  """C MuJoCo model and data with the pad pressed onto the part's top at the home x-y: the
  hand's z target `depth` below the surface."""
  cfg = _scene_cfg(part)
  m = scene.load(cfg)
  d = mujoco.MjData(m)
  mujoco.mj_forward(m, d)
  home = scene.hand_home(cfg)
  start = np.array([home[0], home[1], home[2] - 0.01])   # below the tool, above the part
  dist = mujoco.mj_ray(m, d, start, np.array([0.0, 0.0, -1.0]), None, 1, -1,
                       np.zeros(1, np.int32))
  top = start[2] - dist
  d.qpos[2] = top - home[2] + 0.001
  d.ctrl[2] = top - home[2] - depth
  d.ctrl[3] = d.qpos[3] = 0.05    # a small tilt: a one-sided contact patch
  for _ in range(int(seconds / m.opt.timestep)):
    mujoco.mj_step(m, d)
  return m, d


@pytest.mark.parametrize("part", scene.PARTS)
def test_every_part_builds_with_few_pairs_capsules_and_a_dense_pad(part):
  m = scene.load(_scene_cfg(part))
  assert scene.contact_pair_count(m) <= 8
  colliding = (m.geom_contype > 0) | (m.geom_conaffinity > 0)
  # MJX-JAX has no cylinder-box or ellipsoid-box collision; capsules also keep the tactile
  # sensor reading (C MuJoCo skips octree-less meshes)
  assert {int(t) for t in m.geom_type[colliding]} == {int(mujoco.mjtGeom.mjGEOM_BOX),
                                                     int(mujoco.mjtGeom.mjGEOM_CAPSULE)}
  assert m.geom_contype[colliding].tolist().count(2) == 1     # only the pad
  assert m.sensor(scene.TACTILE_SENSOR).dim[0] == 3 * 32 * 24
  assert m.nmocap == scene.num_segments(_scene_cfg(part))
  depth = lambda b: 0 if b == 0 else 1 + depth(m.body_parentid[b])
  assert max(depth(b) for b in range(m.nbody)) == 2 and m.nq == 6   # world > hand > tool


@pytest.mark.parametrize("part", ["upper_arm", "chest"])
def test_tactile_proxy_matches_c_mujoco(part):
  m, d = _pressed(part)
  adr, n = m.sensor(scene.TACTILE_SENSOR).adr[0], m.sensor(scene.TACTILE_SENSOR).dim[0]
  assert np.sum(d.sensordata[adr:adr + n // 3] > 0) > 20     # a real contact patch
  dx = mjx.put_data(m, d)
  proxy = tactile.TactileSensors(m, [scene.TACTILE_SENSOR]).sensordata(dx)
  np.testing.assert_allclose(np.asarray(proxy), d.sensordata[adr:adr + n], atol=2e-7, rtol=1e-4)


def test_depth_camera_matches_mj_ray_on_a_few_pixels():
  m, d = _pressed("upper_leg")
  env = envs.make("ContourWipe", **{"scene.part": "upper_leg"})
  depth = np.asarray(jax.jit(env.render_depth)(mjx.put_data(m, d)))
  cam = m.camera(scene.CAMERA).id
  cfg = env.config.camera
  focal = 0.5 * cfg.height / np.tan(np.deg2rad(m.cam_fovy[cam]) / 2)
  groups = np.asarray(cw.CAMERA_GEOMGROUPS, np.uint8)
  seen = 0
  for row, col in ((0, 0), (5, 16), (9, 3), (12, 28), (17, 31)):
    unit = np.array([(col + 0.5 - cfg.width / 2) / focal, (cfg.height / 2 - row - 0.5) / focal,
                     -1.0])
    unit /= np.linalg.norm(unit)
    dist = mujoco.mj_ray(m, d, d.cam_xpos[cam], d.cam_xmat[cam].reshape(3, 3) @ unit, groups, 1,
                         m.body("tool").id, np.zeros(1, np.int32))
    ref = dist * -unit[2] if 0 <= dist * -unit[2] <= cfg.max_depth else cfg.max_depth
    seen += ref < cfg.max_depth
    np.testing.assert_allclose(depth[row, col], ref, atol=1e-5)
  assert seen >= 3


@pytest.mark.parametrize("frame", ["tool", "world"])
def test_action_maps_to_the_commanded_delta_from_the_current_pose(frame):
  env = envs.make("ContourWipe", action_frame=frame)
  m = env.mj_model
  d = mujoco.MjData(m)
  d.qpos[:6] = [0.01, -0.02, 0.03, 0.2, -0.1, 0.3]
  mujoco.mj_forward(m, d)
  hand = m.body("hand").id
  action = np.array([0.5, -1.0, 0.25, 0.0, 0.4, -0.8])
  target = np.asarray(env.action_to_target(mjx.put_data(m, d), jnp.asarray(action)))
  cfg = env.config
  now = d.xmat[hand].reshape(3, 3).copy()
  # tool frame: the deltas are the end effector's own (p' = p + R d, R' = R exp([w]));
  # world frame: p' = p + d, R' = exp([w]) R
  moved = now @ (cfg.max_translation * action[:3]) if frame == "tool" else (
      cfg.max_translation * action[:3])
  np.testing.assert_allclose(target[:3] + env.home, d.xpos[hand] + moved, atol=1e-6)
  rotvec = cfg.max_rotation * action[3:]
  angle = np.linalg.norm(rotvec)
  k = np.cross(np.eye(3), rotvec / angle)
  delta = np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k
  d.qpos[3:6] = target[3:]
  mujoco.mj_kinematics(m, d)
  expected = now @ delta if frame == "tool" else delta @ now
  np.testing.assert_allclose(d.xmat[hand].reshape(3, 3), expected, atol=1e-5)
  np.testing.assert_allclose(now, _xmat(m, [0.2, -0.1, 0.3]), atol=1e-6)
  # delta_action inverts it: the action it gives for that target pose is the action
  d.qpos[3:6] = [0.2, -0.1, 0.3]
  mujoco.mj_kinematics(m, d)
  goal_rot = expected
  goal_pos = target[:3] + env.home
  back = env.delta_action(mjx.put_data(m, d), jnp.asarray(goal_pos), jnp.asarray(goal_rot))
  np.testing.assert_allclose(np.asarray(back), action, atol=1e-4)
  # out-of-range actions are clipped to [-1, 1]
  big = np.asarray(env.action_to_target(mjx.put_data(m, d), jnp.full(6, 5.0)))
  unit = np.asarray(env.action_to_target(mjx.put_data(m, d), jnp.ones(6)))
  np.testing.assert_allclose(big, unit)


def _xmat(m, angles):
  d = mujoco.MjData(m)
  d.qpos[3:6] = angles
  mujoco.mj_kinematics(m, d)
  return d.xmat[m.body("hand").id].reshape(3, 3).copy()


def _outcome(contact, progress):
  cfg = cw.default_config()
  return int(cw.classify_outcome(np.asarray(contact, bool), np.asarray(progress, float), cfg))


def test_classify_outcome_on_hand_built_traces():
  ramp = np.linspace(0.0, 1.0, 20)
  approach = [False] * 5
  # contact all the way to the end: completed; lifting off after the end does not matter
  assert _outcome(approach + [True] * 20 + [False] * 5,
                  np.concatenate([np.zeros(5), ramp, np.ones(5)])) == cw.COMPLETED
  # one gap of 2 in 21 steps keeps 90% contact: completed; a gap of 3 does not
  gap = [True] * 20
  gap[8:10] = [False, False]
  assert _outcome(approach + gap, np.concatenate([np.zeros(5), ramp])) == cw.COMPLETED
  gap[8:11] = [False] * 3
  assert _outcome(approach + gap, np.concatenate([np.zeros(5), ramp])) == cw.PARTIAL
  # wiped half-way, then left the body while moving on over it: partially bathed
  left = [True] * 10 + [False] * 10
  assert _outcome(left, ramp) == cw.PARTIAL
  # flew over the whole part without touching it: failed
  assert _outcome([False] * 20, ramp) == cw.FAILED
  # touched, but only hovered near the start: failed
  assert _outcome([True] * 20, np.full(20, 0.1)) == cw.FAILED
  # reached the end without contact, touching only near the start: partial at most
  assert _outcome([True] * 6 + [False] * 14, ramp) == cw.PARTIAL
  # edge cases: the end reached exactly at the threshold, at the first contact step
  end = np.full(3, cw.default_config().outcome.complete_progress)
  assert _outcome([True, True, True], end) == cw.COMPLETED
  assert _outcome([], []) == cw.FAILED
  # jittable, with padded (future) steps
  cfg = cw.default_config()
  padded = jax.jit(lambda c, p: cw.classify_outcome(c, p, cfg))
  assert int(padded(jnp.array([True] * 5 + [False] * 5),
                    jnp.array([0.3] * 5 + [0.0] * 5))) == cw.PARTIAL
  assert cw.OUTCOMES[cw.COMPLETED] == "completed" and len(cw.OUTCOMES) == 3


@pytest.mark.parametrize("overrides,match", [
    ({"scene.part": "elbow"}, "scene.part must be one of"),
    ({"poses": "supine,sitting"}, "poses must be distinct names of"),
    ({"wipe_length": 0.5}, r"wipe_length must be in \[0.02, 0.220\] m for part 'upper_arm'"),
    ({"max_translation": 0.2}, r"max_translation must be in \(0, 0.05\]"),
    ({"max_rotation": -0.1}, "max_rotation must be > 0"),
    ({"action_frame": "base"}, "action_frame must be one of"),
    ({"max_tilt": 2.0}, r"max_tilt must be in \(0, pi/2\)"),
    ({"ctrl_dt": 0.101}, "ctrl_dt .* must be a multiple of scene.timestep"),
    ({"camera.width": 0}, r"camera.width must be an integer number of pixels in \[1, 640\]"),
    ({"randomization.hover_min": 0.05}, "randomization.hover_min and hover_max must satisfy"),
    ({"outcome.partial_progress": 0.99}, "outcome.partial_progress and complete_progress"),
    ({"outcome.contact_fraction": 0.0}, r"outcome.contact_fraction must be in \(0, 1\]"),
    ({"scene.pad_half_width": 0.005}, "tactile_layout 'gelsight' spans"),
    ({"scene.part_solimp": [0.9, 0.8, 0.001]}, "scene.part_solimp must be"),
    ({"scene.camera_pos": [0.0, 0.0]}, r"scene.camera_pos must be \[x, y, z\]"),
])
def test_bad_config_is_refused_naming_the_field(overrides, match):
  with pytest.raises(ValueError, match=match):
    envs.make("ContourWipe", **overrides)


# A leg and a torso piece: each part is a reset and step compile of 50-120 s on 2 cores,
# and the full suite has 30 minutes. The upper arm (the arm's capsule chain, as the lower
# arm's) is stepped in closed loop by tests/test_train_vttb.py; every part is built above.
@pytest.mark.slow
@pytest.mark.parametrize("part", ["upper_leg", "back"])
def test_parts_reset_and_step_in_every_pose(part):
  env = envs.make("ContourWipe", **{"scene.part": part, "poses": ",".join(cw.POSES),
                                    "episode_length": 8})
  keys = jax.random.split(jax.random.PRNGKey(3), len(cw.POSES))
  poses = jnp.arange(len(cw.POSES))
  reset = jax.jit(jax.vmap(lambda k, p: env.reset(k, {"pose": p})))
  step = jax.jit(jax.vmap(env.step))
  state = reset(keys, poses)
  np.testing.assert_array_equal(np.asarray(state.info["pose"]), np.asarray(poses))
  np.testing.assert_allclose(np.asarray(state.obs["proprio"]),
                             np.tile([0, 0, 0, 1.0, 0, 0, 0], (4, 1)), atol=1e-5)
  np.testing.assert_array_equal(np.asarray(state.obs["tactile"]), 0.0)
  assert not np.any(np.asarray(state.info["contact"]))      # the tool starts hovering
  down = jnp.tile(jnp.array([0.0, 0.0, -1.0, 0.0, 0.0, 0.0]), (4, 1))
  for _ in range(7):
    state = step(state, down)
  h, w = env.observation_size["tactile"]
  assert state.obs["tactile"].shape == (4, h, w)
  assert state.obs["depth"].shape == (4, 18, 32) and state.obs["proprio"].shape == (4, 7)
  jax.tree.map(lambda x: np.testing.assert_array_equal(np.isfinite(np.asarray(x)), True),
               state.obs)
  assert not np.any(np.asarray(state.metrics["blowup"]))
  # pushing down from 15-35 mm above (along the normal) at 10 mm per step reaches the
  # surface in every pose
  contact = np.asarray(state.info["contact"])
  assert contact.all(), (part, contact)
  assert np.all(np.asarray(state.obs["tactile"]).max(axis=(1, 2)) > 0)
  force, true = np.asarray(state.info["normal_force"]), np.asarray(state.info["contact_force"])
  assert np.all(true > 0) and np.all(force > 0)
  depth = np.asarray(state.obs["depth"])
  assert np.all((depth > 0) & (depth <= env.config.camera.max_depth))
