"""The simulated teleoperator (experts/teleoperation) recorded through mjx_tactile.demos:
varied, yet successful (issue 57)."""

import numpy as np
import pytest
from ml_collections import config_dict

from mjx_tactile import demos
from mjx_tactile.datasets import episodes as ep
from mjx_tactile.datasets import manifest
from mjx_tactile.experts import teleoperation as teleop

EPISODES = 6   # 10 until 2026-12-23: the rollout, unlike the compile, grows with it


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
  out = str(tmp_path_factory.mktemp("teleop") / "data")
  summary = demos.generate("PegInsertion", EPISODES, "robot", out, batch=EPISODES, seed=0,
                           overrides={}, expert_overrides={}, progress=False,
                           demonstrator="teleoperation")
  return out, summary


@pytest.mark.slow
def test_no_two_demonstrations_share_an_action_sequence_yet_they_succeed(dataset):
  out, summary = dataset
  assert manifest.validate_dataset(out) == []
  episodes = [ep.read_episode(p) for p in ep.episode_files(out)]
  assert len(episodes) == EPISODES
  assert np.mean([attrs["success"] for _, attrs in episodes]) >= 0.9
  assert summary["success_rate"] >= 0.9
  actions = [arrays["action"] for arrays, _ in episodes]
  for i in range(EPISODES):
    for j in range(i + 1, EPISODES):
      n = min(len(actions[i]), len(actions[j]))
      assert not np.allclose(actions[i][:n], actions[j][:n], atol=1e-3), (i, j)
  assert len({len(a) for a in actions}) > EPISODES // 2   # the operators' pace differs
  assert all(attrs["config"]["demonstrator"] == "teleoperation" for _, attrs in episodes)


@pytest.mark.slow
def test_appending_with_the_other_demonstrator_is_refused_by_name(dataset):
  out, _ = dataset
  with pytest.raises(demos.OutError, match="demonstrator: dataset 'teleoperation', asked "
                                           "'scripted'"):
    demos.generate("PegInsertion", 2, "robot", out, batch=EPISODES, seed=0, overrides={},
                   expert_overrides={}, progress=False, mode="append")


def test_teleoperation_is_refused_for_other_envs():
  with pytest.raises(ValueError, match="records PegInsertion only"):
    demos.generate("ZipTieInsertion", 1, None, "/nonexistent/x", batch=1, seed=0,
                   overrides={}, expert_overrides={}, progress=False,
                   demonstrator="teleoperation")


@pytest.mark.parametrize("field,value,message", [
    ("speed_range", (0.0, 1.0), "speed_range must be above 0"),
    ("tracking_gain", (0.5, 1.5), "tracking_gain must be in"),
    ("pause_steps", (8, 2), "pause_steps must be"),
    ("tremor_std", 0.01, "tremor_std must be"),
    ("spiral_pitch", 0.003, "spiral_pitch must be"),
    ("tremble", 1.0, "unknown teleoperation field"),
])
def test_bad_style_settings_are_refused_by_name(field, value, message):
  cfg = teleop.default_config()
  if field in cfg:
    cfg[field] = value
  else:
    cfg = config_dict.ConfigDict(cfg.to_dict() | {field: value})
  with pytest.raises(ValueError, match=message):
    teleop.validate(cfg)
