"""Ray-cast cameras against C MuJoCo: `mj_ray` per pixel (a NumPy loop) for depth and
segmentation, and `mujoco.Renderer`'s depth image for the camera convention."""

import os
import subprocess
import sys
import textwrap

import chex
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from mjx_tactile import cameras

pytestmark = pytest.mark.slow   # compiles mjx.step and the ray casts

W, H = 16, 12
MAX_DEPTH = 1.0  # the far end of the floor seen by "overhead" lies beyond it
# 12 vertices of an icosahedron, 10 cm across: a convex mesh whose faces MuJoCo's hull makes
_PHI = (1 + 5 ** 0.5) / 2
_ICO = 0.05 / _PHI * np.array([(0, s1, s2 * _PHI) for s1 in (-1, 1) for s2 in (-1, 1)]
                              + [(s1, s2 * _PHI, 0) for s1 in (-1, 1) for s2 in (-1, 1)]
                              + [(s2 * _PHI, 0, s1) for s1 in (-1, 1) for s2 in (-1, 1)])


def _scene_xml(materials: bool) -> str:
  """Plane, box, sphere, capsule (group 3), mesh, cylinder, an invisible (alpha 0) box, an
  overhead camera and a wrist camera on a mocap body whose tool sits in its view."""
  mat = (lambda name: f'material="{name}"') if materials else (lambda name: "")
  ghost = 'material="ghost"' if materials else 'rgba="1 1 1 0"'
  assets = ('<material name="grey" rgba=".5 .5 .5 1"/><material name="ghost" rgba="1 1 1 0"/>'
            if materials else "")
  vertex = " ".join(f"{v:.6f}" for v in _ICO.ravel())
  return textwrap.dedent(f"""
    <mujoco>
      <default><geom contype="0" conaffinity="0"/></default>
      <asset><mesh name="ico" vertex="{vertex}"/>{assets}</asset>
      <worldbody>
        <light pos="0 0 3"/>
        <geom name="floor" type="plane" size="1 1 .1" {mat("grey")}/>
        <camera name="overhead" pos="0 -.5 .5" xyaxes="1 0 0 0 .707 .707" fovy="60"/>
        <body name="box" pos="-.2 0 .05"><freejoint/>
          <geom name="box" type="box" size=".06 .05 .05" euler="0 0 20" {mat("grey")}/></body>
        <body name="ball" pos=".15 .05 .07"><freejoint/>
          <geom name="ball" type="sphere" size=".07"/></body>
        <body name="pill" pos="-.02 .2 .05"><freejoint/>
          <geom name="pill" type="capsule" size=".04 .08" euler="0 90 0" group="3"/></body>
        <body name="gem" pos="0 -.12 .1"><freejoint/>
          <geom name="gem" type="mesh" mesh="ico" {mat("grey")}/></body>
        <body name="can" pos=".25 .2 .07" euler="30 0 0"><freejoint/>
          <geom name="can" type="cylinder" size=".05 .06"/></body>
        <body name="ghost" pos="-.05 -.3 .1"><freejoint/>
          <geom name="ghost" type="box" size=".05 .05 .05" {ghost}/></body>
        <body name="wrist" mocap="true" pos=".1 0 .6">
          <camera name="wrist" xyaxes="1 0 0 0 1 0" fovy="70"/>
          <geom name="tool" type="box" size=".03 .03 .01" pos=".03 0 -.05"/></body>
      </worldbody>
    </mujoco>""")


@pytest.fixture(scope="module")
def scene():
  return mujoco.MjModel.from_xml_string(_scene_xml(materials=True))


@pytest.fixture(scope="module")
def bare_scene():
  model = mujoco.MjModel.from_xml_string(_scene_xml(materials=False))
  assert model.nmat == 0
  return model


def _poses(model: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray]:
  """Two scene poses: qpos [2, nq] and the wrist's mocap_pos [2, 1, 3]."""
  qpos = np.tile(model.qpos0, (2, 1))
  for body, shift, yaw in (("box", (.05, .1, 0), 35), ("ball", (-.1, -.05, .02), 0),
                           ("gem", (.1, 0, .03), 50), ("can", (-.5, -.2, 0), 10)):
    adr = model.jnt_qposadr[model.body_jntadr[model.body(body).id]]
    qpos[1, adr:adr + 3] += shift
    quat = np.zeros(4)
    mujoco.mju_euler2Quat(quat, np.deg2rad([0, 0, yaw]), "xyz")
    mujoco.mju_mulQuat(qpos[1, adr + 3:adr + 7], quat, qpos[0, adr + 3:adr + 7].copy())
  mocap = np.tile(model.body_pos[model.body("wrist").id], (2, 1, 1))
  mocap[1, 0] += (-.25, .1, -.1)
  return qpos, mocap


def _forward_batch(model: mujoco.MjModel, qpos: np.ndarray, mocap: np.ndarray
                   ) -> tuple[mjx.Data, list[mujoco.MjData]]:
  """The poses through C mj_forward: mjx.Data [B] (mjx.forward's fields, without
  compiling it) and the MjData of each."""
  mj_datas = []
  for q, p in zip(qpos, mocap):
    mj_datas.append(mujoco.MjData(model))
    mj_datas[-1].qpos, mj_datas[-1].mocap_pos = q, p
    mujoco.mj_forward(model, mj_datas[-1])
  batch = jax.tree.map(lambda *x: jnp.stack(x), *(mjx.put_data(model, d) for d in mj_datas))
  return batch, mj_datas


def _mj_ray_images(model, data, camera, max_depth, geomgroup=None, flg_static=True,
                   bodyexclude=-1):
  """Reference depth [H, W] (z-depth) and segmentation [H, W] from C mj_ray, in float64."""
  cam = model.camera(camera).id
  focal = 0.5 * H / np.tan(np.deg2rad(model.cam_fovy[cam]) / 2)
  depth, seg = np.full((H, W), max_depth), np.full((H, W), -1)
  groups = None if geomgroup is None else np.asarray(geomgroup, np.uint8)
  for row in range(H):
    for col in range(W):
      unit = np.array([(col + 0.5 - W / 2) / focal, (H / 2 - row - 0.5) / focal, -1.0])
      unit /= np.linalg.norm(unit)
      geom = np.array([-1], np.int32)
      dist = mujoco.mj_ray(model, data, data.cam_xpos[cam], data.cam_xmat[cam].reshape(3, 3)
                           @ unit, groups, flg_static, bodyexclude, geom)
      if dist >= 0 and dist * -unit[2] <= max_depth:
        depth[row, col], seg[row, col] = dist * -unit[2], geom[0]
  return depth, seg


def _silhouette(seg: np.ndarray) -> np.ndarray:
  """[H, W] pixels with a 4-neighbour of another label."""
  edge = np.zeros(seg.shape, bool)
  edge[1:] |= seg[1:] != seg[:-1]
  edge[:-1] |= seg[:-1] != seg[1:]
  edge[:, 1:] |= seg[:, 1:] != seg[:, :-1]
  edge[:, :-1] |= seg[:, :-1] != seg[:, 1:]
  return edge


def _assert_matches(depth, seg, ref_depth, ref_seg):
  # A ray through a silhouette pixel grazes an edge, where float32 (MJX) and float64 (C)
  # rounding can turn a hit into a miss: those pixels, and only those, may disagree.
  depth, seg = np.asarray(depth), np.asarray(seg)
  differ = seg != ref_seg
  assert not np.any(differ & ~_silhouette(ref_seg)), np.argwhere(differ)
  assert differ.mean() <= 0.02, f"{differ.sum()} of {differ.size} pixels differ"
  np.testing.assert_allclose(depth[~differ], ref_depth[~differ], atol=1e-5, rtol=0)


_render_batch = jax.jit(cameras.render_batch)


def test_batch_after_step_matches_mj_ray(scene):
  """jit + vmap over two poses, data from mjx.step: both images agree with mj_ray."""
  mx = mjx.put_model(scene)
  qpos, mocap = _poses(scene)
  start, _ = _forward_batch(scene, qpos, mocap)
  data = jax.jit(jax.vmap(mjx.step, in_axes=(None, 0)))(mx, start)
  cam = cameras.make_camera(scene, "overhead", W, H, max_depth=MAX_DEPTH)
  images = _render_batch(cam, mx, data)
  chex.assert_shape([images.depth, images.segmentation], (2, H, W))
  chex.assert_tree_all_finite(images.depth)
  assert images.segmentation.dtype == jnp.int32
  seen = set()
  for b, mj_data in enumerate(mjx.get_data(scene, data)):
    ref_depth, ref_seg = _mj_ray_images(scene, mj_data, "overhead", MAX_DEPTH)
    _assert_matches(images.depth[b], images.segmentation[b], ref_depth, ref_seg)
    seen |= set(np.unique(ref_seg).tolist())
  # the view holds what the test is for: every shape, misses and far-clipped floor
  assert seen == {-1} | {scene.geom(g).id for g in ("floor", "box", "ball", "pill", "gem",
                                                    "can")}
  assert not np.array_equal(images.depth[0], images.depth[1])


def test_model_without_materials(bare_scene):
  """mjx.ray alone fails on an empty mat_rgba; the camera renders such a model."""
  mx = mjx.put_model(bare_scene)
  data, mj_datas = _forward_batch(bare_scene, *_poses(bare_scene))
  cam = cameras.make_camera(bare_scene, bare_scene.camera("overhead").id, W, H,
                            max_depth=MAX_DEPTH)
  images = _render_batch(cam, mx, data)
  for b, mj_data in enumerate(mj_datas):
    ref_depth, ref_seg = _mj_ray_images(bare_scene, mj_data, "overhead", MAX_DEPTH)
    _assert_matches(images.depth[b], images.segmentation[b], ref_depth, ref_seg)
  assert bare_scene.geom("ghost").id not in np.asarray(images.segmentation)


def test_geomgroup_hides_other_groups(scene):
  mx = mjx.put_model(scene)
  groups = (1, 1, 1, 0, 0, 0)  # the capsule is in group 3
  cam = cameras.make_camera(scene, "overhead", W, H, max_depth=MAX_DEPTH, geomgroup=groups)
  mj_data = mujoco.MjData(scene)
  mujoco.mj_forward(scene, mj_data)
  image = jax.jit(cameras.render)(cam, mx, mjx.put_data(scene, mj_data))
  _assert_matches(image.depth, image.segmentation,
                  *_mj_ray_images(scene, mj_data, "overhead", MAX_DEPTH, geomgroup=groups))
  assert scene.geom("pill").id not in np.asarray(image.segmentation)
  assert scene.geom("pill").id in _mj_ray_images(scene, mj_data, "overhead", MAX_DEPTH)[1]


def test_flg_static_false_hides_the_world(scene):
  mx = mjx.put_model(scene)
  mj_data = mujoco.MjData(scene)
  mujoco.mj_forward(scene, mj_data)
  cam = cameras.make_camera(scene, "overhead", W, H, max_depth=MAX_DEPTH, flg_static=False)
  image = jax.jit(cameras.render)(cam, mx, mjx.put_data(scene, mj_data))
  _assert_matches(image.depth, image.segmentation,
                  *_mj_ray_images(scene, mj_data, "overhead", MAX_DEPTH, flg_static=False))
  assert scene.geom("floor").id not in np.asarray(image.segmentation)


def test_bodyexclude_hides_the_cameras_own_tool(scene):
  mx = mjx.put_model(scene)
  mj_data = mujoco.MjData(scene)
  mujoco.mj_forward(scene, mj_data)
  data = mjx.put_data(scene, mj_data)
  tool, wrist = scene.geom("tool").id, scene.body("wrist").id
  render = jax.jit(cameras.render)
  with_tool = render(cameras.make_camera(scene, "wrist", W, H), mx, data)
  without = render(cameras.make_camera(scene, "wrist", W, H, bodyexclude="wrist"), mx, data)
  assert tool in np.asarray(with_tool.segmentation)
  assert tool not in np.asarray(without.segmentation)
  _assert_matches(with_tool.depth, with_tool.segmentation,
                  *_mj_ray_images(scene, mj_data, "wrist", 10.0))
  _assert_matches(without.depth, without.segmentation,
                  *_mj_ray_images(scene, mj_data, "wrist", 10.0, bodyexclude=wrist))


_RENDERER_SCRIPT = """
import sys
import mujoco, numpy as np
model = mujoco.MjModel.from_xml_path(sys.argv[1])
data = mujoco.MjData(model)
poses = np.load(sys.argv[2])
depths = []
with mujoco.Renderer(model, int(sys.argv[4]), int(sys.argv[5])) as renderer:
  renderer.enable_depth_rendering()
  for qpos, mocap in zip(poses["qpos"], poses["mocap"]):
    data.qpos, data.mocap_pos = qpos, mocap
    mujoco.mj_forward(model, data)
    renderer.update_scene(data, "overhead")
    depths.append(renderer.render().copy())
np.save(sys.argv[3], np.stack(depths))
"""


def test_depth_matches_mujoco_renderer(scene, tmp_path):
  """The pixel convention (top-left origin, vertical fovy, -z view axis) and z-depth agree
  with MuJoCo's own OpenGL depth rendering, under EGL in a subprocess."""
  width, height = 48, 36  # enough for every object to have pixels off its silhouette
  qpos, mocap = _poses(scene)
  (tmp_path / "scene.xml").write_text(_scene_xml(materials=True))
  np.savez(tmp_path / "poses.npz", qpos=qpos, mocap=mocap)
  run = subprocess.run(
      [sys.executable, "-c", _RENDERER_SCRIPT, str(tmp_path / "scene.xml"),
       str(tmp_path / "poses.npz"), str(tmp_path / "depth.npy"), str(height), str(width)],
      env={**os.environ, "MUJOCO_GL": "egl"}, capture_output=True, text=True, timeout=120,
      check=False)
  if run.returncode:
    pytest.skip(f"mujoco.Renderer under EGL failed: {run.stderr.strip()[-500:]}")
  gl_depth = np.load(tmp_path / "depth.npy")
  gl_far = scene.vis.map.zfar * scene.stat.extent
  mx = mjx.put_model(scene)
  data, _ = _forward_batch(scene, qpos, mocap)
  cam = cameras.make_camera(scene, "overhead", width, height, max_depth=gl_far)
  images = jax.jit(cameras.render_batch)(cam, mx, data)
  pill = scene.geom("pill").id  # group 3, which the renderer hides by default
  for b in range(2):
    seg, depth = np.asarray(images.segmentation[b]), np.asarray(images.depth[b])
    inside = ~_silhouette(seg) & (seg != pill)
    np.testing.assert_array_equal(seg[inside] < 0, gl_depth[b][inside] > 0.99 * gl_far)
    # the renderer draws spheres and cylinders as meshes, ~0.5 mm inside them at these sizes
    inside &= seg >= 0
    for name in ("floor", "box", "ball", "gem", "can"):
      assert np.any(inside & (seg == scene.geom(name).id)), name
    np.testing.assert_allclose(depth[inside], gl_depth[b][inside], atol=2e-3, rtol=0)


def test_uint8_and_normalised_depth():
  depth = jnp.array([[0.0, 1.0], [2.0, 5.0]])
  np.testing.assert_allclose(cameras.normalized_depth(depth, 2.0), [[0, .5], [1, 1]])
  image = cameras.depth_to_uint8(depth, 2.0)
  assert image.dtype == jnp.uint8
  np.testing.assert_array_equal(image, [[0, 128], [255, 255]])


def test_pixel_rays_follow_mujocos_convention():
  rays = cameras.pixel_ray_directions(90.0, 4, 2)  # tan(45 deg) = 1: focal = 1 pixel
  chex.assert_shape(rays, (2, 4, 3))
  np.testing.assert_allclose(rays[0, 0], [-1.5, 0.5, -1])  # top-left: left (-x) and up (+y)
  np.testing.assert_allclose(rays[1, 3], [1.5, -0.5, -1])


def test_unknown_camera_names_the_camera_and_lists_the_cameras(scene):
  with pytest.raises(ValueError, match=r"unknown camera 'side'.*\['overhead', 'wrist'\]"):
    cameras.make_camera(scene, "side", W, H)
  with pytest.raises(ValueError, match="camera id 7 out of range"):
    cameras.make_camera(scene, 7, W, H)


@pytest.mark.parametrize("width, height, field", [(0, H, "width"), (W, -3, "height"),
                                                  (16.0, H, "width"), (W, True, "height")])
def test_bad_resolution(scene, width, height, field):
  with pytest.raises(ValueError, match=f"{field} must be a positive integer"):
    cameras.make_camera(scene, "overhead", width, height)


def test_geoms_mjx_ray_cannot_see_are_named_in_a_warning():
  model = mujoco.MjModel.from_xml_string("""
    <mujoco><asset><hfield name="terrain" nrow="3" ncol="3" size="1 1 .1 .1"/></asset>
      <worldbody><camera name="eye" pos="0 0 1"/>
        <geom name="ground" type="hfield" hfield="terrain"/></worldbody></mujoco>""")
  with pytest.warns(UserWarning, match=r"hfield geoms \['ground'\] are invisible"):
    cameras.make_camera(model, "eye", W, H)


def test_bad_options(scene):
  with pytest.raises(ValueError, match="geomgroup must have 6 flags"):
    cameras.make_camera(scene, "overhead", W, H, geomgroup=(1, 1, 1))
  with pytest.raises(ValueError, match="unknown body 'elbow'"):
    cameras.make_camera(scene, "overhead", W, H, bodyexclude="elbow")
  with pytest.raises(ValueError, match="max_depth must be"):
    cameras.make_camera(scene, "overhead", W, H, max_depth=0.0)
  unusual = mujoco.MjModel.from_xml_string("""
    <mujoco><worldbody><camera name="ortho" projection="orthographic"/>
      <camera name="intrinsic" sensorsize=".01 .01" focal=".01 .01" resolution="10 10"/>
    </worldbody></mujoco>""")
  with pytest.raises(ValueError, match="'ortho' is orthographic"):
    cameras.make_camera(unusual, "ortho", W, H)
  with pytest.raises(ValueError, match="'intrinsic' sets sensorsize"):
    cameras.make_camera(unusual, "intrinsic", W, H)
