"""The bimanual scenes (zip tie, Velcro): construction, bad input, the pawl in C MuJoCo,
hand-computed textures, and the JAX tactile proxy against C MuJoCo's own sensor."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from mjx_tactile import tactile, texture
from mjx_tactile.scenes import bimanual, velcro, zip_tie

pytestmark = pytest.mark.slow   # C MuJoCo and MJX on two 3072-taxel scenes

def _grasped(m, cfg_rig, grasp_site: str, root_joint: str, flip: bool, seconds=0.8):
  """C MuJoCo data with the left hand closed on the object at `grasp_site`."""
  d = mujoco.MjData(m)
  if flip:
    q = m.joint(root_joint).qposadr[0]
    d.qpos[q + 3:q + 7] = [0, 1, 0, 0]
  for arm in bimanual.ARMS:
    for f in bimanual.FINGERS:
      d.qpos[m.joint(f"finger_{arm}_{f}").qposadr[0]] = cfg_rig.finger_open
      d.ctrl[m.actuator(f"act_finger_{arm}_{f}").id] = cfg_rig.finger_open
  mujoco.mj_forward(m, d)
  offset = d.site(grasp_site).xpos - np.asarray(cfg_rig.left_home)
  for k, j in enumerate("xyz"):
    d.ctrl[m.actuator(f"act_left_{j}").id] = offset[k]
  for _ in range(int(0.5 / m.opt.timestep)):
    mujoco.mj_step(m, d)
  for f in bimanual.FINGERS:
    d.ctrl[m.actuator(f"act_finger_left_{f}").id] = cfg_rig.finger_close
  for _ in range(int(seconds / m.opt.timestep)):
    mujoco.mj_step(m, d)
  return d


def _insert(cfg, flip: bool, roll: float) -> float:
  """Tip position past the slot entrance (m) after a scripted grasp, roll and push."""
  m = zip_tie.load(cfg)
  d = _grasped(m, cfg.rig, "strap_grasp", "strap_root", flip, seconds=0.3)
  home, head = np.asarray(cfg.rig.left_home), np.asarray(cfg.head_pos)
  grasp = d.body("left_hand").xpos.copy()
  act = lambda name: m.actuator(name).id

  def go(pos, seconds):
    for k, j in enumerate("xyz"):
      d.ctrl[act(f"act_left_{j}")] = pos[k] - home[k]
    d.ctrl[act("act_left_rx")] = roll
    for _ in range(int(seconds / m.opt.timestep)):
      mujoco.mj_step(m, d)

  go([grasp[0], 0.0, head[2]], 1.2)
  x0 = head[0] - (zip_tie.tip_offset(cfg) - cfg.grasp_offset) - 0.01
  for k in range(20):
    go([x0 + 0.0015 * (k + 1), 0.0, head[2]], 0.1)
  return float(d.site("strap_tip").xpos[0] - head[0])


def test_scenes_build_with_few_collision_pairs_and_dense_pads():
  for module, most in ((zip_tie, 10), (velcro, 6)):
    m = module.load(module.default_config())
    assert zip_tie.contact_pair_count(m) <= most
    names = [m.sensor(i).name for i in range(m.nsensor)
             if m.sensor_type[i] == mujoco.mjtSensor.mjSENS_TACTILE]
    assert tuple(names) == bimanual.sensor_names()
    assert all(m.sensor(n).dim[0] == 3 * 32 * 24 for n in names)   # gelsight layout
    assert [m.camera(i).name for i in range(m.ncam)] == list(bimanual.CAMERAS)
    assert m.nu == 16   # 14 commands: the two fingers of a hand share one
    colliding = (m.geom_contype > 0) | (m.geom_conaffinity > 0)
    # MJX-JAX has no cylinder-box or ellipsoid-box collision: boxes and capsules only
    assert {int(t) for t in m.geom_type[colliding]} <= {int(mujoco.mjtGeom.mjGEOM_BOX),
                                                       int(mujoco.mjtGeom.mjGEOM_CAPSULE)}


@pytest.mark.parametrize("module,field,value,match", [
    (zip_tie, "rib_height", 0.0004, "rib_height .* must exceed twice slot_clearance"),
    (zip_tie, "tooth_height", 0.0, r"tooth_height must be in \(0, 0.0006\]"),
    (zip_tie, "grasp_offset", -0.02, "grasp_offset"),
    (zip_tie, "trailing_segments", 0, r"trailing_segments must be in \[1, 20\]"),
    (velcro, "loop_height", 0.0005, "loop_height < hook_height"),
    (velcro, "strip_b_length", 0.2, "strip_b_length <= strip_a_length"),
])
def test_bad_scene_input_names_the_field(module, field, value, match):
  cfg = module.default_config()
  cfg[field] = value
  with pytest.raises(ValueError, match=match):
    module.build_xml(cfg)


@pytest.mark.parametrize("field,value,match", [
    ("pad_half_width", 0.006, "pad_half_width"),
    ("finger_close", 0.01, "finger_close and finger_open"),
    ("camera_fovy", 5.0, "camera_fovy"),
])
def test_bad_rig_input_names_the_field(field, value, match):
  cfg = zip_tie.default_config()
  cfg.rig[field] = value
  with pytest.raises(ValueError, match=match):
    zip_tie.build_xml(cfg)


def test_texture_heights_by_hand():
  teeth = texture.Texture("ridges", pitch=0.002, height=3e-4, face_axis=1, face_sign=1,
                          along_axis=0)
  pts = jnp.array([[0.0, 1e-3, 0.0], [0.001, 1e-3, 0.004], [0.0005, 1e-3, 0.0],
                   [0.001, -1e-3, 0.0]])
  # crest-to-trough (1 - cos(2 pi x / p)) / 2: 0 at x = 0, the full height at p / 2, half at
  # p / 4; nothing on the opposite face
  np.testing.assert_allclose(teeth.height_at(pts), [0.0, 3e-4, 1.5e-4, 0.0], atol=1e-12)
  bumps = texture.Texture("bumps", pitch=0.002, height=4e-4, face_axis=2, face_sign=-1,
                          along_axis=0)
  pts = jnp.array([[0.001, 0.001, -1e-3], [0.001, 0.0005, -1e-3], [0.001, 0.001, 1e-3]])
  np.testing.assert_allclose(bumps.height_at(pts), [4e-4, 2e-4, 0.0], atol=1e-12)
  both = texture.combine(teeth, bumps)
  # both faces' textures add where a point lies on both sides (a box edge)
  np.testing.assert_allclose(both(jnp.array([[0.001, 1e-3, -1e-3]])), [3e-4 + 4e-4], atol=1e-12)
  with pytest.raises(ValueError, match="texture kind"):
    texture.Texture("knurl", 0.001, 1e-4, 1, 1, 0)
  with pytest.raises(ValueError, match="face_sign"):
    texture.Texture("ridges", 0.001, 1e-4, 1, 0, 0)


def test_pawl_passes_the_teeth_side_and_stops_the_other():
  cfg = zip_tie.default_config()
  past_exit = cfg.slot_length + 0.008
  assert _insert(cfg, flip=False, roll=0.0) > past_exit         # teeth face the pawl side
  assert _insert(cfg, flip=True, roll=np.pi) > past_exit        # turned over, then rolled back
  assert _insert(cfg, flip=True, roll=0.0) < 0.005              # teeth away: the rib meets the pawl
  assert _insert(cfg, flip=False, roll=np.pi) < 0.005


@pytest.mark.parametrize("module,site,joint", [(zip_tie, "strap_grasp", "strap_root"),
                                               (velcro, "strip_b_grasp", "strip_b_root")])
def test_proxy_equals_c_mujoco_and_adds_the_texture(module, site, joint):
  cfg = module.default_config()
  m = module.load(cfg)
  offsets = module.distance_offsets(cfg)
  plain = tactile.TactileSensors(m, bimanual.sensor_names())
  textured = tactile.TactileSensors(m, bimanual.sensor_names(), offsets)
  mx = mjx.put_model(m)

  @jax.jit
  def proxy(qpos, qvel):
    dx = mjx.forward(mx, mjx.make_data(mx).replace(qpos=qpos, qvel=qvel))
    return plain.sensordata(dx), textured.read(dx).depth

  touched = m.geom(next(iter(offsets))).id
  for flip in (False, True):
    d = _grasped(m, cfg.rig, site, joint, flip)
    ours, depth_textured = (np.asarray(x) for x in proxy(d.qpos, d.qvel))
    adr = [m.sensor(n).adr[0] for n in bimanual.sensor_names()]
    n = 32 * 24
    ref = np.concatenate([d.sensordata[a:a + 3 * n] for a in adr])
    assert ref.max() > 1e-4, "the pads must be pressing"
    np.testing.assert_allclose(ours, ref, atol=1e-5, rtol=1e-5)
    # textured depth = C's depth + h(taxel in the touched geom's frame) where C penetrates
    height = offsets[m.geom(touched).name]
    xmat = d.geom_xmat[touched].reshape(3, 3)
    for k, name in enumerate(bimanual.sensor_names()[:2]):
      g = m.sensor(name).refid[0]
      verts = m.mesh_vert[m.mesh_vertadr[m.sensor(name).objid[0]]:][:n]
      world = d.geom_xpos[g] + verts @ d.geom_xmat[g].reshape(3, 3).T
      local = (world - d.geom_xpos[touched]) @ xmat
      c_depth = d.sensordata[adr[k]:adr[k] + n]
      expect = c_depth + np.asarray(height(jnp.asarray(local)))
      inside = c_depth > 0
      assert inside.sum() > 50
      np.testing.assert_allclose(depth_textured[k][inside], expect[inside], atol=1e-5)
