"""Demonstrator episodes as robot-rate steps: what a retrieval prior stores as its memory
and what the expert-aligned reward aligns rollouts to (MimicTouch, seed 000, app. D).

Hand poses are aligned to the robot's control rate, cleaned (IQR + median-3, low-pass),
and retargeted to the robot's grasp; actions are the robot delta-pose actions between
consecutive cleaned poses. Sensor streams (taxels, F/T, audio) are the demonstrator's
own, resampled onto the same grid: the embodiment gap stays in the memory, as it does on
a real robot.
"""

import os
from collections.abc import Sequence

import numpy as np
from flax import struct

from mjx_tactile import embodiment as embodiments
from mjx_tactile.datasets import episodes as episode_files
from mjx_tactile.datasets import manifest, processing, replay

PADS = ("left", "right")


@struct.dataclass
class RobotRateDemos:
  """D demonstrations on a common robot-rate grid of T steps (shorter ones padded with
  their last step, which holds the inserted peg)."""
  hand_rel: np.ndarray      # [D, T, 3] retargeted hand position minus the hole position, m
  hand_quat: np.ndarray     # [D, T, 4] hand orientation (w, x, y, z)
  gripper_rel: np.ndarray   # [D, T, 7] gripper position minus the hole position, quaternion
  tactile: np.ndarray       # [D, T, pads, N, 3] taxel forces F_n, F_t1, F_t2 minus the first, N
  ft: np.ndarray            # [D, T, 6] wrist F/T minus its first reading
  audio: np.ndarray | None  # [D, T, 64] log-mel averaged over frames, when recorded
  action: np.ndarray        # [D, T, 6] robot actions in [-1, 1]
  hole_pos: np.ndarray      # [D, 3] m
  length: np.ndarray        # [D] real steps of each demonstration
  success: np.ndarray       # [D] bool

  def steps(self) -> dict[str, np.ndarray]:
    """Every real step of every demonstration, flattened to [M, ...]."""
    valid = np.arange(self.hand_rel.shape[1])[None] < self.length[:, None]
    out = {"hand_rel": self.hand_rel[valid], "hand_quat": self.hand_quat[valid],
           "gripper_rel": self.gripper_rel[valid], "tactile": self.tactile[valid],
           "ft": self.ft[valid], "action": self.action[valid]}
    if self.audio is not None:
      out["audio"] = self.audio[valid]
    return out


def robot_rate_episode(arrays: dict, attrs: dict, ctrl_dt: float, action_scale: float,
                       demonstrator: embodiments.Embodiment,
                       robot: embodiments.Embodiment) -> dict[str, np.ndarray]:
  """One episode's streams [T_r, ...] on the robot grid (period `ctrl_dt` s)."""
  fps = float(attrs["fps"])
  pose = arrays["observations/ee_pose"][:, :3]
  if len(pose) < 3:
    raise episode_files.EpisodeError(f"episode {attrs.get('episode_index')}: {len(pose)} steps; "
                                     "need at least 3 to resample")
  times = np.arange(len(pose)) / fps
  rate = 1.0 / ctrl_dt
  _, aligned = processing.align_to_rate(times, pose, rate)
  if len(aligned) < 3:
    raise episode_files.EpisodeError(
        f"episode {attrs.get('episode_index')} lasts {times[-1]:.2f} s: under 3 robot steps "
        f"at {rate:g} Hz")
  cleaned = processing.process_poses(aligned, fs=rate, cutoff=min(2.0, 0.45 * rate))
  hand = replay.retarget(cleaned, demonstrator, robot)
  delta = np.diff(hand, axis=0, append=hand[-1:])       # the last step holds still
  action = np.zeros((len(hand), 6))
  action[:, :3] = np.clip(delta / action_scale, -1.0, 1.0)
  resample = lambda x: processing.align_to_rate(times, x, rate)[1][:len(hand)]
  tactile = np.stack([arrays[f"observations/tactile/{p}"][..., 1:] for p in PADS], axis=1)
  tactile = tactile - tactile[:1]       # tared, as the robot tares its pads at reset
  ft = arrays["observations/ft"] - arrays["observations/ft"][:1]
  hole = np.asarray(attrs["hole_pos"])
  quat = resample(arrays["observations/ee_pose"][:, 3:])
  gripper = resample(arrays["observations/gripper_pose"])
  gripper[:, :3] += hand - cleaned - hole     # retargeted, hole-relative
  out = {"hand_rel": hand - hole, "hand_quat": quat / np.linalg.norm(quat, axis=1, keepdims=True),
         "gripper_rel": gripper, "tactile": resample(tactile), "ft": resample(ft), "action": action}
  if "observations/audio" in arrays:
    out["audio"] = resample(arrays["observations/audio"].mean(axis=1))
  return out


def load_robot_rate(directory: str | Sequence[str], ctrl_dt: float, action_scale: float,
                    robot_name: str = "robot", successful_only: bool = True) -> RobotRateDemos:
  """Every (successful) episode of the complete dataset in `directory`, or of every
  dataset in a list of them, in order (each manifest is checked first), on the robot grid,
  padded to one length."""
  directories = [directory] if isinstance(directory, str) else list(directory)
  robot = embodiments.get(robot_name)
  episodes, hole, success, total = [], [], [], 0
  for one in directories:
    files = manifest.check_dataset(one)
    total += len(files)
    for path in files:
      arrays, attrs = episode_files.read_episode(path)
      if attrs["scene"] != "PegInsertion":
        raise episode_files.EpisodeError(
            f"{path}: a {attrs['scene']} episode; robot-rate demonstrations (tactile memory, "
            "the residual task) are made from PegInsertion datasets")
      if successful_only and not attrs["success"]:
        continue
      demonstrator = embodiments.get(str(attrs["embodiment"]))
      episodes.append(robot_rate_episode(arrays, attrs, ctrl_dt, action_scale, demonstrator,
                                         robot))
      hole.append(np.asarray(attrs["hole_pos"]))
      success.append(bool(attrs["success"]))
  if not episodes:
    raise ValueError(f"{', '.join(directories)}: none of its {total} episodes succeeded; a "
                     "prior needs successful demonstrations")
  has_audio = all("audio" in e for e in episodes)
  length = np.array([len(e["action"]) for e in episodes])
  t = int(length.max())
  pad = lambda x: np.concatenate([x, np.repeat(x[-1:], t - len(x), axis=0)])
  stack = lambda key: np.stack([pad(e[key]) for e in episodes]).astype(np.float32)
  action = stack("action")
  for i, n in enumerate(length):
    action[i, n:] = 0.0     # after the end a demonstration holds still
  return RobotRateDemos(hand_rel=stack("hand_rel"), hand_quat=stack("hand_quat"),
                        gripper_rel=stack("gripper_rel"), tactile=stack("tactile"), ft=stack("ft"),
                        audio=stack("audio") if has_audio else None, action=action,
                        hole_pos=np.stack(hole).astype(np.float32), length=length,
                        success=np.array(success))


def write_robot_rate_dataset(demos: RobotRateDemos, directory: str, fps: float) -> list[str]:
  """One episode file per demonstration, in the layout `train.masked_encoder` reads, and
  the manifest that makes them a dataset."""
  manifest.write_plan(directory, {"remedy": f"delete {directory}; the job that wrote it "
                                           "writes it again from its demonstrations"})
  paths = []
  for d, n in enumerate(demos.length):
    tactile = {p: np.concatenate([np.zeros(demos.tactile[d, :n, i, :, :1].shape),
                                  demos.tactile[d, :n, i]], axis=-1)
               for i, p in enumerate(PADS)}
    episode = {"observations/qpos": np.zeros((n, 1)),
               "observations/ee_pose": np.concatenate([demos.hand_rel[d, :n],
                                                       demos.hand_quat[d, :n]], -1),
               "observations/gripper_pose": demos.gripper_rel[d, :n],
               "observations/ft": demos.ft[d, :n], "observations/tactile": tactile,
               "action": demos.action[d, :n], "phase": np.zeros(n, np.int32)}
    attrs = {"scene": "PegInsertion", "config": {"note": "robot-rate, retargeted, hole-relative"},
             "embodiment": "demonstrator", "seed": 0, "success": bool(demos.success[d]), "fps": fps}
    path = os.path.join(directory, f"episode_{d:05d}.hdf5")
    episode_files.write_episode(path, episode, attrs)
    paths.append(path)
  manifest.write_manifest(directory, paths)
  return paths
