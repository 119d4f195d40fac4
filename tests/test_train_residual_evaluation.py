"""train.residual_evaluation: each variant on the prior of its modality, and rows in the
report's order."""

import numpy as np
import pytest

from configs import residual as residual_config
from train import residual_evaluation


class SceneStub:
  """A base env's scene-sharing interface, for stubbed scenes: every one shares programs."""
  def shares_programs_with(self, other):
    return True

  def scene_inputs(self, reference=None):
    return None


def test_evaluation_runs_each_prior_variant_on_the_prior_of_its_modality(tmp_path,
                                                                        monkeypatch):
  """prior_A is the audio prior alone (alpha 0 on the A env), prior the tactile one."""
  cfg = residual_config.get_config()
  cfg.evaluation.episodes = cfg.evaluation.batch = 4
  cfg.evaluation.seen, cfg.evaluation.unseen = ({"scene.peg_size": 0.02},), ()
  cfg.video.episodes = 0
  priors = {"T": "tactile prior", "A": "audio prior"}

  class Scene(SceneStub):
    def randomization_values(self):
      return {}
  monkeypatch.setattr(residual_evaluation.envs, "make", lambda *a, **k: Scene())
  monkeypatch.setattr(residual_evaluation.task, "env_for_variant",
                      lambda base, task_cfg, variant, prior: prior)
  monkeypatch.setattr(residual_evaluation.ppo, "init_params",
                      lambda ppo, env, seed: (None, "fresh"))
  calls = []

  def make_evaluator(env, net, episode_length, ctrl_dt, record, scene_env):
    def evaluate(params, args, keys, scene):
      alpha, gain, scale, randomization = args
      calls.append((env, float(alpha), float(gain), params))
      n = len(keys)
      # the tactile prior inserts every episode, the audio prior none
      return {"success": np.full(n, env == "tactile prior"), "time_to_insert": np.ones(n),
              "peak_force": np.ones(n), "safety_stop": np.zeros(n, bool),
              "blowup": np.zeros(n, bool)}
    return evaluate
  monkeypatch.setattr(residual_evaluation, "make_evaluator", make_evaluator)
  out = residual_evaluation.evaluate_all(cfg, ["prior", "prior_A"], priors, str(tmp_path),
                                         progress=False)
  assert [(r["variant"], r["successes"]) for r in out["results"]] == [("prior", 4),
                                                                      ("prior_A", 0)]
  assert calls == [("tactile prior", 0.0, 1.0, "fresh"), ("audio prior", 0.0, 1.0, "fresh")]


def test_results_are_reported_by_condition_then_in_the_variant_list_order():
  conditions = [("seen", {"scene.peg_size": 0.015}), ("seen", {"scene.peg_size": 0.02}),
                ("unseen", {"scene.peg_size": 0.015, "randomization.hole_tilt_max": 0.05})]
  names = [residual_evaluation.condition_name(c) for _, c in conditions]
  variants = ["prior", "residual_task", "residual_hybrid_A"]   # not alphabetical
  # the order evaluate_all produces them in: scene group (15 mm ones first), then modality
  evaluated = [("residual_task", 0), ("prior", 0), ("residual_task", 2), ("prior", 2),
               ("residual_hybrid_A", 0), ("residual_hybrid_A", 2),
               ("residual_task", 1), ("prior", 1), ("residual_hybrid_A", 1)]
  rows = [{"variant": v, "split": conditions[i][0], "condition": names[i]} for v, i in evaluated]
  ordered = residual_evaluation.in_report_order(rows, conditions, variants)
  assert [(r["variant"], r["condition"]) for r in ordered] == [
      (v, names[i]) for i in range(3) for v in variants]


def test_conditions_and_the_training_distribution_are_named_by_their_ranges():
  deg = np.deg2rad
  cpu, gpu = residual_config.get_config(), residual_config.get_config("gpu")
  names = [residual_evaluation.condition_name(dict(c)) for c in gpu.evaluation.unseen]
  assert names == ["peg 25 mm", "peg 10 mm", "peg 15 mm, tilt 3 deg",
                   "peg 15 mm, misalign 10 deg"]
  assert residual_evaluation.condition_name(
      {"randomization.grasp_misalignment_max": deg(10.0)}) == "peg 20 mm, misalign up to 10 deg"
  assert residual_evaluation.condition_name(
      {"randomization.hole_tilt_min": deg(1.0), "randomization.hole_tilt_max": deg(3.0)}
  ) == "peg 20 mm, tilt 1-3 deg"
  assert residual_evaluation.training_distribution(
      residual_evaluation.training_env_overrides(gpu)) == (
      "peg 20 mm, hole offset 3-10 mm in any direction, hole tilt 0-1.5 deg about any "
      "horizontal axis, grasp misalignment 0-5 deg of either sign, soft wrist off")
  assert "hole tilt 0 deg" in residual_evaluation.training_distribution(
      residual_evaluation.training_env_overrides(cpu))
  # training overrides reach the training env only, never an evaluation condition's
  assert "randomization.hole_tilt_max" not in residual_evaluation.env_overrides(gpu, {})
  # env.soft_wrist reaches the training env and every evaluation condition's
  gpu.env.soft_wrist = True
  assert residual_evaluation.training_distribution(
      residual_evaluation.training_env_overrides(gpu)).endswith("soft wrist on")
  assert residual_evaluation.env_overrides(gpu, dict(gpu.evaluation.unseen[0]))[
      "scene.soft_wrist"] is True


def test_an_unseen_condition_inside_the_training_distribution_is_refused():
  cpu, gpu = residual_config.get_config(), residual_config.get_config("gpu")
  residual_evaluation.check_unseen_outside_training(cpu)
  residual_evaluation.check_unseen_outside_training(gpu)
  cpu.env.train_randomization.hole_tilt_max = np.deg2rad(3.0)   # contains the exact 3 deg
  with pytest.raises(ValueError, match=r"'peg 20 mm, tilt 3 deg' lies inside the training"):
    residual_evaluation.check_unseen_outside_training(cpu)
  cpu.env.train_randomization.hole_tilt_max = np.deg2rad(2.9)
  residual_evaluation.check_unseen_outside_training(cpu)
  gpu.evaluation.unseen = ({"scene.peg_size": 0.02,
                            "randomization.grasp_misalignment_max": np.deg2rad(4.0)},)
  with pytest.raises(ValueError, match="misalign up to 4 deg"):
    residual_evaluation.check_unseen_outside_training(gpu)


def test_evaluators_compiled_ahead_give_the_same_rows_without_compiling(tmp_path, monkeypatch):
  """compile_scene_evaluators (what a thread runs beside PPO) leaves evaluate_all nothing to
  compile, and its rows equal those of the evaluators compiled on first call."""
  import jax
  import jax.numpy as jnp
  cfg = residual_config.get_config()
  cfg.evaluation.episodes, cfg.evaluation.batch = 6, 4   # a padded last batch
  cfg.evaluation.seen = ({"scene.peg_size": 0.02},)
  cfg.evaluation.unseen = ({"scene.peg_size": 0.02, "randomization.hole_tilt_max": 0.05},)
  cfg.video.episodes = 0

  class Scene(SceneStub):
    def randomization_values(self):
      return {"tilt": 0.0}
  monkeypatch.setattr(residual_evaluation.envs, "make", lambda *a, **k: Scene())
  monkeypatch.setattr(residual_evaluation.task, "env_for_variant", lambda *a, **k: "env")
  monkeypatch.setattr(residual_evaluation.ppo, "init_params",
                      lambda ppo, env, seed: (None, {"w": jnp.ones(2)}))
  jitted = []

  def make_evaluator(env, net, episode_length, ctrl_dt, record, scene_env):
    def evaluate(params, args, keys, scene):
      alpha, gain, scale, randomization = args
      draw = jax.vmap(lambda k: jax.random.uniform(k))(keys)     # [E] per-episode
      success = draw < 0.5 + 0.1 * gain + randomization["tilt"] + params["w"][0] - 1.0
      return {"success": success, "time_to_insert": draw, "peak_force": draw + alpha,
              "safety_stop": draw > 0.9, "blowup": draw > 2.0}
    jitted.append(jax.jit(evaluate))
    return jitted[-1]
  monkeypatch.setattr(residual_evaluation, "make_evaluator", make_evaluator)
  plain = residual_evaluation.evaluate_all(cfg, ["prior"], {"T": None}, str(tmp_path),
                                           progress=False)
  assert [f._cache_size() for f in jitted] == [1]   # one scene group: both conditions
  jitted.clear()
  scenes = residual_evaluation.scene_evaluators(cfg, ["prior"], {"T": None})
  assert residual_evaluation.compile_scene_evaluators(cfg, scenes) > 0
  ahead = residual_evaluation.evaluate_all(cfg, ["prior"], {"T": None}, str(tmp_path),
                                           progress=False, scenes=scenes)
  assert [f._cache_size() for f in jitted] == [0]
  assert ahead == plain
  assert [r["episodes"] for r in ahead["results"]] == [6, 6]


def test_the_evaluator_takes_per_episode_runtime_values_over_the_shared_ones():
  """`keys` as {"key", "randomization"} (train.tameso's directions in one batch): each
  episode resets with its own value, others keep the shared ones; plain keys use the
  shared values alone."""
  import types

  import jax
  import jax.numpy as jnp
  from brax.envs.base import State

  class Env:   # succeeds on its first step iff its episode's direction is past 1 rad
    def reset_with(self, key, alpha, gain, randomization):
      zero = jnp.zeros(())
      return State(pipeline_state=None, obs=jnp.zeros(2), reward=zero, done=zero,
                   metrics={"success": zero, "force": zero, "safety_stop": zero,
                            "blowup": zero},
                   info={"step_count": jnp.zeros((), jnp.int32),
                         "direction": randomization["hole_offset_direction"],
                         "tilt": randomization["hole_tilt_max"]})

    def step(self, state, action):
      hit = (state.info["direction"] > 1.0).astype(jnp.float32)
      return state.replace(metrics={**state.metrics, "success": hit,
                                    "force": state.info["tilt"] + 0 * action[0]},
                           done=hit, info={**state.info,
                                           "step_count": state.info["step_count"] + 1})

  net = types.SimpleNamespace(
      parametric_action_distribution=types.SimpleNamespace(mode=lambda logits: logits),
      policy_network=types.SimpleNamespace(apply=lambda a, b, obs: jnp.zeros((1, 6))))
  run = residual_evaluation.make_evaluator(Env(), net, episode_length=3, ctrl_dt=0.1)
  shared = {"hole_offset_direction": np.float32(0.0), "hole_tilt_max": np.float32(0.5)}
  args = (np.float32(0.0), np.float32(1.0), np.float32(0.0), shared)
  keys = jax.random.split(jax.random.PRNGKey(0), 4)
  direction = np.array([0.0, np.pi, 0.0, np.pi / 2], np.float32)
  out = run((0, 0), args, {"key": keys, "randomization": {"hole_offset_direction": direction}})
  np.testing.assert_array_equal(out["success"], [False, True, False, True])
  np.testing.assert_allclose(out["peak_force"], 0.5)   # the shared tilt, kept
  np.testing.assert_array_equal(run((0, 0), args, keys)["success"], [False] * 4)


def test_peg_sizes_share_one_evaluator_per_modality_which_records_for_the_video(monkeypatch):
  """The 20, 25 and 10 mm groups get one evaluator, recording for every scene it serves,
  with each scene's inputs of the first one's structure; the cube peg, sharing with none,
  its own with its scene as constants. Only the first seen group keeps the video."""
  import jax
  cfg = residual_config.get_config()
  cfg.evaluation.seen = ({"scene.peg_size": 0.02},)
  cfg.evaluation.unseen = ({"scene.peg_size": 0.025}, {"scene.peg_size": 0.01},
                           {"scene.peg_size": 0.02, "randomization.hole_tilt_max": 0.05},
                           {"scene.peg_shape": "cube"})
  cfg.video.episodes = 2
  monkeypatch.setattr(residual_evaluation.task, "env_for_variant", lambda base, *a: base)
  monkeypatch.setattr(residual_evaluation.ppo, "init_params",
                      lambda ppo, env, seed: ("net", "fresh"))
  made = []

  def make_evaluator(env, net, episode_length, ctrl_dt, record, scene_env):
    made.append((record, scene_env))
    return f"evaluator {len(made)}"
  monkeypatch.setattr(residual_evaluation, "make_evaluator", make_evaluator)
  scenes = residual_evaluation.scene_evaluators(cfg, ["prior", "residual_task"], {"T": None})
  assert [len(s.runs) for s in scenes] == [2, 1, 1, 1]   # 20 mm (seen, tilt), 25, 10, cube
  assert [s.evaluator for s in scenes] == ["evaluator 1"] * 3 + ["evaluator 2"]
  assert [s.records for s in scenes] == [2] * 4 and [s.record for s in scenes] == [2, 0, 0, 0]
  assert made[0][1] is scenes[0].base and made[1][1] is None and scenes[3].inputs is None
  structure = jax.tree.structure(scenes[0].inputs)
  assert [jax.tree.structure(s.inputs) == structure for s in scenes[:3]] == [True] * 3
  assert [float(s.inputs["hole_inner_radius"]) for s in scenes[:3]] == pytest.approx(
      [0.0105, 0.013, 0.0055])
