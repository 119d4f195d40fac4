"""The simulated teleoperator (experts/teleoperation): varied, yet successful (issue 57)."""

import jax
import numpy as np
import pytest
from ml_collections import config_dict

import mjx_tactile
from mjx_tactile.experts import teleoperation as teleop

EPISODES = 10


@pytest.fixture(scope="module")
def demonstrations():
  env = mjx_tactile.make("PegInsertion")
  run = teleop.make_run(env, teleop.default_config(), env.config.episode_length)
  return jax.device_get(run(teleop.episode_keys(0, 0, EPISODES)))


@pytest.mark.slow
def test_no_two_demonstrations_share_an_action_sequence_yet_they_succeed(demonstrations):
  demo = demonstrations
  assert demo.success.mean() >= 0.9, demo.success
  actions = np.asarray(demo.action)                                 # [T, B, 6]
  for i in range(EPISODES):
    for j in range(i + 1, EPISODES):
      n = min(demo.length[i], demo.length[j])
      assert not np.allclose(actions[:n, i], actions[:n, j], atol=1e-3), (i, j)
  assert len(set(demo.length.tolist())) > EPISODES // 2   # the operators' pace differs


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
