"""MJX's private fields that mjx_tactile.mjx_internals reads exist, with the shapes the
env and the tactile proxy rely on, in the pinned mujoco-mjx."""

import importlib.metadata

import mujoco
import numpy as np
import pytest
from mujoco import mjx

from mjx_tactile import mjx_internals

_XML = """<mujoco><worldbody><geom type="plane" size="1 1 .1"/>
  <body pos="0 0 .049"><freejoint/><geom type="box" size=".05 .05 .05"/></body>
  </worldbody></mujoco>"""


def test_pinned_version_is_installed():
  assert importlib.metadata.version("mujoco-mjx") == mjx_internals.PINNED_MJX_VERSION


@pytest.mark.slow
def test_private_fields_match_c_mujoco_on_a_pressed_box():
  m = mujoco.MjModel.from_xml_string(_XML)   # a box 1 mm into a plane
  d = mujoco.MjData(m)
  mujoco.mj_forward(m, d)
  mx = mjx.put_model(m)
  dx = mjx.forward(mx, mjx.make_data(mx))
  contact = mjx_internals.contacts(dx)
  slots = mjx_internals.contact_slots(dx)
  assert d.ncon == slots == 4
  assert contact.dist.shape == (slots,) and contact.geom.shape == (slots, 2)
  np.testing.assert_allclose(np.asarray(contact.dist), d.contact.dist[:4], atol=1e-7)
  np.testing.assert_array_equal(np.asarray(contact.efc_address), d.contact.efc_address[:4])
  # pyramid cones, 4 rows a contact, as C MuJoCo solves them
  np.testing.assert_allclose(np.asarray(mjx_internals.efc_force(dx)), d.efc_force, rtol=1e-4)
