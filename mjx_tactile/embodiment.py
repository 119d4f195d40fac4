"""Embodiments: who records a demonstration, and how their body differs from the robot's.

MimicTouch (seed 000) records demonstrations with a human fingertip (a GelSight pad, an
ArUco marker tracked at 60 Hz, tactile at 30 Hz) and deploys on a robot. Here both are
configurations of the same scene: the demonstrator's pads are softer and less grippy, it
holds the peg 3 mm lower and 1 mm off-centre, its recorded pose carries tracking jitter
with outliers, and its streams run at 60 Hz (pose) and 30 Hz (tactile).
"""

import dataclasses


@dataclasses.dataclass(frozen=True)
class Embodiment:
  name: str
  env_overrides: dict            # applied to the env's default config
  pose_noise: float = 0.0        # m, std of recorded-pose jitter per axis
  outlier_prob: float = 0.0      # chance per frame of a tracking outlier
  outlier_scale: float = 0.0     # m, std of an outlier jump
  tactile_every: int = 1         # tactile frame held for this many pose frames


EMBODIMENTS = {
    "robot": Embodiment("robot", env_overrides={}),
    "demonstrator": Embodiment(
        "demonstrator",
        env_overrides={
            "ctrl_dt": 1 / 60, "scene.timestep": 1 / 600,
            "scene.pad_friction": 0.6,
            "tactile.normal_stiffness": 8.0e3, "tactile.shear_stiffness": 20.0,
            "tactile.friction": 0.6,
            "grasp_offset.x": 0.001, "grasp_offset.z": -0.003,
            "episode_length": 600,
        },
        pose_noise=0.0015, outlier_prob=0.02, outlier_scale=0.02, tactile_every=2),
}


def get(name: str) -> Embodiment:
  if name not in EMBODIMENTS:
    raise ValueError(f"embodiment must be one of {sorted(EMBODIMENTS)}, got {name!r}")
  return EMBODIMENTS[name]
