"""The start states bench.sim times C MuJoCo and MJX from."""

import mujoco
import numpy as np
import pytest

import mjx_tactile
from bench import sim

pytestmark = pytest.mark.slow   # compiles the benchmark's MJX step


def test_start_states_are_what_their_names_say():
  env = mjx_tactile.make("PegInsertion")
  m = env.mj_model
  shaft = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "peg_shaft")
  hole = m.geom_bodyid[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "hole_base")]
  tip = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "peg_tip")
  states = sim.start_states(env)
  for name, (data, ctrl) in states.items():
    assert ctrl.shape == (m.nu,)
    pairs = data.contact.geom[:data.ncon]
    with_hole = [p for p in pairs if shaft in p and hole in m.geom_bodyid[p]]
    if name == "grasped":
      assert not with_hole and data.ncon > 0   # only the pads on the handle
    else:
      assert with_hole, "the peg presses on the hole"
      assert data.site_xpos[tip, 2] < -0.005, "the tip is well inside the hole"
  assert np.isfinite(states["inserting"][0].qpos).all()
