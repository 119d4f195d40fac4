"""VTTB's data and live policy (tasks/vttb, datasets/histories): history windows and
strided actions against a NumPy loop, the seed's scalings, and the live policy feeding the
model exactly what training feeds it, every `stride` steps."""

import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from configs import vttb as vttb_config
from mjx_tactile.datasets import histories
from tasks import vttb

H, W, h, w = 3, 4, 2, 3
LENGTHS = (11, 7, 13)


def history_data(seed=0) -> histories.HistoryData:
  rng = np.random.default_rng(seed)
  s = sum(LENGTHS)
  starts = np.repeat(np.cumsum((0,) + LENGTHS[:-1]), LENGTHS)
  ends = np.repeat(np.cumsum(LENGTHS), LENGTHS)
  return histories.HistoryData(
      depth=rng.uniform(0.0, 0.6, (s, H, W)).astype(np.float32),
      tactile=rng.uniform(-3e-3, 3e-3, (s, h, w)).astype(np.float32),
      proprio=rng.normal(size=(s, 7)).astype(np.float32),
      action=rng.uniform(-1, 1, (s, 6)).astype(np.float32),
      episode_start=starts.astype(np.int64), episode_end=ends.astype(np.int64),
      part=("upper_arm", "lower_arm", "upper_arm"), fps=10.0)


def test_history_windows_and_strided_actions_match_a_numpy_loop():
  data = history_data()
  history, stride = 4, 3
  indices = np.array([0, 5, 10, 11, 14, 17, 30])
  frames, is_pad = histories.history_indices(data, indices, history, stride)
  actions = histories.strided_actions(data, frames, stride)
  for row, t in enumerate(indices):
    start, end = data.episode_start[t], data.episode_end[t]
    for j in range(history):
      want = t - (history - 1 - j) * stride
      assert is_pad[row, j] == (want < start)
      assert frames[row, j] == max(want, start)
      f = frames[row, j]
      np.testing.assert_allclose(actions[row, j],
                                 data.action[f:min(f + stride, end)].sum(0), rtol=1e-6)
  # the last frame is always the sample's own step, never padded
  np.testing.assert_array_equal(frames[:, -1], indices)
  assert not is_pad[:, -1].any()


def test_statistics_scale_strided_actions_into_minus_one_one():
  data = history_data()
  stats = vttb.statistics(data, stride=2)
  norm = vttb.Normalization.from_arrays(stats)
  every = np.arange(data.num_steps)
  batch = vttb.training_batch(data, every, 1, 2, 0.5, 2e-3, norm)
  actions = np.asarray(batch["actions"])[:, 0]
  np.testing.assert_allclose(actions.min(0), -1.0, atol=1e-5)
  np.testing.assert_allclose(actions.max(0), 1.0, atol=1e-5)
  proprio = np.asarray(batch["proprio"])[:, 0]
  np.testing.assert_allclose(proprio.mean(0), 0.0, atol=1e-5)
  np.testing.assert_allclose(proprio.std(0), 1.0, atol=1e-4)
  depth, tac = np.asarray(batch["depth"]), np.asarray(batch["tactile"])
  np.testing.assert_allclose(depth[:, 0, ..., 0], np.clip(data.depth / 0.5, 0, 1), rtol=1e-6)
  np.testing.assert_allclose(tac[:, 0, ..., 0], np.clip(data.tactile / 2e-3, -1, 1), rtol=1e-6)
  assert tac.min() == -1.0 and tac.max() == 1.0    # the fixture exceeds 2 mm both ways


@pytest.fixture(scope="module")
def tiny_model_config():
  config = vttb_config.get_config().model_config
  config.update(history=3, dim=8, heads=2, layers=1, cross_layers=1, ffn_dim=8,
                patch_grid=(1, 2))
  config.backbone.update(width=2, stage_sizes=(1,), group_size=2)
  config.head.hidden_sizes = (8,)
  return config


def test_live_policy_feeds_the_model_what_training_does_at_every_step(
    monkeypatch, tiny_model_config):
  """The episode's recorded observations, replayed as live ones, give the model at every
  step t the batch training_batch builds for step t (frames t - (T - 1 - j) s, those
  before the episode padded), and the env gets 1/s of the de-normalised prediction."""
  data = history_data()
  stride, history = 2, tiny_model_config.history
  norm = vttb.Normalization.from_arrays(vttb.statistics(data, stride))
  seen = []

  def fake_action(params, batch, key, name, config, sample=False):
    seen.append(jax.tree.map(np.asarray, batch))
    return jnp.tanh(jnp.sum(batch["proprio"][:, -1, :6], axis=-1, keepdims=True)
                    * jnp.ones((1, 6)))

  monkeypatch.setattr(vttb.vttb_registry, "policy_action", fake_action)
  env = types.SimpleNamespace(
      observation_size={"depth": (H, W), "tactile": (h, w), "proprio": (7,)},
      config=types.SimpleNamespace(camera=types.SimpleNamespace(max_depth=0.5)))
  init, policy = vttb.make_policy(env, "vttb", tiny_model_config, norm, stride, 2e-3)
  state = init(None)
  length = LENGTHS[0]
  actions = []
  with jax.disable_jit():   # the fake model records its inputs as concrete arrays
    for t in range(length):
      obs = {"depth": data.depth[t], "tactile": data.tactile[t], "proprio": data.proprio[t]}
      action, state = policy(None, obs, state)
      actions.append(np.asarray(action))
  assert len(seen) == length
  for t, live in enumerate(seen):
    want = vttb.training_batch(data, np.array([t]), history, stride, 0.5, 2e-3, norm)
    np.testing.assert_array_equal(live["step_is_pad"], np.asarray(want["step_is_pad"]))
    valid = ~np.asarray(want["step_is_pad"])[0]
    for key in ("depth", "tactile", "proprio"):
      np.testing.assert_allclose(live[key][0][valid], np.asarray(want[key])[0][valid],
                                 rtol=1e-6, atol=1e-7)
    y = np.tanh(np.sum(live["proprio"][0, -1, :6]))
    expected = np.clip((y * np.asarray(norm.action_scale) + np.asarray(norm.action_center))
                       / stride, -1, 1)
    np.testing.assert_allclose(actions[t], expected, rtol=1e-5, atol=1e-6)
  assert np.asarray(seen[0]["step_is_pad"])[0].tolist() == [True, True, False]
  assert np.asarray(seen[4]["step_is_pad"])[0].tolist() == [False, False, False]


def test_summarise_counts_outcomes_and_live_in_contact_force():
  outcome = np.array([0, 0, 1, 2, 0])
  force = np.array([[1.0, 2.0, 3.0], [4.0, 4.0, 4.0], [0.0, 9.0, 0.0], [0.0, 0.0, 0.0],
                    [5.0, 5.0, 99.0]])
  live = np.array([[1, 1, 1], [1, 1, 1], [1, 1, 0], [1, 1, 1], [1, 1, 0]], bool)
  contact = force > 0
  out = {"outcome": outcome, "contact_force": force, "live": live, "contact": contact,
         "pose": np.array([0, 0, 1, 1, 1]), "blowup": np.zeros(5, bool)}
  s = vttb.summarise(out, ("supine", "flexed"))
  assert s["completed"]["count"] == 3 and s["partial"]["count"] == 1
  assert s["failed"]["count"] == 1 and s["episodes"] == 5
  # live, in-contact steps: 1 2 3 4 4 4 9 5 5 (the 99 N step came after the episode ended)
  want = np.array([1, 2, 3, 4, 4, 4, 9, 5, 5], float)
  assert s["force_mean"] == pytest.approx(want.mean())
  assert s["force_max"] == 9.0
  assert s["force_p99"] == pytest.approx(np.percentile(want, 99))
  np.testing.assert_allclose(s["force_trace"]["mean"], [2.0, 4.0, 7.0 / 3.0])
  assert s["by_pose"]["supine"]["completed"]["count"] == 2
  assert s["by_pose"]["flexed"]["failed"]["count"] == 1
