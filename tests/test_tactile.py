"""The JAX tactile proxy against the installed C MuJoCo's own <tactile> sensor."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from mjx_tactile import tactile

OBJECTS = {"sphere": "0.012", "capsule": "0.008 0.012", "box": "0.012 0.009 0.007",
           "cylinder": "0.011 0.008", "ellipsoid": "0.014 0.010 0.007"}
FAR = 0.3


def _pad_scene(with_floor: bool) -> mujoco.MjModel:
  bodies = "".join(
      f'<body name="{k}" pos="{FAR * (i + 1)} 0 0"><freejoint/>'
      f'<geom name="{k}" type="{k}" size="{s}" contype="0" conaffinity="1"/></body>'
      for i, (k, s) in enumerate(OBJECTS.items()))
  floor = ('<geom name="floor" type="plane" size="1 1 0.01" pos="0 0 -0.05" contype="0" '
           'conaffinity="1"/>') if with_floor else ""
  # The sphere "bumper" makes the pad's body touch whatever nears the taxels; MJX has
  # sphere collisions with every primitive.
  return mujoco.MjModel.from_xml_string(f"""
  <mujoco><option gravity="0 0 0"/>
   <asset><mesh name="plate" builtin="plate" params="5 4" scale="0.010 0.008 0.002"/></asset>
   <worldbody>{floor}
    <body name="pad"><freejoint/>
     <geom name="bumper" type="sphere" size="0.02" contype="1" conaffinity="0"/>
     <geom name="taxels" type="mesh" mesh="plate" contype="0" conaffinity="0" mass="0"/>
    </body>{bodies}
   </worldbody>
   <sensor><tactile name="pad" geom="taxels" mesh="plate"/></sensor></mujoco>""")


def _random_quat(rng):
  q = rng.normal(size=4)
  return q / np.linalg.norm(q)


def _sample(m, kinds, rng, per_kind, max_depth=1.5e-3):
  """C MuJoCo configurations where `kinds` (one or two objects) touch the pad."""
  d = mujoco.MjData(m)
  names = list(OBJECTS)
  qpos, qvel, ref = [], [], []
  while len(qpos) < per_kind:
    mujoco.mj_resetData(m, d)
    d.qpos[3:7] = _random_quat(rng)
    for j in range(len(names)):
      d.qpos[7 + 7 * j:10 + 7 * j] = [FAR * (j + 1), 0, 0]
    for kind in kinds:
      a = 7 + 7 * names.index(kind)
      d.qpos[a:a + 3] = rng.uniform(-0.02, 0.02, 3)
      d.qpos[a + 3:a + 7] = _random_quat(rng)
    d.qvel[:] = rng.normal(size=m.nv) * 0.3
    mujoco.mj_forward(m, d)
    depth = d.sensordata[:20]
    if 0 < depth.max() <= max_depth and (depth > 0).sum() >= 2:
      qpos.append(d.qpos.copy())
      qvel.append(d.qvel.copy())
      ref.append(d.sensordata.copy())
  return np.array(qpos), np.array(qvel), np.array(ref)


@pytest.fixture(scope="module")
def pad_model():
  m = _pad_scene(with_floor=False)
  mx = mjx.put_model(m)
  sensors = tactile.TactileSensors(m)
  data0 = mjx.make_data(mx)
  fwd = lambda q, v: mjx.forward(mx, data0.replace(qpos=q, qvel=v))
  batched = jax.jit(jax.vmap(lambda q, v: sensors.sensordata(fwd(q, v))))
  return m, mx, sensors, fwd, batched


@pytest.mark.parametrize("kind", list(OBJECTS))
def test_matches_c_mujoco_on_random_contacts(pad_model, kind):
  m, _, _, _, batched = pad_model
  qpos, qvel, ref = _sample(m, [kind], np.random.default_rng(hash(kind) % 2**32), per_kind=12)
  out = np.asarray(batched(jnp.asarray(qpos), jnp.asarray(qvel)))
  n = 20
  assert ref[:, :n].max() > 5e-4, "samples must include real penetration"
  np.testing.assert_allclose(out[:, :n], ref[:, :n], atol=1e-5)       # depth: 10 um
  assert np.abs(ref[:, n:]).max() > 0.05, "samples must include sliding"
  np.testing.assert_allclose(out[:, n:], ref[:, n:], atol=1e-5, rtol=1e-5)


def test_two_geoms_at_once_max_depth_and_summed_speeds(pad_model):
  m, _, _, _, batched = pad_model
  qpos, qvel, ref = _sample(m, ["box", "ellipsoid"], np.random.default_rng(7), per_kind=12)
  out = np.asarray(batched(jnp.asarray(qpos), jnp.asarray(qvel)))
  np.testing.assert_allclose(out, ref, atol=1e-5, rtol=1e-5)


def test_plane_contact_matches_c_mujoco():
  m = _pad_scene(with_floor=True)
  d = mujoco.MjData(m)
  rng = np.random.default_rng(3)
  mx = mjx.put_model(m)
  sensors = tactile.TactileSensors(m)
  data0 = mjx.make_data(mx)
  f = jax.jit(lambda q, v: sensors.sensordata(mjx.forward(mx, data0.replace(qpos=q, qvel=v))))
  checked = 0
  while checked < 4:
    mujoco.mj_resetData(m, d)
    tilt = np.zeros(4)
    mujoco.mju_axisAngle2Quat(tilt, np.array([1.0, 0, 0]), rng.uniform(-0.05, 0.05))
    d.qpos[:7] = [0, 0, -0.05 + 0.0015 + rng.uniform(-1e-3, 1e-3), *tilt]
    for j in range(len(OBJECTS)):
      d.qpos[7 + 7 * j:10 + 7 * j] = [FAR * (j + 1), 0, 0.5]
    d.qvel[:6] = rng.normal(size=6) * 0.2
    mujoco.mj_forward(m, d)
    if not 0 < d.sensordata[:20].max() <= 1.5e-3:
      continue
    np.testing.assert_allclose(np.asarray(f(d.qpos, d.qvel)), d.sensordata, atol=1e-5, rtol=1e-5)
    checked += 1


def test_gradient_through_forward_and_proxy_is_finite(pad_model):
  m, _, sensors, fwd, _ = pad_model
  qpos, qvel, _ = _sample(m, ["sphere"], np.random.default_rng(11), per_kind=1)
  qpos = qpos[0]
  # Put the sphere's centre exactly on the centre taxel too: every norm there is at 0.
  centre = qpos.copy()
  d = mujoco.MjData(m)
  d.qpos[:] = centre
  mujoco.mj_forward(m, d)
  taxel = d.geom_xpos[1] + d.geom_xmat[1].reshape(3, 3) @ m.mesh_vert[10]
  a = 7
  centre[a:a + 3] = taxel
  loss = lambda q: jnp.sum(sensors.read(fwd(q, jnp.asarray(qvel[0]))).depth)
  grad_fn = jax.jit(jax.grad(loss))   # one compile for both points
  for q in (qpos, centre):
    grad = grad_fn(jnp.asarray(q))
    assert np.all(np.isfinite(np.asarray(grad)))
    assert np.abs(np.asarray(grad)).max() > 0


def test_penalty_forces_hand_computed():
  reading = tactile.TaxelReading(depth=jnp.array([[1e-3, 0.0, 2e-3]]),
                                 slip=jnp.array([[[0.01, -0.5], [0.3, 0.3], [-0.002, 0.0]]]))
  f = np.asarray(tactile.penalty_forces(reading, normal_stiffness=1e4, shear_stiffness=100.0,
                                        friction=0.5))
  # F_n = k_n d; F_t = clip(k_t v, +-mu F_n)
  np.testing.assert_allclose(f[0, 0], [10.0, 1.0, -5.0], rtol=1e-6)
  np.testing.assert_allclose(f[0, 1], [0.0, 0.0, 0.0], atol=1e-9)
  np.testing.assert_allclose(f[0, 2], [20.0, -0.2, 0.0], rtol=1e-6, atol=1e-9)


def test_depth_image_grid_and_scaling():
  plate_geom = '<geom name="g" type="mesh" mesh="plate" contype="0" conaffinity="0"/>'
  m = mujoco.MjModel.from_xml_string(f"""
  <mujoco><asset><mesh name="plate" builtin="plate" params="4 3" scale="0.004 0.003 0.001"/></asset>
   <worldbody><body><geom size="0.005"/>{plate_geom}</body>
   <body pos="1 0 0"><freejoint/><geom type="sphere" size="0.01"/></body></worldbody>
   <sensor><tactile geom="g" mesh="plate"/></sensor></mujoco>""")
  sensors = tactile.TactileSensors(m)
  grid = sensors.grid_index(0)
  assert grid.shape == (3, 4) and sorted(grid.ravel()) == list(range(12))
  # neighbouring pixels are one pitch (2 mm) apart in the geom frame
  verts = m.mesh_vert
  assert np.isclose(np.linalg.norm(verts[grid[0, 0]] - verts[grid[0, 1]]), 0.002, atol=1e-7)
  assert np.isclose(np.linalg.norm(verts[grid[0, 0]] - verts[grid[1, 0]]), 0.002, atol=1e-7)
  depth = jnp.arange(12) * 1e-4
  image = np.asarray(tactile.depth_image(depth, grid, max_depth=1e-3))
  assert image.dtype == np.uint8
  assert image[grid == 0][0] == 0 and image[grid == 11][0] == 255
  assert image[grid == 4][0] == round(0.4 * 255)


def test_marker_displacement_is_harmonic_outside_the_contact():
  h, w = 9, 11
  contact = np.zeros((h, w), bool)
  contact[3:6, 4:7] = True
  shear = jnp.where(jnp.asarray(contact)[..., None], jnp.array([1.0, -0.5]), 0.0)
  field = np.asarray(tactile.marker_displacement(shear, jnp.asarray(contact), iterations=2000))
  np.testing.assert_allclose(field[contact], np.broadcast_to([1.0, -0.5], (9, 2)))
  padded = np.pad(field, ((1, 1), (1, 1), (0, 0)))
  mean = 0.25 * (padded[:-2, 1:-1] + padded[2:, 1:-1] + padded[1:-1, :-2] + padded[1:-1, 2:])
  np.testing.assert_allclose(field[~contact], mean[~contact], atol=1e-5)
  # decays away from the patch, and keeps the direction of the shear
  assert 0 < field[4, 0, 0] < field[4, 3, 0] < 1.0
  np.testing.assert_allclose(field[~contact][:, 1], -0.5 * field[~contact][:, 0], atol=1e-6)


def test_bad_models_are_refused():
  no_sensor = mujoco.MjModel.from_xml_string(
      "<mujoco><worldbody><geom size='1'/></worldbody></mujoco>")
  with pytest.raises(ValueError, match="no <tactile>"):
    tactile.TactileSensors(no_sensor)
  m = _pad_scene(with_floor=False)
  with pytest.raises(ValueError, match="unknown tactile sensor"):
    tactile.TactileSensors(m, ["nope"])


def test_write_fills_sensordata_as_c_mujoco(pad_model):
  m, mx, sensors, fwd, _ = pad_model
  qpos, qvel, ref = _sample(m, ["capsule"], np.random.default_rng(21), per_kind=1)
  @jax.jit   # mjx.forward run eagerly dispatches (and compiles) op by op, minutes on CPU
  def left_and_written(q, v):
    data = fwd(q, v)
    return data.sensordata, sensors.write(data).sensordata

  left_by_mjx, written = left_and_written(jnp.asarray(qpos[0]), jnp.asarray(qvel[0]))
  assert np.abs(np.asarray(left_by_mjx)).max() == 0.0   # what MJX leaves
  np.testing.assert_allclose(np.asarray(written), ref[0], atol=1e-5, rtol=1e-5)
