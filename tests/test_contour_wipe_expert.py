"""The ContourWipe contour follower (seed 004's demonstrations): recorded on CPU through
mjx_tactile.demos, its episodes complete the wipe within the 10 N bound, and the dataset
validates, reloads and exports to LeRobot."""

import numpy as np
import pytest

from mjx_tactile import demos
from mjx_tactile.datasets import episodes, lerobot, manifest
from mjx_tactile.envs import contour_wipe as wipe_env
from mjx_tactile.experts import contour_wipe as expert


def test_bad_expert_config_is_refused_naming_the_field():
  cfg = expert.default_config()
  cfg.force_target = 12.0
  with pytest.raises(ValueError, match=r"expert.force_target must be in \(0, 10\] N"):
    expert.validate(cfg)
  cfg = expert.default_config()
  cfg.normal_samples = 0
  with pytest.raises(ValueError, match="expert.normal_samples must be an integer >= 1"):
    expert.validate(cfg)
  cfg = expert.default_config()
  cfg.action_noise = 0.8
  with pytest.raises(ValueError, match=r"expert.action_noise must be in \[0, 0.5\]"):
    expert.validate(cfg)


@pytest.mark.slow   # compiles the expert's rollout (~70 s on 2 cores)
def test_recorded_wipes_complete_within_the_force_bound_and_reload(tmp_path):
  out = str(tmp_path / "wipe")
  summary = demos.generate("ContourWipe", episodes=2, body_name=None, out=out, batch=2, seed=0,
                           overrides={"wipe_length": 0.05, "episode_length": 40},
                           expert_overrides={}, progress=False)
  assert summary["success_rate"] == 1.0
  assert manifest.validate_dataset(out) == []
  for path in episodes.episode_files(out):
    arrays, attrs = episodes.read_episode(path)
    assert attrs["outcome"] == wipe_env.OUTCOMES[wipe_env.COMPLETED]
    assert attrs["part"] == "upper_arm" and attrs["pose"] == "supine"
    t = len(arrays["action"])
    assert arrays["observations/depth"].shape == (t, 18, 32)
    assert arrays["observations/tactile_depth"].shape == (t, 24, 32)
    assert arrays["observations/proprio"].shape == (t, 7)
    assert arrays["observations/tactile/pad"].shape == (t, 32 * 24, 4)
    assert np.all(np.abs(arrays["action"]) <= 1.0)
    touching = arrays["contact"].astype(bool)
    first = int(np.argmax(touching))
    assert touching[first:].mean() >= 0.9 and arrays["progress"][-1] >= 0.9
    for key in ("contact_force", "normal_force"):
      force = arrays[key][touching]
      assert 1.0 < force.mean() <= 10.0, (key, force)
    np.testing.assert_array_equal(arrays["observations/tactile_depth"][0], 0.0)
  lerobot.export(out, str(tmp_path / "lerobot"), video=False)
