"""Scene construction, bad input, hole geometry, and MJX against C MuJoCo."""

import itertools

import jax
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from mjx_tactile.scenes import layouts
from mjx_tactile.scenes import peg_insertion as scene


def _cfg(**kw):
  cfg = scene.default_config()
  for k, v in kw.items():
    cfg[k] = v
  return cfg


@pytest.mark.parametrize("shape,size",
                         list(itertools.product(scene.PEG_SHAPES, scene.PEG_SIZES_MM)))
def test_every_peg_builds_and_its_mesh_fits_mjx(shape, size):
  m = scene.load(_cfg(peg_shape=shape, peg_size=size / 1000))
  shaft = m.geom("peg_shaft")
  if shape == "cube":
    assert shaft.type == mujoco.mjtGeom.mjGEOM_BOX
  else:
    assert shaft.type == mujoco.mjtGeom.mjGEOM_MESH
    assert m.mesh_vertnum[shaft.dataid] <= 32


@pytest.mark.parametrize("shape", scene.PEG_SHAPES)
def test_hole_clearance_is_half_the_clearance_per_side(shape):
  cfg = _cfg(peg_shape=shape, peg_size=0.015, clearance=0.001)
  m = scene.load(cfg)
  d = mujoco.MjData(m)
  mujoco.mj_forward(m, d)
  shaft = m.geom("peg_shaft").id
  walls = [g for g in range(m.ngeom) if (m.geom(g).name or "").startswith("wall")]
  # Move the peg (centred) into the hole: each wall is 0.5 mm away along its normal.
  d.qpos[2] = -0.02
  mujoco.mj_forward(m, d)
  gaps = [mujoco.mj_geomDistance(m, d, shaft, w, 0.01, None) for w in walls]
  np.testing.assert_allclose(gaps, 0.0005, atol=2e-5)


@pytest.mark.parametrize("field,value,match", [
    ("clearance", -0.001, "clearance must be >= 0"),
    ("clearance", 0.003, r"clearance must be in \[0.0005, 0.002\]"),
    ("peg_shape", "star", "peg_shape must be one of"),
    ("peg_size", 0.1, r"peg_size must be in"),
    ("hole_peg_size", 0.010, "wider than its hole"),
    ("round_segments", 20, "round_segments"),
    ("wrist_armature_translation", 0.0, r"wrist_armature_translation must be in \(0, 1\]"),
    ("grasp_armature_rotation", 0.1, r"grasp_armature_rotation must be in \(0, 0.01\]"),
])
def test_bad_scene_input_names_the_field(field, value, match):
  cfg = _cfg(peg_size=0.015)
  cfg[field] = value
  with pytest.raises(ValueError, match=match):
    scene.build_xml(cfg)


def test_layout_that_does_not_fit_its_pad():
  with pytest.raises(ValueError, match="pad_half_width"):
    scene.build_xml(_cfg(tactile_layout="uskin", pad_half_width=0.010))
  with pytest.raises(ValueError, match="tactile_layout must be one of"):
    scene.build_xml(_cfg(tactile_layout="nope"))


@pytest.mark.parametrize("name", sorted(layouts.LAYOUTS))
def test_layouts_give_their_taxel_grids(name):
  layout = layouts.LAYOUTS[name]
  m = scene.load(_cfg(tactile_layout=name))
  sensor = m.sensor("tactile_left")
  assert sensor.dim[0] == 3 * layout.num_taxels
  verts = m.mesh_vert[m.mesh_vertadr[sensor.objid[0]]:][:layout.num_taxels]
  spans = np.sort(verts.max(0) - verts.min(0))
  np.testing.assert_allclose(spans[1:], sorted([(layout.rows - 1) * layout.pitch,
                                                (layout.cols - 1) * layout.pitch]), atol=1e-7)


def test_taxels_lie_on_the_inner_pad_faces():
  m = scene.load(_cfg(tactile_layout="papillarray"))
  d = mujoco.MjData(m)
  mujoco.mj_forward(m, d)
  handle = m.geom("peg_handle")
  for side, sign in (("left", 1), ("right", -1)):
    g = m.geom(f"taxels_{side}").id
    verts = m.mesh_vert[m.mesh_vertadr[m.geom_dataid[g]]:][:9]
    world = d.geom_xpos[g] + verts @ d.geom_xmat[g].reshape(3, 3).T
    # inside the handle face by the grasp squeeze
    np.testing.assert_allclose(world[:, 1], sign * (handle.size[1] - 3e-4), atol=1e-9)


def _compare_after_steps(cfg, nstep=20):
  m = scene.load(cfg)
  d = mujoco.MjData(m)
  d.ctrl[:6] = [0.002, -0.001, -0.004, 0.02, -0.01, 0.03]
  d.mocap_pos[0] = [0.004, 0.0, 0.0]
  mx = mjx.put_model(m)
  dx = mjx.put_data(m, d)
  step = jax.jit(mjx.step)
  for _ in range(nstep):
    mujoco.mj_step(m, d)
    dx = step(mx, dx)
  return m, d, dx


@pytest.mark.slow   # compiles an MJX step per peg shape
@pytest.mark.parametrize("shape", ["cube", "cylinder"])
def test_mjx_matches_c_mujoco_after_20_steps(shape):
  # As MuJoCo's own mjx tests: step both from the same state and compare the state.
  # The peg touches the rim and the pads from the first step. MJX's convex contacts differ
  # slightly from C's (measured: slides < 1e-5 m, hinges < 3.5e-4 rad, qvel < 3%).
  m, d, dx = _compare_after_steps(_cfg(peg_shape=shape, start_height=0.0005))
  assert d.ncon >= 8
  slide = m.jnt_type == mujoco.mjtJoint.mjJNT_SLIDE
  qpos = np.asarray(dx.qpos)
  np.testing.assert_allclose(qpos[slide], d.qpos[slide], atol=2e-5)
  np.testing.assert_allclose(qpos[~slide], d.qpos[~slide], atol=5e-4)
  np.testing.assert_allclose(np.asarray(dx.qvel), d.qvel, rtol=0.05, atol=1.5e-2)
  np.testing.assert_allclose(np.asarray(dx.xpos), d.xpos, atol=2e-5)


def test_soft_wrist_springs_and_their_deflection_under_contact():
  m = scene.load(_cfg(soft_wrist=True, peg_shape="cube", peg_size=0.015))
  k = scene.SOFT_WRIST_SPRING
  r = scene.default_config().wrist_spring_radius
  stiff = {m.joint(j).name: m.jnt_stiffness[j] for j in range(m.njnt)}
  assert stiff["wrist_z"] == pytest.approx(3 * k)             # three springs in parallel
  assert stiff["wrist_rx"] == pytest.approx(1.5 * k * r * r)  # sum k (r sin theta)^2
  d = mujoco.MjData(m)
  d.mocap_pos[0] = [0.006, 0.0, 0.0]   # the peg lands on the rim
  d.ctrl[2] = -0.012
  for _ in range(1500):
    mujoco.mj_step(m, d)
  peg = m.body("peg").id
  hole = m.body("hole").id
  force = np.zeros(6)
  push = 0.0
  for i in range(d.ncon):
    c = d.contact[i]
    bodies = {m.geom_bodyid[c.geom1], m.geom_bodyid[c.geom2]}
    if bodies == {peg, hole}:
      mujoco.mj_contactForce(m, d, i, force)
      push += abs(force[0] * c.frame[2])   # world-z part of the normal force
  assert push > 2.0
  # at rest the wrist spring carries the contact load: 3k * deflection = F
  assert d.qpos[m.joint("wrist_z").qposadr[0]] * 3 * k == pytest.approx(push, rel=0.05)
