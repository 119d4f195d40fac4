"""Small synthetic robot-rate demonstrations shared by the residual task's tests."""

import numpy as np

from mjx_tactile.datasets import retarget

# -- a real brax PPO run ----------------------------------------------------------------

def synthetic_demos(rng, d=4, t=6):
  """A small memory: hand positions descending onto the hole, actions pointing down."""
  hand = np.zeros((d, t, 3), np.float32)
  hand[..., 2] = np.linspace(0.03, 0.0, t)[None] + 0.001 * rng.normal(size=(d, t))
  action = np.zeros((d, t, 6), np.float32)
  action[..., 2] = -0.5
  quat = np.zeros((d, t, 4), np.float32)
  quat[..., 0] = 1.0
  return retarget.RobotRateDemos(
      hand_rel=hand, hand_quat=quat, gripper_rel=np.concatenate([hand, quat], -1),
      tactile=rng.normal(size=(d, t, 2, 9, 3)).astype(np.float32),
      ft=rng.normal(size=(d, t, 6)).astype(np.float32), audio=None, action=action,
      hole_pos=rng.normal(scale=0.005, size=(d, 3)).astype(np.float32),
      length=np.full(d, t), success=np.ones(d, bool))
