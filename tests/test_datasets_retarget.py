"""Demonstrator episodes as robot-rate, retargeted steps."""

import numpy as np

from mjx_tactile import embodiment as embodiments
from mjx_tactile.datasets import retarget


def test_robot_rate_actions_are_the_retargeted_pose_deltas():
  demo, robot = embodiments.get("demonstrator"), embodiments.get("robot")
  t = np.arange(61) / 60.0                                 # 1 s at 60 Hz
  pose = np.zeros((61, 7))
  pose[:, 0] = 0.01 * t                                    # 1 cm/s along x
  pose[:, 3] = 1.0
  tactile = np.zeros((61, 9, 4))
  tactile[:, :, 1] = 2.0 + t[:, None]
  arrays = {"observations/ee_pose": pose, "observations/gripper_pose": pose,
            "observations/ft": np.ones((61, 6)),
            "observations/tactile/left": tactile, "observations/tactile/right": tactile}
  attrs = {"fps": 60.0, "hole_pos": [0.002, 0.0, 0.0], "episode_index": 0}
  out = retarget.robot_rate_episode(arrays, attrs, ctrl_dt=0.1, action_scale=0.004,
                                    demonstrator=demo, robot=robot)
  assert out["action"].shape == (11, 6)
  # 1 mm per 0.1 s step, 4 mm per unit action: 0.25 away from the ends, where the
  # zero-phase 2 Hz low-pass bends the ramp; the last step holds still
  np.testing.assert_allclose(out["action"][3:-3, 0], 0.25, atol=0.005)
  np.testing.assert_allclose(out["action"][-1], 0.0)
  # actions integrate to the cleaned, retargeted path
  path = out["hand_rel"][:, 0]
  np.testing.assert_allclose(np.cumsum(out["action"][:-1, 0]) * 0.004, path[1:] - path[0],
                             atol=1e-9)
  offset = np.array([0.001, 0.0, -0.003])                  # the demonstrator's grasp offset
  np.testing.assert_allclose(out["hand_rel"][0], pose[0, :3] + offset - [0.002, 0, 0], atol=5e-4)
  np.testing.assert_allclose(out["hand_rel"][5, 1:], (offset - [0.002, 0, 0])[1:], atol=1e-9)
  np.testing.assert_allclose(out["tactile"][:, 0, 0, 0], np.arange(11) / 10, atol=1e-9)  # tared
  np.testing.assert_allclose(out["ft"], 0.0)
