"""Collision pairs and contact slots per scene stay within a stated budget (issue 58).

Collision is most of the MJX step and MJX computes every candidate pair every step, so a
scene change that adds pairs (a wall geom, a contype bit) slows every env. The budgets are
the scenes' counts when they were stated (2026-12-22); lower them when a scene gets
cheaper. The 12-sided round hole is 13 convex pairs with the peg (12 wall segments and the
floor) plus the two pads on the handle; the cube's hole is 4 walls and the floor.
"""

import pytest
from mujoco import mjx

import mjx_tactile
from mjx_tactile import mjx_internals

# (env, overrides) -> (collision pairs, contact slots)
BUDGETS = {
    ("PegInsertion", "cylinder"): (15, 60),
    ("PegInsertion", "elliptic"): (15, 60),
    ("PegInsertion", "hexagonal"): (9, 36),
    ("PegInsertion", "cube"): (7, 28),
    ("ExploratoryInsertion", "cylinder"): (15, 60),
    ("ZipTieInsertion", None): (9, 20),
    ("VelcroFastening", None): (5, 20),
    ("ContourWipe", None): (8, 16),        # only the pad collides, with the limb's capsules
}


def test_every_registered_env_has_a_budget():
  assert set(mjx_tactile.registered()) <= {env for env, _ in BUDGETS}


@pytest.mark.parametrize("env_name,peg_shape", list(BUDGETS))
def test_collision_pairs_and_contact_slots_within_budget(env_name, peg_shape):
  overrides = {"scene.peg_shape": peg_shape} if peg_shape else {}
  mj_model = mjx_tactile.make(env_name, **overrides).mj_model
  pairs = mjx_internals.collision_pairs(mj_model)
  slots = mjx_internals.contact_slots(mjx.make_data(mjx.put_model(mj_model)))
  max_pairs, max_slots = BUDGETS[(env_name, peg_shape)]
  assert pairs <= max_pairs, f"{env_name} {peg_shape}: {pairs} collision pairs > {max_pairs}"
  assert slots <= max_slots, f"{env_name} {peg_shape}: {slots} contact slots > {max_slots}"
