"""train.eval_retrieval (with train.retrieval_evaluation and train.retrieval_report) and
models.retrieval_eval: metrics against NumPy, the closed-loop
VINN rollout against a plain Python loop, the ordering sentences, the errors a user meets
and one tiny end-to-end run."""

import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from configs import eval_retrieval as config_file
from mjx_tactile.datasets import episodes as ep
from mjx_tactile.datasets import manifest
from mjx_tactile.eval_noise import EvalNoise, add_eval_noise
from models import retrieval
from models import retrieval_eval as rev
from train import eval_retrieval as job
from train import retrieval_evaluation as evaluation
from train import retrieval_report as report

pytestmark = pytest.mark.slow   # trains encoders and BYOL for the offline tables

SCALE = {"position": 0.002, "rotation": 0.02}


# -- metrics ----------------------------------------------------------------------------

def test_action_errors_and_summary_match_numpy():
  rng = np.random.default_rng(0)
  pred, truth = rng.uniform(-1, 1, (50, 6)), rng.uniform(-1, 1, (50, 6))
  pos, rot = rev.action_errors(jnp.asarray(pred), jnp.asarray(truth), 0.002, 0.02)
  diff = pred - truth
  want_pos = np.array([np.sqrt(sum(d[i] ** 2 for i in range(3))) for d in diff]) * 2.0
  want_rot = (np.array([np.sqrt(sum(d[i] ** 2 for i in range(3, 6))) for d in diff])
              * 0.02 * 180 / np.pi)
  np.testing.assert_allclose(pos, want_pos, rtol=1e-5)
  np.testing.assert_allclose(rot, want_rot, rtol=1e-5)
  # units: one action unit along x is 2 mm; along rx, 0.02 rad
  one = np.zeros((2, 6))
  one[0, 0] = 1.0
  one[1, 3] = 1.0
  pos, rot = rev.action_errors(jnp.asarray(one), jnp.zeros((2, 6)), 0.002, 0.02)
  np.testing.assert_allclose(pos, [2.0, 0.0], atol=1e-6)
  np.testing.assert_allclose(rot, [0.0, 1.1459156], rtol=1e-6)
  errors = rng.exponential(size=101)
  summary = rev.error_summary(jnp.asarray(errors))
  np.testing.assert_allclose(summary["rmse"], np.sqrt(np.mean(errors ** 2)), rtol=1e-5)
  np.testing.assert_allclose(summary["std"], np.std(errors), rtol=1e-5)
  np.testing.assert_allclose(summary["p50"], np.sort(errors)[50], rtol=1e-5)
  np.testing.assert_allclose(summary["p95"], np.percentile(errors, 95), rtol=1e-5)


def test_nearest_action_is_brute_force_nearest():
  rng = np.random.default_rng(1)
  keys, queries, actions = (rng.normal(size=(40, 5)), rng.normal(size=(7, 5)),
                            rng.normal(size=(40, 6)))
  got = rev.nearest_action(jnp.asarray(queries), jnp.asarray(keys), jnp.asarray(actions))
  best = [int(np.argmin([np.sum((q - k) ** 2) for k in keys])) for q in queries]
  np.testing.assert_allclose(got, actions[best], rtol=1e-6)


def _arrays(t, seed, taxels=9):
  rng = np.random.default_rng(seed)
  return {"observations/tactile/left": rng.normal(size=(t, taxels, 4)),
          "action": rng.uniform(-1, 1, (t, 6)), "observations/ft": rng.normal(size=(t, 6)),
          "observations/ee_pose": rng.normal(size=(t, 7)),
          "observations/gripper_pose": rng.normal(size=(t, 7))}


def test_every_step_windows_cover_every_step_with_padded_histories():
  episodes = [_arrays(6, 0), _arrays(4, 1)]
  w = rev.every_step_windows(episodes, 3, "left")
  assert w["taxels"].shape == (10, 3, 9, 3) and w["arm"].shape == (10, 3, 7)
  np.testing.assert_array_equal(w["episode"], [0] * 6 + [1] * 4)
  np.testing.assert_array_equal(w["step"], list(range(6)) + list(range(4)))
  a = episodes[0]
  np.testing.assert_allclose(w["target"][:6], a["action"], rtol=1e-6)
  # a full window is the raw slice
  np.testing.assert_allclose(w["ft"][4], a["observations/ft"][2:5], rtol=1e-6)
  np.testing.assert_allclose(w["taxels"][4], a["observations/tactile/left"][2:5, :, 1:], rtol=1e-6)
  # before step 0: step 0's observations, zero actions
  np.testing.assert_allclose(w["arm"][0], np.repeat(a["observations/ee_pose"][:1], 3, 0), rtol=1e-6)
  np.testing.assert_array_equal(w["action"][1][:1], 0.0)
  np.testing.assert_allclose(w["action"][1][1:], a["action"][:2], rtol=1e-6)


def test_reference_predictions_are_the_database_mean_and_the_previous_action():
  episodes = [_arrays(6, 0), _arrays(4, 1)]
  w = rev.every_step_windows(episodes, 2, "left")
  database = np.array([[1.0, 0, 0, 0, 0, 0], [3.0, 2.0, 0, 0, 0, -4.0]])
  refs = rev.reference_predictions(database, w)
  np.testing.assert_array_equal(refs["mean_action"],
                                np.tile([[2.0, 1.0, 0, 0, 0, -2.0]], (10, 1)))
  # each episode's first step has no previous action (its history holds zeros)
  for a, start in ((episodes[0], 0), (episodes[1], 6)):
    np.testing.assert_array_equal(refs["previous_action"][start], 0.0)
    np.testing.assert_allclose(refs["previous_action"][start + 1:start + len(a["action"])],
                               a["action"][:-1], rtol=1e-6)
  with pytest.raises(ValueError, match="H = 1"):
    rev.reference_predictions(database, rev.every_step_windows(episodes, 1, "left"))


def test_naive_features_leave_out_only_the_current_action():
  from models.masked_trajectory_encoder import TrajectoryWindow
  rng = np.random.default_rng(2)
  batch = TrajectoryWindow(taxels=rng.normal(size=(4, 3, 9, 3)), action=rng.normal(size=(4, 3, 6)),
                           ft=rng.normal(size=(4, 3, 6)), arm=rng.normal(size=(4, 3, 7)),
                           gripper=rng.normal(size=(4, 3, 7)))
  f = rev.naive_features(batch)
  assert f.shape == (4, 3 * (27 + 6 + 7 + 7) + 2 * 6)
  changed = batch.replace(action=batch.action.copy())
  changed.action[:, -1] += 5.0
  np.testing.assert_array_equal(rev.naive_features(changed), f)
  changed.action[:, 0] += 5.0
  assert not np.allclose(rev.naive_features(changed), f)


def test_offset_pose_composes_euler_xyz_like_scipy():
  pose = np.concatenate([[0.1, 0.2, 0.3],
                         Rotation.from_euler("XYZ", [0.3, -0.2, 0.1]).as_quat(scalar_first=True)])
  offset = np.array([0.01, -0.02, 0.03, 0.05, 0.1, -0.07])
  got = np.asarray(rev.offset_pose(jnp.asarray(pose, jnp.float32),
                                   jnp.asarray(offset, jnp.float32)))
  want = (Rotation.from_euler("XYZ", offset[3:]) * Rotation.from_quat(pose[3:], scalar_first=True))
  np.testing.assert_allclose(got[:3], pose[:3] + offset[:3], rtol=1e-6)
  np.testing.assert_allclose(got[3:], want.as_quat(scalar_first=True), atol=1e-6)


# -- closed-loop rollout ----------------------------------------------------------------

@pytest.fixture(scope="module")
def tiny_vinn():
  rng = np.random.default_rng(3)
  m, t, b = 12, 5, 2
  db = rev.VinnDatabase(tactile=jnp.asarray(rng.normal(size=(m, 3)), jnp.float32),
                        audio=jnp.asarray(rng.normal(size=(m, 2)), jnp.float32),
                        pose=jnp.asarray(rng.normal(scale=0.02, size=(m, 7)), jnp.float32),
                        action=jnp.asarray(rng.uniform(-1, 1, (m, 6)), jnp.float32))
  f = lambda *s: jnp.asarray(rng.normal(size=s), jnp.float32)
  quat = rng.normal(size=(b, t, 4))
  pose = np.concatenate([rng.normal(scale=0.02, size=(b, t, 3)),
                         quat / np.linalg.norm(quat, axis=-1, keepdims=True)], -1)
  seqs = rev.TestSequence(tactile=f(b, t, 3), audio=f(b, t, 2), noisy_tactile=f(b, t, 3),
                          noisy_audio=f(b, t, 2), pose=jnp.asarray(pose, jnp.float32),
                          action=jnp.asarray(rng.uniform(-1, 1, (b, t, 6)), jnp.float32),
                          valid=jnp.asarray([[True] * t, [True] * 3 + [False] * 2]))
  modes = rev.RolloutMode(closed_loop=jnp.array([False, True, True, True]),
                          noisy=jnp.array([False, False, True, True]),
                          scales=jnp.array([[1.0, 0.5, 2.0], [1.0, 0.5, 2.0], [1.0, 0.5, 2.0],
                                            [0.0, 0.0, 2.0]]))
  scale = jnp.asarray([0.002] * 3 + [0.02] * 3)
  noise = EvalNoise(position=0.01)
  rng_key = jax.random.PRNGKey(5)
  actions = jax.jit(lambda d, s, md: rev.rollouts(d, s, md, scale, rng_key, 3,
                                                  evaluation.pose_noise(noise)))(db, seqs, modes)
  return db, seqs, modes, scale, noise, rng_key, np.asarray(actions)


def _reference_rollout(db, seq, closed_loop, noisy, scales, scale, noise, key, k):
  """The appendix-H procedure as a plain Python loop with brute-force distances."""
  db = {n: np.asarray(getattr(db, n), np.float64) for n in ("tactile", "audio", "pose", "action")}
  offset, out = np.zeros(6), []
  for t in range(seq.action.shape[0]):
    pose = np.asarray(seq.pose[t], np.float64)
    if closed_loop:
      d = offset * np.asarray(scale)
      q = Rotation.from_euler("XYZ", d[3:]) * Rotation.from_quat(pose[3:], scalar_first=True)
      pose = np.concatenate([pose[:3] + d[:3], q.as_quat(scalar_first=True)])
    if noisy:
      pose = np.asarray(add_eval_noise({"ee_pose": jnp.asarray(pose, jnp.float32)},
                                       jax.random.fold_in(key, t), noise,
                                       pose_keys=("ee_pose",))["ee_pose"])
    tac = np.asarray(seq.noisy_tactile[t] if noisy else seq.tactile[t])
    aud = np.asarray(seq.noisy_audio[t] if noisy else seq.audio[t])
    dist = np.array([scales[0] * np.linalg.norm(tac - db["tactile"][i])
                     + scales[1] * np.linalg.norm(aud - db["audio"][i])
                     + scales[2] * np.linalg.norm(pose - db["pose"][i])
                     for i in range(len(db["action"]))])
    near = np.argsort(dist)[:k]
    w = np.exp(-dist[near]) / np.sum(np.exp(-dist[near]))
    action = w @ db["action"][near]
    if bool(seq.valid[t]):
      offset = offset + action - np.asarray(seq.action[t])
    out.append(action)
  return np.stack(out)


def test_rollout_matches_a_python_loop(tiny_vinn):
  db, seqs, modes, scale, noise, key, actions = tiny_vinn
  assert actions.shape == (4, 2, 5, 6)
  for v in range(4):
    for b in range(2):
      seq = jax.tree.map(lambda x: x[b], seqs)
      want = _reference_rollout(db, seq, bool(modes.closed_loop[v]), bool(modes.noisy[v]),
                                np.asarray(modes.scales[v]), scale, noise,
                                jax.random.fold_in(key, b), 3)
      np.testing.assert_allclose(actions[v, b], want, atol=2e-5, err_msg=f"mode {v}, sequence {b}")
  # closing the loop changes the queries, hence the actions
  assert not np.allclose(actions[0], actions[1])


def test_desired_states_equal_knn_on_recorded_observations(tiny_vinn):
  db, seqs, modes, _, _, _, actions = tiny_vinn
  for b in range(2):
    d, i = retrieval.knn_aggregate([seqs.tactile[b], seqs.audio[b], seqs.pose[b]],
                                   [db.tactile, db.audio, db.pose], modes.scales[0], 3)
    np.testing.assert_allclose(actions[0, b], retrieval.vinn_action(d, i, db.action), atol=1e-6)


def test_sequence_mse_normalises_translation_and_rotation_separately():
  rng = np.random.default_rng(4)
  db_actions = np.concatenate([rng.normal(scale=3.0, size=(30, 3)),
                               rng.normal(scale=0.1, size=(30, 3))], 1)
  norm = np.asarray(rev.action_normaliser(jnp.asarray(db_actions)))
  np.testing.assert_allclose(norm[:3], np.sqrt(np.mean(np.sum(db_actions[:, :3] ** 2, 1))),
                             rtol=1e-5)
  np.testing.assert_allclose(norm[3:], np.sqrt(np.mean(np.sum(db_actions[:, 3:] ** 2, 1))),
                             rtol=1e-5)
  np.testing.assert_array_equal(rev.action_normaliser(jnp.zeros((4, 6)).at[:, 0].set(1.0))[3:], 1.0)
  pred, truth = rng.normal(size=(2, 4, 6)), rng.normal(size=(2, 4, 6))
  valid = np.array([[1, 1, 1, 1], [1, 1, 0, 0]], bool)
  got = rev.sequence_mse(jnp.asarray(pred), jnp.asarray(truth), jnp.asarray(valid),
                         jnp.asarray(norm))
  want = [np.mean([np.sum(((pred[b, t] - truth[b, t]) / norm) ** 2)
                   for t in range(4) if valid[b, t]])
          for b in range(2)]
  np.testing.assert_allclose(got, want, rtol=1e-5)


# -- report logic -----------------------------------------------------------------------

def test_ordering_verdict_compares_pairs():
  seed = {"naive": 8.0, "no_masking": 6.5, "full": 6.0}
  holds = report.ordering_verdict("m", seed, {"naive": 3.0, "no_masking": 2.0, "full": 1.0})
  assert "ordering holds in simulation (3 of 3 pairs" in holds
  assert "Ours (full) (1) < Ours (w/o masking) (2) < Naive state-action concatenation (3)" in holds
  broken = report.ordering_verdict("m", seed, {"naive": 1.0, "no_masking": 2.0, "full": 3.0})
  assert "does not hold in simulation (0 of 3 pairs" in broken
  partial = report.ordering_verdict("m", seed, {"naive": 3.0, "no_masking": 1.0, "full": 2.0})
  assert "does not hold in simulation (2 of 3 pairs" in partial
  tied = report.ordering_verdict("m", seed, {"naive": 3.0, "no_masking": 1.0, "full": 1.0})
  assert "holds except for ties in simulation (2 of 3 pairs in the seed's order, 1 tied)" in tied
  flat = report.ordering_verdict("m", seed, {"naive": 0.0, "no_masking": 0.0, "full": 0.0})
  assert "every variant ties" in flat and "cannot be tested" in flat
  assert "fewer than two" in report.ordering_verdict("m", seed, {"full": 1.0})


def test_reference_sentence_says_whether_retrieval_beats_predicting_without_it():
  refs = {"mean_action": 1.2, "previous_action": 0.8}
  lost = report.reference_sentence({"naive": 1.22, "full": 1.6}, refs)
  assert lost.startswith("No variant predicts the recorded action better than the database's "
                         "mean action (1.200 mm; the best variant, Naive state-action "
                         "concatenation, 1.220 mm)")
  assert "not evidence about the encoders" in lost and "gives 0.800 mm, below every" in lost
  won = report.reference_sentence({"naive": 1.1, "full": 0.5, "no_masking": 1.3}, refs)
  assert won.startswith("2 of 3 variants predict the recorded action better than the database's "
                        "mean action (1.200 mm): Ours (full) (0.500), Naive state-action "
                        "concatenation (1.100).")
  assert "gives 0.800 mm, above the best variant." in won


def test_unknown_variant_names_the_field():
  assert evaluation.parse_variants("naive, full,tactile") == (["naive", "full"], ["tactile"])
  with pytest.raises(ValueError, match=r"config.variants: unknown variant\(s\) \['fulll'\]"):
    evaluation.parse_variants("naive,fulll")


# -- end to end -------------------------------------------------------------------------

def _write(path, e, t, rng, taxels, images=False, audio=False):
  phase = np.linspace(0, 3, t)
  action = np.stack([np.sin(phase + e), np.cos(phase), 0.5 * np.sin(2 * phase),
                     0.2 * np.cos(phase + e), 0.1 * np.sin(phase), np.zeros(t)], 1).clip(-1, 1)
  force = np.cos(phase + e)[:, None, None] + 0.05 * rng.normal(size=(t, taxels, 3))
  tactile = np.concatenate([np.zeros((t, taxels, 1)), force], -1)
  episode = {"observations/qpos": rng.normal(size=(t, 3)),
             "observations/ee_pose": np.concatenate([0.01 * np.cumsum(action[:, :3], 0),
                                                     np.tile([1.0, 0, 0, 0], (t, 1))], 1),
             "observations/gripper_pose": rng.normal(size=(t, 7)),
             "observations/ft": rng.normal(size=(t, 6)),
             "observations/tactile": {"left": tactile},
             "action": action, "phase": np.zeros(t, np.int32)}
  if images:
    episode["observations/tactile_image"] = {
        "left": rng.integers(0, 255, (t, 8, 12), dtype=np.uint8)}
  if audio:
    episode["observations/audio"] = rng.normal(size=(t, 8, 16)) - 5.0
  ep.write_episode(str(path / f"episode_{e:05d}.hdf5"), episode,
                   {"scene": "PegInsertion", "config": {"env": {"action_scale": SCALE}},
                    "embodiment": "robot", "seed": 0, "success": True, "fps": 20.0})


@pytest.fixture(scope="module")
def datasets(tmp_path_factory):
  rng = np.random.default_rng(0)
  tameso, mimic = tmp_path_factory.mktemp("tameso"), tmp_path_factory.mktemp("mimictouch")
  for e in range(5):
    _write(tameso, e, 12, rng, 9)
    _write(mimic, e, 10, rng, 12, images=True, audio=True)
  manifest.write_manifest(str(tameso))
  manifest.write_manifest(str(mimic))
  return str(tameso), str(mimic)


def _config(datasets, workdir, variants):
  cfg = config_file.get_config()
  cfg.workdir, cfg.variants, cfg.progress = str(workdir), variants, False
  cfg.tameso.demos.dir, cfg.mimictouch.demos.dir = datasets
  cfg.tameso.demos.update(peg_sizes=(), generate=False)
  cfg.mimictouch.demos.generate = False
  cfg.tameso.update(window=4, epochs=2, batch_size=8)
  cfg.tameso.model.update(content_dim=24, spatial_dim=8, layers=1, heads=2, ffn_dim=32)
  cfg.mimictouch.update(test_sequences=2)
  cfg.mimictouch.byol.update(epochs=1, batch_size=10)
  cfg.mimictouch.byol.model.update(stage_widths=(4, 8), feature_dim=16, projector_hidden=16,
                                   projection_dim=8)
  return cfg


def test_end_to_end_writes_report_results_and_plots(datasets, tmp_path, monkeypatch):
  cfg = _config(datasets, tmp_path, "naive,no_masking,full,window_5,pose_only,tactile_audio")
  job.evaluate(cfg)
  for name in ("report.md", "results.json", "config.json"):
    assert os.path.getsize(tmp_path / name) > 100
  for name in ("cdf_position.png", "cdf_rotation.png"):
    assert os.path.getsize(tmp_path / name) > 5_000
  saved = json.load(open(tmp_path / "results.json"))
  assert "no generation plan" in saved["tameso"]["demonstrations"]   # hand-written episodes
  v = saved["tameso"]["variants"]
  assert set(v) == {"naive", "no_masking", "full", "window_5"}
  assert v["full"]["query_steps"] == 12 and v["window_5"]["window"] == 5
  # the unmasked autoencoder has a real reconstruction loss (a mask ratio of 0 would give 0)
  assert v["no_masking"]["training"]["val_loss"] > 1e-3
  assert os.path.exists(tmp_path / "encoders" / "no_masking" / "metrics.csv")
  for name, r in v.items():
    assert 0 <= r["position_mm"]["p50"] <= r["position_mm"]["p95"], name
    assert r["rotation_deg"]["rmse"] > 0, name   # the synthetic actions rotate
  e = saved["mimictouch"]["evaluations"]
  assert set(e) == {"tactile_audio/desired", "tactile_audio/current", "tactile_audio/current_noise",
                    "pose_only/current_noise"}
  assert all(len(r["per_sequence"]) == 2 and r["mse_mean"] > 0 for r in e.values())
  # the BYOL encoders saw only the database episodes
  assert sorted(os.listdir(tmp_path / "mimictouch_database")) == sorted(
      set(os.listdir(datasets[1])) - {"metadata.json"} - set(saved["mimictouch"]["test_files"]))
  written = open(tmp_path / "report.md").read()
  assert ("| Naive state-action concatenation | " + f"{v['naive']['position_mm']['rmse']:.3f}"
          in written)
  assert "8.055 ± 6.776" in written and "| 0.62 |" in written
  refs = saved["tameso"]["references"]
  assert refs["mean_action"]["position_mm"]["rmse"] > 0
  assert (f"| the database's mean action | {refs['mean_action']['position_mm']['rmse']:.3f} |"
          in written)
  assert saved["verdicts"]["table5_references"] in written
  expected = report.ordering_verdict(
      "Table 1 MSE", report.SEED_TABLE1,
      {m: e[f"tactile_audio/{m}"]["mse_mean"] for m in evaluation.MODES})
  assert expected in written and saved["verdicts"]["table1"] == expected
  assert "unfinished" not in saved and "Unfinished" not in written
  # a rerun reuses every stored TaMeSo-bot variant: no training, no retrieval
  def refuse(*args, **kwargs):
    raise AssertionError("a stored variant was computed again")
  monkeypatch.setattr(evaluation.masked_job, "train_and_evaluate", refuse)
  monkeypatch.setattr(evaluation.retrieval_eval, "nearest_action", refuse)
  cfg.variants = "naive,no_masking,full,window_5"
  again = job.evaluate(cfg)
  assert again["tameso"]["variants"] == v


def test_a_cut_run_leaves_its_finished_variants_and_a_changed_memory_recomputes(
    datasets, tmp_path, monkeypatch):
  cfg = _config(datasets, tmp_path, "naive,full")
  def cut(*args, **kwargs):
    raise KeyboardInterrupt
  monkeypatch.setattr(evaluation.masked_job, "train_and_evaluate", cut)
  with pytest.raises(KeyboardInterrupt):
    job.evaluate(cfg)
  written = json.load(open(tmp_path / "results.json"))
  assert list(written["tameso"]["variants"]) == ["naive"]
  assert written["unfinished"].startswith("not yet run: full")
  assert "**Unfinished run**: not yet run: full" in open(tmp_path / "report.md").read()
  stored = json.load(open(tmp_path / "variants" / "tameso_naive.json"))
  assert stored["result"] == written["tameso"]["variants"]["naive"]
  # the key follows the data: one changed value in one episode is another memory
  files = manifest.check_dataset(datasets[0])
  arrays = [ep.read_episode(f)[0] for f in files]
  key = evaluation.variant_key(cfg, "naive", evaluation.data_fingerprint(arrays), files[:4],
                               files[4:])
  arrays[2]["action"] = arrays[2]["action"].copy()
  arrays[2]["action"][3, 1] += 1e-6
  assert evaluation.variant_key(cfg, "naive", evaluation.data_fingerprint(arrays), files[:4],
                                files[4:]) != key
  assert evaluation.stored_variant(cfg, "naive", {**stored["key"], "window": 7}) is None
  assert evaluation.stored_variant(cfg, "naive", stored["key"])[0] == stored["result"]
  # a trained variant's key holds its encoder's settings
  cfg.tameso.model.layers = 2
  assert (evaluation.variant_key(cfg, "full", "x", files[:4], files[4:])["encoder"]["model"]
          ["layers"] == 2)


def test_bad_input_errors_name_the_field(datasets, tmp_path):
  tameso, mimic = datasets
  with pytest.raises(FileNotFoundError,
                     match="config.tameso: no demonstrations at .*none; create them with: "
                           "python -m mjx_tactile.demos .*--demonstrator teleoperation"):
    job.evaluate(_config((str(tmp_path / "none"), mimic), tmp_path / "a", "naive"))
  with pytest.raises(ValueError, match="variant window_20: window H = 20 is longer than "
                                       "the shortest episode"):
    job.evaluate(_config(datasets, tmp_path / "b", "window_20"))
  with pytest.raises(ValueError, match="12 taxels.*--set scene.tactile_layout=papillarray"):
    job.evaluate(_config((mimic, mimic), tmp_path / "c", "naive"))
  with pytest.raises(ep.EpisodeError,
                     match=r"missing key /observations/audio, which variant\(s\) \['audio'\] need; "
                           r"record audio with --set audio=true"):
    job.evaluate(_config((tameso, tameso), tmp_path / "d", "audio"))
  cfg = _config(datasets, tmp_path / "e", "pose_only")
  cfg.mimictouch.test_sequences = 5
  with pytest.raises(ValueError, match=r"config.mimictouch.test_sequences must be in \[1, 4\]"):
    job.evaluate(cfg)


def test_tameso_reads_one_dataset_per_peg_and_refuses_unnamed_ones(tmp_path):
  """`tameso.demos.peg_sizes`: the datasets of <dir>/peg_<mm>mm are one memory, split 80/20
  over all their episodes; a dataset there that the config does not name is refused."""
  rng = np.random.default_rng(1)
  for name in ("peg_15mm", "peg_20mm"):
    os.makedirs(tmp_path / "memory" / name)
    for e in range(5):
      _write(tmp_path / "memory" / name, e, 12, rng, 9)
    manifest.write_manifest(str(tmp_path / "memory" / name))
    # the plan mjx_tactile.demos writes, as train.tameso's memory records it
    manifest.write_plan(str(tmp_path / "memory" / name), {
        "episodes": 5, "embodiment": "robot", "demonstrator": "teleoperation",
        "overrides": {"scene.soft_wrist": True, "scene.peg_size": int(name[4:6]) / 1e3}})
  cfg = _config((str(tmp_path / "memory"), str(tmp_path / "unused")), tmp_path / "run", "naive")
  cfg.tameso.demos.update(peg_sizes=(0.015, 0.020), episodes=5, demonstrator="teleoperation")
  saved = job.evaluate(cfg)["tameso"]
  assert (saved["database_episodes"], saved["query_episodes"]) == (8, 2)
  assert saved["variants"]["naive"]["query_steps"] == 2 * 12
  assert saved["demonstrations"].startswith("teleoperation demonstrations on the robot (")
  assert "pegs 15 and 20 mm (5 demonstrations each)" in saved["demonstrations"]
  assert saved["demonstrations"].endswith("soft wrist on")
  assert f"Data: {saved['demonstrations']}." in open(tmp_path / "run" / "report.md").read()
  # a plan of another demonstrator is refused, naming the section and the key
  cfg.tameso.demos.demonstrator = "scripted"
  with pytest.raises(ValueError, match=r"config.tameso: .*peg_15mm was made with other "
                                       r"settings \(demos.demonstrator: dataset "
                                       r"'teleoperation', config 'scripted'"):
    job.evaluate(cfg)
  cfg.tameso.demos.demonstrator = "teleoperation"
  os.makedirs(tmp_path / "memory" / "peg_25mm")
  _write(tmp_path / "memory" / "peg_25mm", 0, 12, rng, 9)
  with pytest.raises(ValueError, match=r"config.tameso.demos.dir: .*memory also holds "
                                       r"\[.*peg_25mm'\], which demos.peg_sizes"):
    job.evaluate(cfg)


def test_presets_read_train_tameso_memory():
  """The offline tables read the closed-loop job's memory, at each preset."""
  from configs import tameso as tameso_config
  for preset in ("cpu", "gpu"):
    cfg = config_file.get_config(preset)
    assert cfg.tameso.demos.to_dict() == tameso_config.get_config(preset).demos.to_dict()
    assert cfg.tameso.demos.demonstrator == cfg.mimictouch.demos.demonstrator == "teleoperation"
  gpu = config_file.get_config("gpu")
  assert gpu.tameso.demos.peg_sizes == (0.015, 0.020) and gpu.tameso.demos.episodes == 150
  assert gpu.mimictouch.demos.episodes - gpu.mimictouch.test_sequences == 20   # seed 000
  with pytest.raises(ValueError, match="preset must be 'cpu' or 'gpu'"):
    config_file.get_config("tpu")
