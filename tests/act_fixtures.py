"""A small bimanual dataset in the layout mjx_tactile.demos writes for ZipTieInsertion
(episode files, index and manifest), with synthetic streams: the action is a fixed
function of the joint state, so that a policy can learn it."""

import os

import numpy as np

from mjx_tactile.datasets import episodes as ep
from mjx_tactile.datasets import manifest
from mjx_tactile.envs import zip_tie_insertion
from mjx_tactile.experts import bimanual

ENV_OVERRIDES = {"cameras": {"width": 8, "height": 6}, "episode_length": 12}
CAMERAS = ("top", "left_wrist", "right_wrist")
TAXELS = 768


def env_config() -> dict:
  cfg = zip_tie_insertion.default_config()
  cfg.cameras.width, cfg.cameras.height = 8, 6
  cfg.episode_length = 12
  return cfg.to_dict()


def write_dataset(path, lengths=(14, 16, 18), cameras=CAMERAS, seed=0) -> str:
  rng = np.random.default_rng(seed)
  os.makedirs(path, exist_ok=True)
  config = {"env": env_config(), "expert": bimanual.default_config().to_dict(),
            "embodiment": bimanual.EMBODIMENT}
  for i, t in enumerate(lengths):
    qpos = rng.normal(0.0, 0.1, (t, 14)).astype(np.float32)
    pads = np.zeros((t, TAXELS, 4), np.float32)
    pads[..., 0] = rng.uniform(0.0, 1e-3, (t, TAXELS))
    episode = {
        "observations/qpos": qpos,
        "observations/ee_pose": np.tile([0.0, 0.0, 0.1, 1.0, 0.0, 0.0, 0.0], (t, 2, 1)),
        "observations/ft": rng.normal(size=(t, 2, 6)).astype(np.float32),
        "observations/tactile": {p: pads for p in bimanual.PADS},
        "observations/images": {c: rng.integers(0, 255, (t, 6, 8, 1), dtype=np.uint8)
                                for c in cameras},
        "action": np.tanh(3.0 * qpos[:, ::-1]),
        "phase": np.zeros(t, np.int32),
    }
    attrs = {"scene": "ZipTieInsertion", "config": config, "embodiment": bimanual.EMBODIMENT,
             "seed": seed, "episode_index": i, "success": True, "fps": 20.0,
             "subtasks": {"grasp": True, "align": True, "insert": True}, "flipped": bool(i % 2)}
    ep.write_episode(os.path.join(path, f"episode_{i:05d}.hdf5"), episode, attrs)
  ep.write_index(str(path), {})
  manifest.write_manifest(str(path), None, None, ep.REQUIRED_ATTRS + ("episode_index",),
                          "python -m mjx_tactile.demos --env ZipTieInsertion")
  return str(path)
