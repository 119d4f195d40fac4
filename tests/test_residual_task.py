"""The residual task's pieces against hand-computed and brute-force references, and a
two-iteration brax PPO run that checkpoints and resumes as train.residual documents."""

import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mjx_tactile
from configs import residual as residual_config
from mjx_tactile import embodiment as embodiments
from mjx_tactile.datasets import retarget
from mjx_tactile.envs import residual_task
from models import retrieval_prior
from train import residual
from train import residual_report


def test_a_stop_forfeits_the_standing_still_ot_reward_for_every_step_it_cuts_off():
  from models import optimal_transport
  end = jnp.array([0.0, 0.0, -1.5, 0.2, 0.2])      # a finished demonstration: peg home
  here = jnp.array([0.3, -0.4, 1.0, 0.0, 0.0])     # where the robot stopped
  # standing still against a finished demonstration: every window step costs |here - end|
  standing = optimal_transport.ot_step_reward(jnp.tile(here, (8, 1)), jnp.ones(8, bool),
                                              jnp.tile(end, (8, 1)), 0.05, 30)
  distance = np.sqrt(0.3 ** 2 + 0.4 ** 2 + 2.5 ** 2 + 2 * 0.2 ** 2)
  np.testing.assert_allclose(float(standing), -distance, rtol=1e-5)
  charged = residual_task.stop_charge(jnp.array([-distance, -distance, -1.0]),
                                      jnp.array([True, False, True]), jnp.array([70, 70, 3]))
  np.testing.assert_allclose(charged, [-70 * distance, 0.0, -3.0], rtol=1e-6)
  assert residual_task.default_config().reward.charge_stopped_steps


def test_a_stop_gives_back_the_progress_reward_so_a_stopped_episode_earns_none():
  potentials = jnp.array([-3.0, -2.5, -1.0, -0.8])   # tip approaching the goal
  never = jnp.zeros(3, bool)

  def episode(stopped, blowup, forfeit=True):
    return residual_task.progress_reward(potentials[1:], potentials[:-1], potentials[0],
                                         stopped, blowup, forfeit)
  np.testing.assert_allclose(episode(never, never), [0.5, 1.5, 0.2], rtol=1e-6)
  stop_last = jnp.array([False, False, True])
  # the stop step pays back 0.5 + 1.5 and earns nothing of its own 0.2
  np.testing.assert_allclose(episode(stop_last, never), [0.5, 1.5, -2.0], rtol=1e-6)
  assert float(jnp.sum(episode(stop_last, never))) == 0.0
  np.testing.assert_allclose(episode(stop_last, stop_last), [0.5, 1.5, -2.0], rtol=1e-6)
  np.testing.assert_allclose(episode(stop_last, stop_last, forfeit=False), [0.5, 1.5, 0.0])
  np.testing.assert_allclose(episode(stop_last, never, forfeit=False), [0.5, 1.5, 0.2], rtol=1e-6)
  assert residual_task.default_config().reward.forfeit_progress_on_stop


def test_contact_load_is_the_largest_tared_wrist_or_pad_shear_force():
  tactile = jnp.zeros((2, 9, 3)).at[0, :, 1].set(0.5).at[1, 0, 2].set(-2.0)   # pad shears
  obs = {"ft": jnp.array([3.0, 4.0, 1.0, 0, 0, 0]), "tactile": tactile}
  info = {"ft_rest": jnp.array([0.0, 0.0, 1.0, 0, 0, 0]), "shear_rest": jnp.zeros((2, 2))}
  # wrist |(3, 4, 0)| = 5; pad 0: |(4.5, 0)| = 4.5; pad 1: |(0, -2)| = 2
  np.testing.assert_allclose(residual_task.contact_load(obs, info), 5.0, rtol=1e-6)
  obs["tactile"] = tactile.at[0, :, 1].set(1.0)    # pad 0 now carries 9 N
  np.testing.assert_allclose(residual_task.contact_load(obs, info), 9.0, rtol=1e-6)


def test_prior_is_vinn_over_the_summed_scaled_distances():
  rng = np.random.default_rng(0)
  steps = {"pose": rng.normal(size=(40, 3)), "tactile": rng.normal(size=(40, 2, 9, 3)),
           "ft": rng.normal(size=(40, 6)), "action": rng.uniform(-1, 1, size=(40, 6))}
  prior = retrieval_prior.RetrievalPrior.create(steps, ("pose", "tactile", "ft"), k=5)
  query = {"pose": rng.normal(size=3), "tactile": rng.normal(size=(2, 9, 3)), "ft": rng.normal(size=6)}
  action, nearest = prior.act({k: jnp.asarray(v) for k, v in query.items()}, jax.random.PRNGKey(0))
  # NumPy brute force: per-input max pairwise distance -> scale; summed distances; top 5
  flat = {k: v.reshape(40, -1) for k, v in steps.items()}
  scale = {k: 1 / max(np.linalg.norm(flat[k][i] - flat[k][j]) for i in range(40) for j in range(40))
           for k in ("pose", "tactile", "ft")}
  dist = sum(scale[k] * np.linalg.norm(flat[k] - query[k].reshape(1, -1), axis=1)
             for k in ("pose", "tactile", "ft"))
  top = np.argsort(dist)[:5]
  w = np.exp(-dist[top]) / np.exp(-dist[top]).sum()
  np.testing.assert_allclose(action, w @ steps["action"][top], rtol=1e-4, atol=1e-5)
  np.testing.assert_allclose(nearest, dist[top[0]], rtol=1e-4)


def test_prior_errors_name_the_problem():
  steps = {"pose": np.zeros((4, 3)) + np.arange(4)[:, None], "action": np.zeros((4, 6))}
  with pytest.raises(ValueError, match="audio"):
    retrieval_prior.RetrievalPrior.create(steps, ("pose", "audio"))
  with pytest.raises(ValueError, match="k must be"):
    retrieval_prior.RetrievalPrior.create(steps, ("pose",), k=9)
  with pytest.raises(ValueError, match="modality"):
    retrieval_prior.inputs_for("vision")


def test_robot_rate_actions_are_the_retargeted_pose_deltas():
  demo, robot = embodiments.get("demonstrator"), embodiments.get("robot")
  t = np.arange(61) / 60.0                                 # 1 s at 60 Hz
  pose = np.zeros((61, 7))
  pose[:, 0] = 0.01 * t                                    # 1 cm/s along x
  pose[:, 3] = 1.0
  tactile = np.zeros((61, 9, 4))
  tactile[:, :, 1] = 2.0 + t[:, None]
  arrays = {"observations/ee_pose": pose, "observations/gripper_pose": pose,
            "observations/ft": np.ones((61, 6)),
            "observations/tactile/left": tactile, "observations/tactile/right": tactile}
  attrs = {"fps": 60.0, "hole_pos": [0.002, 0.0, 0.0], "episode_index": 0}
  out = retarget.robot_rate_episode(arrays, attrs, ctrl_dt=0.1, action_scale=0.004,
                                    demonstrator=demo, robot=robot)
  assert out["action"].shape == (11, 6)
  # 1 mm per 0.1 s step, 4 mm per unit action: 0.25 away from the ends, where the
  # zero-phase 2 Hz low-pass bends the ramp; the last step holds still
  np.testing.assert_allclose(out["action"][3:-3, 0], 0.25, atol=0.005)
  np.testing.assert_allclose(out["action"][-1], 0.0)
  # actions integrate to the cleaned, retargeted path
  path = out["hand_rel"][:, 0]
  np.testing.assert_allclose(np.cumsum(out["action"][:-1, 0]) * 0.004, path[1:] - path[0], atol=1e-9)
  offset = np.array([0.001, 0.0, -0.003])                  # the demonstrator's grasp offset
  np.testing.assert_allclose(out["hand_rel"][0], pose[0, :3] + offset - [0.002, 0, 0], atol=5e-4)
  np.testing.assert_allclose(out["hand_rel"][5, 1:], (offset - [0.002, 0, 0])[1:], atol=1e-9)
  np.testing.assert_allclose(out["tactile"][:, 0, 0, 0], np.arange(11) / 10, atol=1e-9)  # tared
  np.testing.assert_allclose(out["ft"], 0.0)


def test_cli_refuses_unknown_keys_listing_the_valid_ones():
  cfg = residual_config.get_config()
  with pytest.raises(SystemExit, match=r"'ppo.num_env'; valid keys under ppo: .*ppo.num_envs"):
    residual.check_override_keys(["--config.ppo.num_env=3"], cfg)
  with pytest.raises(SystemExit, match="unknown config key 'bogus'; valid keys: .*ppo.num_envs"):
    residual.check_override_keys(["--config.bogus=1"], cfg)
  residual.check_override_keys(["--config.ppo.num_envs=8", "--resume"], cfg)
  with pytest.raises(ValueError, match="unknown variant"):
    residual.parse_variant("residual_fancy")


def test_variant_names_parse_to_kind_scheme_and_modality():
  assert residual.parse_variant("prior") == {"kind": "prior", "scheme": "task", "modality": "T"}
  assert residual.parse_variant("prior_TA")["modality"] == "T+A"
  assert residual.parse_variant("residual_expert_A") == {
      "kind": "residual", "scheme": "expert", "modality": "A"}
  for bad in ("prior_T", "prior_B", "prior_A_TA", "ppo_A", "residual_hybrid_X"):
    with pytest.raises(ValueError, match="unknown variant"):
      residual.parse_variant(bad)


def test_missing_dataset_message_gives_the_exact_command(tmp_path):
  cfg = residual_config.get_config()
  cfg.demos.dir = str(tmp_path / "none")
  cfg.demos.generate = False
  with pytest.raises(FileNotFoundError, match=r"python -m mjx_tactile\.demos --env PegInsertion "
                     r"--embodiment demonstrator --episodes 16 --batch 16 --out .*none"):
    residual.ensure_demos(cfg, audio=False, progress=False)


def test_wilson_interval_matches_the_formula():
  lo, hi = residual.wilson_interval(8, 10)
  z = 1.959964
  p, n = 0.8, 10
  c = (p + z * z / (2 * n)) / (1 + z * z / n)
  h = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
  np.testing.assert_allclose([lo, hi], [c - h, c + h])
  assert residual.wilson_interval(0, 10)[0] == pytest.approx(0.0, abs=1e-12)


# -- a real brax PPO run ----------------------------------------------------------------

def _synthetic_demos(rng, d=4, t=6):
  """A small memory: hand positions descending onto the hole, actions pointing down."""
  hand = np.zeros((d, t, 3), np.float32)
  hand[..., 2] = np.linspace(0.03, 0.0, t)[None] + 0.001 * rng.normal(size=(d, t))
  action = np.zeros((d, t, 6), np.float32)
  action[..., 2] = -0.5
  quat = np.zeros((d, t, 4), np.float32)
  quat[..., 0] = 1.0
  return retarget.RobotRateDemos(
      hand_rel=hand, hand_quat=quat, gripper_rel=np.concatenate([hand, quat], -1), tactile=rng.normal(size=(d, t, 2, 9, 3)).astype(np.float32),
      ft=rng.normal(size=(d, t, 6)).astype(np.float32), audio=None, action=action,
      hole_pos=rng.normal(scale=0.005, size=(d, 3)).astype(np.float32),
      length=np.full(d, t), success=np.ones(d, bool))


@pytest.fixture(scope="module")
def ppo_setup(tmp_path_factory):
  cfg = residual_config.get_config()
  cfg.env.ctrl_dt, cfg.env.episode_length, cfg.env.timestep = 0.02, 4, 0.002
  cfg.ppo.update(num_timesteps=80, num_envs=4, batch_size=4, num_minibatches=2, unroll_length=5,
                 num_updates_per_batch=1, num_evals=3, policy_hidden=(8,), value_hidden=(8,))
  cfg.task.reward.ot_window = 3
  cfg.task.history = 3
  base = mjx_tactile.make("PegInsertion", **residual.env_overrides(cfg))
  demos = _synthetic_demos(np.random.default_rng(0))
  prior = retrieval_prior.RetrievalPrior.create(retrieval_prior.memory_steps(demos),
                                                retrieval_prior.inputs_for("T"), k=3)
  variant = residual.parse_variant("residual_hybrid")
  env = residual_task.build(base, residual.task_config(cfg, variant), prior, demos)
  workdir = str(tmp_path_factory.mktemp("residual"))
  summary = residual.train_variant(cfg, "residual_hybrid", variant, env, workdir, resume=False,
                                   progress=False)
  return cfg, env, variant, workdir, summary


def test_two_iteration_ppo_run_writes_checkpoints(ppo_setup):
  cfg, env, _, workdir, summary = ppo_setup
  run_dir = os.path.join(workdir, "variants", "residual_hybrid")
  steps = sorted(int(s) for s in os.listdir(os.path.join(run_dir, "checkpoints")) if s.isdigit())
  assert steps == [40, 80]          # one per iteration after the first, 2 kept
  assert summary["env_steps"] == 80 and summary["resumed_from"] == 0
  with open(os.path.join(run_dir, "metrics.csv")) as f:
    assert f.readline().startswith("env_steps,")
  _, params = residual.load_params(cfg, "residual_hybrid", env, workdir)
  assert all(np.isfinite(np.asarray(x)).all() for x in jax.tree.leaves(params))
  # the residual head starts near zero: the mean output of the initial network is small
  assert float(jnp.max(jnp.abs(params[1]["params"]["Dense_0"]["kernel"]))) < 1.0


def test_resume_restores_the_checkpointed_params_and_trains_the_remaining_steps(ppo_setup):
  cfg, env, variant, workdir, _ = ppo_setup
  run_dir = os.path.join(workdir, "variants", "residual_hybrid")
  checkpoints = residual.PPOCheckpoints(os.path.join(run_dir, "checkpoints"))
  _, template = residual.init_params(cfg, env, residual.network_factory(cfg))
  saved, _ = checkpoints.latest(template)
  # an interrupted run: the final checkpoint and done.json are gone, step 40 remains
  checkpoints.manager.delete(80)
  os.remove(os.path.join(run_dir, "done.json"))
  restored, step = checkpoints.latest(template)
  assert step == 40
  with pytest.raises(SystemExit, match="--resume"):
    residual.train_variant(cfg, "residual_hybrid", variant, env, workdir, resume=False, progress=False)
  summary = residual.train_variant(cfg, "residual_hybrid", variant, env, workdir, resume=True,
                                   progress=False)
  assert summary["resumed_from"] == 40 and summary["env_steps"] == 80
  assert summary["resume_started_from_checkpoint"] is True   # brax started from them, exactly
  final, step = residual.PPOCheckpoints(os.path.join(run_dir, "checkpoints")).latest(template)
  assert step == 80
  # warm start, as documented: training went on from the restored params (they changed)
  changed = [not np.array_equal(a, b) for a, b in zip(jax.tree.leaves(restored[1]),
                                                       jax.tree.leaves(final[1]))]
  assert any(changed)
  del saved
  with open(os.path.join(run_dir, "done.json")) as f:
    assert json.load(f)["resumed_from"] == 40


# -- the masked-trajectory-encoder prior -------------------------------------------------

def test_query_window_from_the_env_history_equals_the_memory_window():
  from models import encoder_prior
  demos = _synthetic_demos(np.random.default_rng(3), d=1, t=6)
  demos = demos.replace(action=np.random.default_rng(4).uniform(-1, 1, (1, 6, 6)).astype(np.float32))
  window, t = 4, 2                                   # a window reaching before the start
  memory = encoder_prior.memory_windows(demos, window, pad=1)
  # the env's history after t steps: frames (obs_j, action that led to obs_j), oldest
  # first, the reset frame repeated before the start with zero actions
  frames = [max(j, 0) for j in range(t - 5, t + 1)]   # history of 6 frames
  hole = np.asarray(demos.hole_pos[0])
  history = {
      "tactile": demos.tactile[0][frames], "ft": demos.ft[0][frames],
      "ee_pose": np.concatenate([demos.hand_rel[0][frames] + hole, demos.hand_quat[0][frames]], -1),
      "gripper_pose": demos.gripper_rel[0][frames] + np.concatenate([hole, np.zeros(4)]),
      "action": np.stack([demos.action[0][j - 1] if j > 0 and j - 1 >= 0 and k >= 5 - t
                          else np.zeros(6) for k, j in enumerate(range(t - 5, t + 1))])}
  info = {"hole_estimate": hole, "tactile_rest": np.zeros((2, 9, 3)), "ft_rest": np.zeros(6)}
  query = encoder_prior.query_window(jax.tree.map(jnp.asarray, history), info, window, pad=1)
  for k in encoder_prior.STREAMS:
    expected = memory[k][t].copy()
    if k == "action":
      expected[-1] = 0.0                             # unknown now; the encoder masks it
    np.testing.assert_allclose(query[k][0], expected, atol=1e-6, err_msg=k)


def test_encoder_checkpoint_of_another_config_is_refused_naming_the_key(tmp_path):
  cfg = residual_config.get_config()
  cfg.workdir = str(tmp_path)
  enc = cfg.prior.encoder_config
  enc.update(epochs=1, batch_size=8, log_every=1, checkpoint_every=1)
  enc.model.update(content_dim=8, spatial_dim=8, layers=1, heads=2, ffn_dim=8, window=3)
  cfg.task.history = 3
  cfg.task.reward.ot_window = 3
  demos = _synthetic_demos(np.random.default_rng(5), d=5, t=6)
  encoder = residual.train_encoder(cfg, demos, ctrl_dt=0.1)
  assert encoder.window == 3
  features = encoder.encode(jax.tree.map(jnp.asarray, __import__("models.encoder_prior",
      fromlist=["x"]).memory_windows(demos, 3, encoder.pad)))
  assert features.shape == (30, 16) and np.isfinite(np.asarray(features)).all()
  cfg.prior.encoder_config.model.layers = 2
  with pytest.raises(ValueError, match=r"model\.layers: checkpoint 1, config 2"):
    residual.train_encoder(cfg, demos, ctrl_dt=0.1)


def test_non_finite_params_are_never_checkpointed_and_the_last_good_one_stays(tmp_path):
  checkpoints = residual.PPOCheckpoints(str(tmp_path / "ckpt"))
  good = {"w": jnp.ones(3)}
  checkpoints.save(10, good)
  with pytest.raises(FloatingPointError, match=r"env step 20.*step 10"):
    checkpoints.save(20, {"w": jnp.array([1.0, jnp.nan, 0.0])})
  restored, step = checkpoints.latest(good)
  assert step == 10
  np.testing.assert_array_equal(restored["w"], good["w"])


def test_a_workdir_of_another_config_is_refused_naming_the_key(tmp_path):
  cfg = residual_config.get_config()
  residual._check_config(cfg, str(tmp_path))
  residual._check_config(cfg, str(tmp_path))                # the same config: fine
  cfg.ppo.num_envs = 64
  with pytest.raises(ValueError, match=r"ppo\.num_envs: workdir 32, config 64"):
    residual._check_config(cfg, str(tmp_path))


def test_report_verdicts_compare_success_and_safety_stops_by_wilson_intervals():
  from train import residual_report

  def row(variant, successes, stops, n=32):
    return {"variant": variant, "split": "seen", "condition": "peg 20 mm", "episodes": n,
            "success_rate": successes / n, "ci95": list(residual.wilson_interval(successes, n)),
            "safety_stops": stops}

  # 4/32 vs 11/32 successes: Wilson [0.050, 0.281] and [0.200, 0.517] overlap;
  # 16/32 vs 0/32 stops: [0.336, 0.664] and [0, 0.107] do not
  prior, residual_row = row("prior", 4, 16), row("residual_hybrid", 11, 0)
  success, stops = residual_report.ordering_sentences([prior, residual_row])
  assert "34.4% vs 12.5%" in success and "intervals overlap" in success and "higher" in success
  assert "0 of 32 episodes vs 16 of 32" in stops
  assert "fewer than the prior alone (95% intervals do not overlap)" in stops
  same = residual_report.ordering_sentences([prior, row("residual_task", 4, 16)])
  assert all("equal to the prior alone" in s for s in same)
  # an audio residual is compared with the audio prior where it was evaluated, else with
  # the T prior, and the sentence names which
  audio = row("residual_hybrid_A", 4, 16)
  against_t = residual_report.ordering_sentences([prior, audio])
  assert all("for prior:" in s and "equal to" in s for s in against_t)
  against_a = residual_report.ordering_sentences([prior, row("prior_A", 0, 30), audio])
  assert "12.5% vs 0.0% for prior_A" in against_a[0]
  assert "16 of 32 episodes vs 30 of 32 for prior_A: fewer" in against_a[1]


def test_evaluation_runs_each_prior_variant_on_the_prior_of_its_modality(tmp_path,
                                                                        monkeypatch):
  """prior_A is the audio prior alone (alpha 0 on the A env), prior the tactile one."""
  cfg = residual_config.get_config()
  cfg.evaluation.episodes = cfg.evaluation.batch = 4
  cfg.evaluation.seen, cfg.evaluation.unseen = ({"scene.peg_size": 0.02},), ()
  cfg.video.episodes = 0
  priors = {"T": "tactile prior", "A": "audio prior"}
  monkeypatch.setattr(residual, "_PRIORS", {m: (p, None, None) for m, p in priors.items()})

  class Scene:
    def randomization_values(self):
      return {}
  monkeypatch.setattr(residual.envs, "make", lambda *a, **k: Scene())
  monkeypatch.setattr(residual.residual_task, "build",
                      lambda base, task, prior, demos, encoder=None: prior)
  monkeypatch.setattr(residual, "init_params", lambda cfg, env, factory: (None, "fresh"))
  monkeypatch.setattr(residual, "network_factory", lambda cfg: None)
  calls = []

  def make_evaluator(env, net, episode_length, ctrl_dt, record):
    def evaluate(params, alpha, gain, scale, randomization, keys):
      calls.append((env, float(alpha), float(gain), params))
      n = len(keys)
      # the tactile prior inserts every episode, the audio prior none
      return {"success": np.full(n, env == "tactile prior"), "time_to_insert": np.ones(n),
              "peak_force": np.ones(n), "safety_stop": np.zeros(n, bool),
              "blowup": np.zeros(n, bool)}
    return evaluate
  monkeypatch.setattr(residual, "make_evaluator", make_evaluator)
  out = residual.evaluate_all(cfg, ["prior", "prior_A"], str(tmp_path), progress=False)
  assert [(r["variant"], r["successes"]) for r in out["results"]] == [("prior", 4),
                                                                      ("prior_A", 0)]
  assert calls == [("tactile prior", 0.0, 1.0, "fresh"), ("audio prior", 0.0, 1.0, "fresh")]


def test_conditions_of_one_scene_share_an_evaluator_group():
  conditions = [("seen", {"scene.peg_size": 0.015}), ("seen", {"scene.peg_size": 0.02}),
                ("unseen", {"scene.peg_size": 0.01}),
                ("unseen", {"scene.peg_size": 0.015, "randomization.hole_tilt_max": 0.05}),
                ("unseen", {"scene.peg_size": 0.015,
                            "randomization.grasp_misalignment_max": 0.17})]
  groups = residual.scene_groups(conditions)
  assert [[c for _, c in g] for g in groups] == [
      [conditions[0][1], conditions[3][1], conditions[4][1]], [conditions[1][1]],
      [conditions[2][1]]]
  assert [s for s, _ in groups[0]] == ["seen", "unseen", "unseen"]


def test_results_are_reported_by_condition_then_in_the_variant_list_order():
  conditions = [("seen", {"scene.peg_size": 0.015}), ("seen", {"scene.peg_size": 0.02}),
                ("unseen", {"scene.peg_size": 0.015, "randomization.hole_tilt_max": 0.05})]
  names = [residual.condition_name(c) for _, c in conditions]
  variants = ["prior", "residual_task", "residual_hybrid_A"]   # not alphabetical
  # the order evaluate_all produces them in: scene group (15 mm ones first), then modality
  evaluated = [("residual_task", 0), ("prior", 0), ("residual_task", 2), ("prior", 2),
               ("residual_hybrid_A", 0), ("residual_hybrid_A", 2),
               ("residual_task", 1), ("prior", 1), ("residual_hybrid_A", 1)]
  rows = [{"variant": v, "split": conditions[i][0], "condition": names[i]} for v, i in evaluated]
  ordered = residual.in_report_order(rows, conditions, variants)
  assert [(r["variant"], r["condition"]) for r in ordered] == [
      (v, names[i]) for i in range(3) for v in variants]


def test_run_clears_jax_caches_after_each_trained_variant(tmp_path, monkeypatch):
  """XLA:CPU maps every executable into the process; seven variants' PPO programs once
  exceeded Linux's 65,530 mappings, so `run` drops compiled programs between variants."""
  cfg = residual_config.get_config()
  cfg.workdir = str(tmp_path)
  cfg.variants = ("prior", "residual_task", "residual_hybrid", "ppo")
  calls = []
  monkeypatch.setattr(residual, "ensure_demos", lambda *a, **k: "cmd")
  monkeypatch.setattr(residual, "build_prior", lambda *a, **k: (None, None, None))
  monkeypatch.setattr(residual, "env_for_variant", lambda *a, **k: None)
  monkeypatch.setattr(residual, "train_variant",
                      lambda cfg, name, *a, **k: calls.append(name) or {"variant": name})
  monkeypatch.setattr(residual.jax, "clear_caches", lambda: calls.append("clear"))
  monkeypatch.setattr(residual, "evaluate_all",
                      lambda *a, **k: calls.append("evaluate") or {"results": [], "video": None})
  monkeypatch.setattr(residual.residual_report, "write", lambda *a, **k: None)
  report = residual.run(cfg, progress=False)
  assert calls == ["residual_task", "clear", "residual_hybrid", "clear", "ppo", "clear",
                   "evaluate"]
  assert [s["variant"] for s in report["training"]] == ["residual_task", "residual_hybrid", "ppo"]


def test_result_line_states_the_counts_interval_and_stops():
  row = {"variant": "prior", "split": "seen", "condition": "peg 20 mm", "episodes": 1000,
         "successes": 212, "success_rate": 0.212, "ci95": list(residual.wilson_interval(212, 1000)),
         "safety_stops": 747, "peak_force_mean": 9.73, "peak_force_max": 14.0}
  assert residual_report.result_line(row) == ("[residual] prior on seen peg 20 mm: 212/1000 = 21.2% "
                                       "[18.8, 23.8], 747 safety stops, peak force 9.7 / 14.0 N")
