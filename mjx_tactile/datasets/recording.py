"""Batched expert rollouts -> episode files, with the recording embodiment's artefacts."""

import numpy as np

from mjx_tactile import embodiment as embodiments
from mjx_tactile import tactile
from mjx_tactile.experts import peg_insertion as expert

PADS = ("left", "right")
IMAGE_MAX_DEPTH = 1.5e-3   # m, depth at which a tactile image pixel saturates


def tracking_noise(poses: np.ndarray, body: embodiments.Embodiment,
                   rng: np.random.Generator) -> np.ndarray:
  """Poses [T, 7] with ArUco-like jitter and outliers on the position (seed 000, app. D)."""
  if body.pose_noise == 0 and body.outlier_prob == 0:
    return poses
  noisy = poses.copy()
  noisy[:, :3] += rng.normal(0.0, body.pose_noise, (len(poses), 3))
  jump = rng.random(len(poses)) < body.outlier_prob
  noisy[jump, :3] += rng.normal(0.0, body.outlier_scale, (int(jump.sum()), 3))
  return noisy


def hold(stream: np.ndarray, every: int) -> np.ndarray:
  """[T, ...] a stream sampled every `every` frames, each sample held until the next."""
  return stream[(np.arange(len(stream)) // every) * every]


def episodes_from_demonstrations(demo: expert.Demonstrations, env, body: embodiments.Embodiment,
                                 first_index: int, seed: int, config: dict):
  """Yield (episode arrays, attrs) for each env of a batch of demonstrations."""
  arrays = {k: np.asarray(v) for k, v in demo.obs.items()}
  action, phase = np.asarray(demo.action), np.asarray(demo.phase)
  lengths, success = np.asarray(demo.length), np.asarray(demo.success)
  k_n = env.config.tactile.normal_stiffness
  # the whole batch at once: one dispatch of the image op, not one compile per episode length
  forces_all = hold(arrays["tactile"], body.tactile_every)   # [T, B, pads, N, 3]
  depth_all = forces_all[..., :1] / k_n
  grid = env.tactile_sensors.grid_index(0)
  images_all = (np.asarray(tactile.depth_image(depth_all[..., 0], grid, IMAGE_MAX_DEPTH))
                if grid.size else None)   # [T, B, pads, H, W]
  for b in range(action.shape[1]):
    index = first_index + b
    rng = np.random.default_rng([seed, index])
    steps = int(lengths[b])
    forces, depth = forces_all[:steps, b], depth_all[:steps, b]   # [T, pads, N, 3], [T, pads, N, 1]
    pads = {p: np.concatenate([depth[:, i], forces[:, i]], axis=-1) for i, p in enumerate(PADS)}
    episode = {
        "observations/qpos": arrays["qpos"][:steps, b],
        "observations/ee_pose": tracking_noise(arrays["ee_pose"][:steps, b], body, rng),
        "observations/gripper_pose": tracking_noise(arrays["gripper_pose"][:steps, b], body, rng),
        "observations/ft": arrays["ft"][:steps, b],
        "observations/tactile": pads,
        "action": action[:steps, b],
        "phase": phase[:steps, b].astype(np.int32),
    }
    if images_all is not None:
      episode["observations/tactile_image"] = {
          p: images_all[:steps, b, i] for i, p in enumerate(PADS)}
    if "audio" in arrays:
      episode["observations/audio"] = arrays["audio"][:steps, b]
    attrs = {"scene": "PegInsertion", "config": config, "embodiment": body.name,
             "seed": int(seed), "episode_index": int(index), "success": bool(success[b]),
             "fps": float(1.0 / env.config.ctrl_dt),
             "tactile_fps": float(1.0 / (env.config.ctrl_dt * body.tactile_every)),
             "hole_pos": np.asarray(demo.hole_pos[b]).tolist()}
    yield episode, attrs
