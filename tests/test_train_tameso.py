"""train.tameso: bad configs refused by name, the seed's ordering computed from Wilson
intervals, and the report's tables beside seed 001's numbers. The closed loop itself
runs in `python -m train.tameso` (BENCHMARKS.md)."""

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from configs import tameso as tameso_config
from mjx_tactile import evaluation
from train import tameso


def _result(encoder, split, condition, successes, n=20, directions=4, blowups=0):
  per = n // directions
  success = np.zeros(n, bool)
  success[:successes] = True
  out = {"success": success, "time_to_insert": np.where(success, 1.0, np.nan),
         "peak_force": np.ones(n), "safety_stop": np.zeros(n),
         "blowup": np.arange(n) >= n - blowups}
  by = [{"direction_deg": 90.0 * d, **evaluation.summarise(
      {k: v[d * per:(d + 1) * per] for k, v in out.items()})} for d in range(directions)]
  return {"encoder": encoder, "split": split, "condition": condition,
          **evaluation.summarise(out), "by_direction": by}


@pytest.mark.parametrize("change, match", [
    (lambda c: c.encoders.__delattr__("masked"), "encoders must hold 'masked'"),
    (lambda c: c.encoders.update(unmasked="contrastive"), "encoders.unmasked must be one of"),
    (lambda c: c.prior.update(encoder="none"), "prior.encoder must be 'masked_trajectory'"),
    (lambda c: c.evaluation.update(directions=()), "evaluation.directions"),
    (lambda c: c.evaluation.update(directions=(0.0, math.nan)), "evaluation.directions"),
    (lambda c: c.evaluation.update(episodes_per_direction=0), "evaluation.episodes_per_direction"),
    (lambda c: c.evaluation.update(batch=0), "evaluation.batch"),
    (lambda c: c.evaluation.update(seen=()), "evaluation.seen"),
])
def test_a_bad_config_is_refused_naming_the_field(change, match):
  cfg = tameso_config.get_config()
  change(cfg)
  with pytest.raises(ValueError, match=match):
    tameso.check_config(cfg)


def test_both_presets_pass_and_the_gpu_one_is_the_seeds_table():
  tameso.check_config(tameso_config.get_config())
  gpu = tameso_config.get_config("gpu")
  tameso.check_config(gpu)
  ev = gpu.evaluation
  assert len(ev.directions) * ev.episodes_per_direction >= 200   # the cells
  np.testing.assert_allclose(np.degrees(ev.directions), [0, 90, 180, 270])
  assert (gpu.prior.mode, gpu.prior.k, gpu.env.soft_wrist) == ("random_of_k", 3, True)
  assert gpu.demos.demonstrator == "teleoperation"   # seed 001's demonstrations
  # on the robot it deploys (soft wrist on), 150 each of the 15 and 20 mm pegs
  assert (gpu.demos.embodiment, gpu.demos.peg_sizes, gpu.demos.episodes) == (
      "robot", (0.015, 0.020), 150)
  assert len(ev.seen) == 2 and len(ev.unseen) == 4
  for cfg in (gpu, tameso_config.get_config()):   # seed 001's trials time out after 30 s
    assert cfg.env.episode_length * cfg.env.ctrl_dt == pytest.approx(30.0)
    assert not cfg.task.terminate_on_force   # and do not stop on force


def test_the_ordering_is_computed_from_the_intervals():
  cells = [("peg 15 mm", 18, 2), ("peg 20 mm", 10, 11), ("peg 25 mm", 2, 18)]
  results = [_result(encoder, "seen", condition, n)
             for condition, masked, unmasked in cells
             for encoder, n in (("masked", masked), ("unmasked", unmasked))]
  results.append(_result("masked", "unseen", "peg 10 mm", 5))
  lines = tameso.ordering(results)
  assert len(lines) == 3   # the unseen row has no unmasked partner
  # Wilson 95%: 18/20 -> [0.699, 0.972], 2/20 -> [0.028, 0.301]: apart; 10 and 11 of 20 overlap
  assert "peg 15 mm" in lines[0] and "**holds" in lines[0]
  assert "peg 20 mm" in lines[1] and "**not separated" in lines[1]
  assert "peg 25 mm" in lines[2] and "**fails" in lines[2]


def test_the_report_puts_the_seeds_numbers_beside_ours():
  cfg = tameso_config.get_config()
  results = [_result("masked", "seen", "peg 15 mm", 15, blowups=3),
             _result("unmasked", "seen", "peg 15 mm", 4),
             _result("masked", "unseen", "peg 15 mm, tilt 3 deg", 8)]
  text = tameso.report_markdown({"config": cfg.to_dict(), "results": results, "memory": "m",
                                 "training": "peg 20 mm", "device": "cpu", "wall_seconds": 1.0})
  assert "| masked | peg 15 mm | 75.0% [53.1, 88.8] (15/20) | 0 | 1.0 N | 3 | 75% (15/20) |" in text
  assert "| unmasked | peg 15 mm | 20.0% [8.1, 41.6] (4/20) | 0 | 1.0 N | 0 | 50% (10/20) |" in text
  assert ("| peg 15 mm, tilt 3 deg | 40.0% [21.9, 61.3] (8/20) | 0 | 1.0 N | 0 | 50% (5/10) |"
          in text)
  # by direction: 5 episodes each, the successes filling the first directions
  assert "| masked | seen | peg 15 mm | 100% | 100% | 100% | 0% |" in text
  assert "Training distribution (the memory's demonstrations): peg 20 mm." in text
  assert "Wall time: 1 s. The " in text
  # seed 001's trials end at success or 30 s; the episodes over the force limit are counted
  assert ("each ending at success or its 30 s time limit (seed 001: 30 s), no force stop "
          "(seed 001 has none; an episode whose load crossed 10 N is counted, not stopped)") in text
  assert "| encoder | condition | success [95% CI] | over 10 N | mean peak load |" in text
  stopped = cfg.to_dict()
  stopped["task"]["terminate_on_force"] = True
  text = tameso.report_markdown({"config": stopped, "results": results, "memory": "m",
                                 "training": "peg 20 mm", "device": "cpu", "wall_seconds": 1.0})
  assert "time limit (seed 001: 30 s), a safety stop (load over 10 N); memory" in text
  assert "| condition | success [95% CI] | safety stops | mean peak load |" in text
  resumed = tameso.report_markdown({"config": cfg.to_dict(), "results": results, "memory": "m",
                                    "training": "peg 20 mm", "device": "cpu",
                                    "wall_seconds": 1.0, "cells_from_earlier_calls": 2})
  assert ("Wall time: 1 s (this call's; 2 of its 3 cells came from earlier calls, kept in "
          "cells.json). The ") in resumed


def test_an_unknown_override_lists_the_valid_keys():
  run = subprocess.run([sys.executable, "-m", "train.tameso", "--config=configs/tameso.py",
                        "--config.evaluation.episodes=5"], capture_output=True, text=True,
                       env={**os.environ, "JAX_PLATFORMS": "cpu"}, timeout=120)
  assert run.returncode != 0
  assert "evaluation.episodes" in run.stderr and "episodes_per_direction" in run.stderr


def test_the_evaluation_passes_each_direction_and_resumes_at_the_next_cell(tmp_path,
                                                                          monkeypatch):
  cfg = tameso_config.get_config()   # seen 20 mm; unseen 20 mm with a 3 deg tilt: one scene
  compiled, calls = [], []
  monkeypatch.setattr(tameso.task, "env_for_variant", lambda base, task_cfg, v, prior: prior)
  monkeypatch.setattr(tameso.ppo, "init_params", lambda *a: (None, {"w": np.zeros(2)}))
  # an "evaluator" that names its prior; the scene is its fourth argument
  monkeypatch.setattr(tameso.residual_evaluation, "make_evaluator",
                      lambda env, *a, **k: compiled.append(env) or (lambda p, a, k, scene: env))

  def fake_evaluate(run, params, args, keys, batch):
    alpha, gain, scale, randomization = args
    assert (alpha, gain, scale) == (0.0, 1.0, 0.0)   # the prior alone
    evaluator = run(params, args, keys)
    calls.append((evaluator, float(randomization["hole_tilt_max"])))
    if len(calls) == stop_at[0]:
      raise KeyboardInterrupt
    # one batch of every direction's episodes, each with its own key and direction
    direction = np.asarray(keys["randomization"]["hole_offset_direction"])
    n = len(direction)
    assert n == len(keys["key"]) == 4 * cfg.evaluation.episodes_per_direction
    np.testing.assert_allclose(direction, np.repeat(cfg.evaluation.directions,
                                                    cfg.evaluation.episodes_per_direction))
    assert len({tuple(np.asarray(k)) for k in keys["key"]}) == n
    # the masked prior succeeds from the first direction only, the unmasked from none
    success = (evaluator == "masked") & (direction == 0)
    return {"success": success, "time_to_insert": np.where(success, 1.0, np.nan),
            "peak_force": np.ones(n), "safety_stop": np.zeros(n), "blowup": np.zeros(n)}

  monkeypatch.setattr(tameso.evaluation, "evaluate", fake_evaluate)
  priors = {"masked": "masked", "unmasked": "unmasked"}
  stop_at = [2]   # the second cell
  with pytest.raises(KeyboardInterrupt):
    tameso.evaluate(cfg, priors, str(tmp_path), progress=False)
  assert len(tameso._saved_cells(cfg, str(tmp_path))[1]) == 1
  calls.clear(), compiled.clear()
  stop_at[0] = -1
  results = tameso.evaluate(cfg, priors, str(tmp_path), progress=False)
  # the first cell (masked, seen) was kept; the second (masked, unseen: its 3 deg tilt
  # reaching the env as a runtime value) and the third are evaluated
  assert [c[0] for c in calls] == ["masked", "unmasked"]
  assert calls[0][1] == pytest.approx(math.radians(3.0)) and calls[-1][1] == 0.0
  assert [(r["encoder"], r["split"]) for r in results] == [
      ("masked", "seen"), ("unmasked", "seen"), ("masked", "unseen")]
  per = cfg.evaluation.episodes_per_direction
  assert [d["success_rate"] for d in results[0]["by_direction"]] == [1.0, 0.0, 0.0, 0.0]
  assert results[0]["successes"] == per and results[1]["successes"] == 0
  assert results[0]["episodes"] == 4 * per
  # all done: a rerun compiles and evaluates nothing; other settings evaluate again
  calls.clear(), compiled.clear()
  again = tameso.evaluate(cfg, priors, str(tmp_path), progress=False)
  assert json.dumps(again, sort_keys=True) == json.dumps(results, sort_keys=True)   # nan-safe
  assert calls == [] and compiled == []
  cfg.evaluation.episodes_per_direction = per + 1
  tameso.evaluate(cfg, priors, str(tmp_path), progress=False)
  assert len(calls) == 3


def test_every_peg_size_runs_on_one_compiled_evaluator_per_encoder(tmp_path, monkeypatch):
  cfg = tameso_config.get_config()
  cfg.evaluation.update(seen=({"scene.peg_size": 0.02},),
                        unseen=({"scene.peg_size": 0.025}, {"scene.peg_size": 0.01}))
  compiled, scenes = [], []
  monkeypatch.setattr(tameso.task, "env_for_variant", lambda base, task_cfg, v, prior: prior)
  monkeypatch.setattr(tameso.ppo, "init_params", lambda *a: (None, {"w": np.zeros(2)}))
  monkeypatch.setattr(tameso.residual_evaluation, "make_evaluator",
                      lambda env, *a, **k: compiled.append(env) or (lambda p, a, k, scene: scene))

  def fake_evaluate(run, params, args, keys, batch):
    scenes.append(float(run(params, args, keys)["hole_inner_radius"]))
    n = len(keys["key"])
    return {"success": np.zeros(n, bool), "time_to_insert": np.full(n, np.nan),
            "peak_force": np.ones(n), "safety_stop": np.zeros(n), "blowup": np.zeros(n)}
  monkeypatch.setattr(tameso.evaluation, "evaluate", fake_evaluate)
  tameso.evaluate(cfg, {"masked": "masked", "unmasked": "unmasked"}, str(tmp_path),
                  progress=False)
  assert compiled == ["masked", "unmasked"]
  # each cell ran on its own scene: the 20 mm hole with both encoders, then 25 and 10 mm
  assert scenes == pytest.approx([0.0105, 0.0105, 0.013, 0.0055])
