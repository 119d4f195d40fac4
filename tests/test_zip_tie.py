"""ZipTieInsertion: bad config, the expert that feels the teeth against a blind one, images
and pads in one step, blow-up recovery. Two compiled programs: the expert run, env.step."""

import chex
import jax
import numpy as np
import pytest

import mjx_tactile
from mjx_tactile.experts import bimanual as expert

TINY = {"cameras.width": 8, "cameras.height": 6, "episode_length": 150}
STEPS = 150
# episodes 0-3 feel the face, 4-7 guess it; the seed is one whose draws include both faces
# for both kinds of expert
SEED, BLIND = 0, np.array([False] * 4 + [True] * 4)


@pytest.fixture(scope="module")
def env():
  return mjx_tactile.make("ZipTieInsertion", **TINY)


@pytest.fixture(scope="module")
def demo(env):
  run = expert.make_run(env, expert.default_config(), STEPS, "ZipTieInsertion")
  return jax.device_get(run(expert.episode_keys(SEED, 0, len(BLIND)), BLIND))


@pytest.mark.parametrize("overrides,match", [
    ({"randomization.teeth_flip_probability": 2.0}, "teeth_flip_probability must be in"),
    ({"cameras.names": "top,side"}, "cameras.names must be distinct names of"),
    ({"cameras.width": 0}, r"cameras.width must be an integer number of pixels"),
    ({"insert_depth": 0.05}, "insert_depth must be <="),
    ({"scene.rib_height": 0.0004}, "must exceed twice slot_clearance"),
    ({"ctrl_dt": 0.021}, "multiple of scene.rig.timestep"),
    ({"nope": 1}, "unknown config key 'nope'"),
])
def test_bad_config_names_the_field(overrides, match):
  with pytest.raises(ValueError, match=match):
    mjx_tactile.make("ZipTieInsertion", **overrides)


def test_observation_and_action_layout(env):
  assert "ZipTieInsertion" in mjx_tactile.registered()
  sizes = env.observation_size
  assert sizes["tactile"] == (4, 768, 3) and sizes["ft"] == (2, 6) and sizes["qpos"] == (14,)
  assert sizes["images"] == {"top": (6, 8), "left_wrist": (6, 8), "right_wrist": (6, 8)}
  assert env.action_size == 14


@pytest.mark.slow
def test_images_and_pads_in_one_batched_step(env, demo):
  T, B = STEPS, len(BLIND)
  chex.assert_shape(demo.obs["tactile"], (T, B, 4, 768, 3))
  for name in env.camera_names:
    chex.assert_shape(demo.obs["images"][name], (T, B, 6, 8))
  chex.assert_tree_all_finite(demo.obs)
  top = demo.obs["images"]["top"]
  assert 0 < top.min() < top.max() <= env.config.cameras.max_depth


@pytest.mark.slow
def test_expert_feels_the_teeth_and_succeeds(demo):
  flipped, face, sub = demo.flipped, demo.face, demo.subtasks
  felt = ~BLIND
  assert set(flipped[felt]) == {False, True}, "the seed must draw both faces"
  # face +1: the teeth under finger a (+y), i.e. not turned over
  np.testing.assert_array_equal(face[felt] > 0, ~flipped[felt])
  assert sub[felt].all(), f"tactile expert subtasks {sub[felt]}"


@pytest.mark.slow
def test_blind_expert_aligns_only_when_its_guess_is_right(demo):
  blind = BLIND
  right = (demo.face > 0) == ~demo.flipped
  assert set(right[blind]) == {False, True}, "the seed must give right and wrong guesses"
  assert demo.subtasks[blind, 0].all()                          # it still grasps
  np.testing.assert_array_equal(demo.subtasks[blind, 1], right[blind])
  # the pawl: a wrong guess never goes in
  assert not demo.subtasks[blind & ~right, 2].any()


# The blow-up recovery is BimanualEnv.step's, shared with VelcroFastening: tests/test_velcro.py
# checks it once (a jitted step of either scene costs ~2 min to compile on 2 cores).


@pytest.mark.slow
def test_recorded_episodes_validate_export_and_load_as_act_chunks(env, demo, tmp_path):
  """The expert's episodes as mjx_tactile.demos records them (datasets/sources.py): every
  pad and camera, the env's declared shapes, a manifest; --validate, the LeRobot export
  and train.act's loader accept them."""
  from mjx_tactile import demos
  from mjx_tactile.datasets import chunks, lerobot, manifest, sources
  from mjx_tactile.datasets import episodes as ep
  source = sources.get("ZipTieInsertion")
  out = str(tmp_path / "zip")
  config = {"env": env.config.to_dict(), "expert": expert.default_config().to_dict()}
  for episode, attrs in source.record(demo, env, None, 0, SEED, config):
    ep.write_episode(f"{out}/episode_{attrs['episode_index']:05d}.hdf5", episode, attrs)
  ep.write_index(out, {})
  shapes = demos.declared_shapes(env, source)
  assert shapes["observations/images/top"] == [6, 8, 1] and shapes["observations/ft"] == [2, 6]
  manifest.write_manifest(out, None, shapes, ep.REQUIRED_ATTRS + source.attrs)
  assert manifest.validate_dataset(out) == []
  info = lerobot.export(out, str(tmp_path / "lerobot"), video=False)
  assert info["total_frames"] == int(demo.length.sum())
  data = chunks.load(out, ("top", "left_wrist", "right_wrist"), "ZipTieInsertion")
  assert data.num_episodes == len(BLIND) and data.images["top"].shape[1:] == (6, 8, 1)
  np.testing.assert_array_equal(data.action[:demo.length[0]], demo.action[:demo.length[0], 0])
