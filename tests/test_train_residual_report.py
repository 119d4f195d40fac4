"""train.residual_report: verdicts computed from Wilson intervals, the log line, and the
report's statement of the training distributions."""

import numpy as np

from configs import residual as residual_config
from mjx_tactile import evaluation
from mjx_tactile.evaluation import wilson_interval
from train import residual_evaluation, residual_report


def test_report_verdicts_compare_success_and_safety_stops_by_wilson_intervals():
  def row(variant, successes, stops, n=32):
    return {"variant": variant, "split": "seen", "condition": "peg 20 mm", "episodes": n,
            "success_rate": successes / n, "ci95": list(wilson_interval(successes, n)),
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


def test_targets_check_issue_5_and_issue_57_from_the_rates():
  def row(variant, split, condition, successes, n=1000):
    return {"variant": variant, "split": split, "condition": condition, "episodes": n,
            "success_rate": successes / n}
  lines = residual_report.targets([
      row("prior", "seen", "peg 20 mm", 99), row("residual_hybrid", "seen", "peg 20 mm", 949),
      row("residual_hybrid", "unseen", "tilt 3 deg", 801),
      row("residual_hybrid", "unseen", "misalign 10 deg", 900)])
  assert lines == [
      "- seen (peg 20 mm): hybrid 94.9%, target 95%: not met; prior alone 9.9% (target: at "
      "most 70%)",
      "- unseen (tilt 3 deg): hybrid 80.1%, target 80%: met; issue 57's 90%: not met",
      "- unseen (misalign 10 deg): hybrid 90.0%, target 80%: met; issue 57's 90%: met"]


def test_result_line_states_the_counts_interval_and_stops():
  row = {"variant": "prior", "split": "seen", "condition": "peg 20 mm", "episodes": 1000,
         "successes": 212, "success_rate": 0.212, "ci95": list(wilson_interval(212, 1000)),
         "safety_stops": 747, "peak_force_mean": 9.73, "peak_force_max": 14.0}
  assert residual_report.result_line(row) == (
      "[residual] prior on seen peg 20 mm: 212/1000 = 21.2% "
                                       "[18.8, 23.8], 747 safety stops, peak force 9.7 / 14.0 N")


def test_the_report_states_both_training_distributions(tmp_path):
  cfg = residual_config.get_config("gpu")
  results = []
  for variant, successes in (("prior", 3), ("residual_hybrid", 7)):
    n = 8
    out = {"success": np.arange(n) < successes, "time_to_insert": np.full(n, 2.0),
           "peak_force": np.full(n, 5.0), "safety_stop": np.zeros(n, bool),
           "blowup": np.zeros(n, bool)}
    results.append({"variant": variant, "split": "unseen",
                    "condition": residual_evaluation.condition_name(dict(cfg.evaluation.unseen[3])),
                    **evaluation.summarise(out)})
  report = {"config": cfg.to_dict(), "results": results, "training": [], "video": None,
            "device": "cpu:test", "wall_seconds": 1.0,
            "training_distribution": residual_evaluation.training_distribution(
                residual_evaluation.training_env_overrides(cfg)),
            "memory_distribution": residual_evaluation.training_distribution({})}
  residual_report.write(report, str(tmp_path), cfg)
  text = (tmp_path / "report.md").read_text()
  assert ("Training distribution (PPO): peg 20 mm, hole offset 3-10 mm in any direction, "
          "hole tilt 0-1.5 deg about any horizontal axis, grasp misalignment 0-5 deg of "
          "either sign, soft wrist off. Demonstrations (the prior's memory): peg 20 mm, "
          "hole offset 3-10 mm in any direction, hole tilt 0 deg") in text
  assert "| residual_hybrid | unseen | peg 15 mm, misalign 10 deg | 87.5%" in text


def test_condition_plot_takes_a_zero_rate_with_a_rounded_interval(tmp_path):
  """A 0/1000 row as the H100 run of 2026-12-24 wrote it (lower bound 2e-19 above the
  rate) broke the plot's error bars; the plot must draw it."""
  rows = [{"variant": "prior", "split": "unseen", "condition": "misalign 10 deg",
           "success_rate": 0.0, "ci95": [2.168404344971009e-19, 0.0038]},
          {"variant": "residual_hybrid", "split": "unseen", "condition": "misalign 10 deg",
           "success_rate": 0.309, "ci95": list(wilson_interval(309, 1000))}]
  path = tmp_path / "conditions.png"
  residual_report.plot_conditions(rows, str(path))
  assert path.stat().st_size > 1000
