"""report.md, results.json, plots and a rendered video for `train.residual`."""

import csv
import json
import os

import numpy as np

from core.files import write_text
from mjx_tactile.evaluation import wilson_interval
from tasks.residual_insertion import Variant

# TaMeSo-bot on the real robot: seen 15 / 20 mm = 75% / 80% (Table 1); unseen 25 mm,
# 10 mm, tilt, misalignment = 80 / 50 / 50 / 50%, mean 57.5% (Table 3)
SEED_001_REAL = {"seen": 0.775, "unseen": 0.575}


def _curves(workdir: str, variants) -> dict:
  out = {}
  for name in variants:
    path = os.path.join(workdir, "variants", name, "metrics.csv")
    if not os.path.exists(path):
      continue
    with open(path) as f:
      rows = list(csv.DictReader(f))
    out[name] = {k: np.array([float(r[k]) if r[k] not in ("", "nan") else np.nan for r in rows])
                 for k in ("env_steps", "success", "sum_reward")}
  return out


def plot_curves(curves: dict, path: str) -> None:
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  fig, axes = plt.subplots(1, 2, figsize=(10, 3.5))
  for name, c in curves.items():
    axes[0].plot(c["env_steps"], c["success"], marker="o", label=name)
    axes[1].plot(c["env_steps"], c["sum_reward"], marker="o", label=name)
  axes[0].set(xlabel="env steps", ylabel="training episode success", ylim=(-0.02, 1.02))
  axes[1].set(xlabel="env steps", ylabel="episode return")
  axes[0].legend(fontsize=8)
  fig.tight_layout()
  fig.savefig(path, dpi=120)
  plt.close(fig)


def plot_conditions(results: list, path: str) -> None:
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  conditions = list(dict.fromkeys(f"{r['split']}: {r['condition']}" for r in results))
  variants = list(dict.fromkeys(r["variant"] for r in results))
  width = 0.8 / len(variants)
  fig, ax = plt.subplots(figsize=(max(6, 2.2 * len(conditions)), 3.8))
  for i, v in enumerate(variants):
    rows = {f"{r['split']}: {r['condition']}": r for r in results if r["variant"] == v}
    rate = np.array([rows[c]["success_rate"] if c in rows else np.nan for c in conditions])
    lo = np.array([rows[c]["ci95"][0] if c in rows else np.nan for c in conditions])
    hi = np.array([rows[c]["ci95"][1] if c in rows else np.nan for c in conditions])
    x = np.arange(len(conditions)) + (i - (len(variants) - 1) / 2) * width
    ax.bar(x, rate, width, yerr=np.clip([rate - lo, hi - rate], 0.0, None), capsize=3, label=v)
  ax.set_xticks(np.arange(len(conditions)), conditions, fontsize=8)
  ax.set(ylabel="success rate (95% CI)", ylim=(0, 1.05))
  ax.legend(fontsize=8)
  fig.tight_layout()
  fig.savefig(path, dpi=120)
  plt.close(fig)


def render_video(video: dict, path: str, cfg) -> str:
  """An animated GIF of the recorded episodes, or the reason there is none."""
  from mjx_tactile import envs
  from train import gif
  if gif.disabled():
    return gif.disabled()
  qpos, mocap_pos, mocap_quat = video["traj"]

  def place_hole(data, e):
    data.mocap_pos[:] = mocap_pos[e]
    data.mocap_quat[:] = mocap_quat[e]

  model = envs.make("PegInsertion", **video["overrides"]).mj_model
  why_not = gif.render_gif(model, qpos, path, (cfg.video.height, cfg.video.width),
                           ([0.0, 0.0, 0.02], 0.25, 135.0, -25.0), cfg.video.every,
                           cfg.env.ctrl_dt, before_episode=place_hole)
  return why_not or (f"video: {os.path.basename(path)}, {qpos.shape[0]} episodes of "
                     f"{video['variant']} ({video['condition']})")


def fmt_rate(r: dict) -> str:
  """A summary's success rate with its 95% Wilson interval, in %."""
  lo, hi = r["ci95"]
  return f"{100 * r['success_rate']:.1f}% [{100 * lo:.1f}, {100 * hi:.1f}]"


def result_line(r: dict) -> str:
  """One evaluated (variant, condition) as a log line."""
  return (f"[residual] {r['variant']} on {r['split']} {r['condition']}: "
          f"{r['successes']}/{r['episodes']} = {fmt_rate(r)}, {r['safety_stops']} safety stops, "
          f"peak force {r['peak_force_mean']:.1f} / {r['peak_force_max']:.1f} N")


def _verdict(rate: float, ci, prior_rate: float, prior_ci, more: str, less: str) -> str:
  lo, hi = ci
  prior_lo, prior_hi = prior_ci
  if lo > prior_hi:
    return f"{more} than the prior alone (95% intervals do not overlap)"
  if hi < prior_lo:
    return f"{less} than the prior alone (95% intervals do not overlap)"
  if rate == prior_rate:
    return "equal to the prior alone"
  return (f"{more if rate > prior_rate else less} than the prior alone, but the 95% "
          "intervals overlap: no measurable difference")


def ordering_sentences(results: list) -> list[str]:
  """Plain statements of what the numbers show, computed from them: success, then safety
  stops, of each residual against the prior under the same condition: the prior of its
  own modality where that was evaluated, else the T prior (`prior`), named either way."""
  out = []
  by = {(r["variant"], r["split"], r["condition"]): r for r in results}
  for (variant, split, condition), r in by.items():
    if Variant.parse(variant).kind != "residual":
      continue
    name = Variant.parse(variant).prior_name   # else the T prior, named either way
    if (name, split, condition) not in by:
      name = "prior"
    prior = by.get((name, split, condition))
    if prior is None:
      continue
    verdict = _verdict(r["success_rate"], r["ci95"], prior["success_rate"], prior["ci95"],
                       "higher", "lower")
    out.append(f"{variant} on {split} ({condition}): {100 * r['success_rate']:.1f}% vs "
               f"{100 * prior['success_rate']:.1f}% for {name}: {verdict}.")
    n, prior_n = r["episodes"], prior["episodes"]
    stops, prior_stops = r["safety_stops"], prior["safety_stops"]
    verdict = _verdict(stops / n, wilson_interval(stops, n), prior_stops / prior_n,
                       wilson_interval(prior_stops, prior_n), "more", "fewer")
    out.append(f"{variant} on {split} ({condition}): safety stops in {stops} of {n} "
               f"episodes vs {prior_stops} of {prior_n} for {name}: {verdict}.")
  return out


def targets(results: list) -> list[str]:
  """The issues' targets, checked against the hybrid residual's numbers: issue 5's 95%
  seen and 80% unseen, and issue 57's 90% on every unseen condition."""
  lines = []
  hybrid = [r for r in results if r["variant"] == "residual_hybrid"]
  prior = {(r["split"], r["condition"]): r for r in results if r["variant"] == "prior"}
  for r in hybrid:
    p = prior.get((r["split"], r["condition"]))
    goal = 0.95 if r["split"] == "seen" else 0.80
    met = r["success_rate"] >= goal
    extra = ""
    if r["split"] == "seen" and p is not None:
      extra = f"; prior alone {100 * p['success_rate']:.1f}% (target: at most 70%)"
    if r["split"] == "unseen":
      extra = f"; issue 57's 90%: {'met' if r['success_rate'] >= 0.90 else 'not met'}"
    lines.append(f"- {r['split']} ({r['condition']}): hybrid {100 * r['success_rate']:.1f}%, "
                 f"target {100 * goal:.0f}%: {'met' if met else 'not met'}{extra}")
  return lines


def write(report: dict, workdir: str, cfg) -> None:
  results = report["results"]
  video = report.pop("video", None)
  write_text(os.path.join(workdir, "results.json"),
                json.dumps({k: v for k, v in report.items()}, indent=2, default=str))
  curves = _curves(workdir, [r["variant"] for r in report["training"]])
  if curves:
    plot_curves(curves, os.path.join(workdir, "learning_curves.png"))
  plot_conditions(results, os.path.join(workdir, "success_by_condition.png"))
  video_line = (render_video(video, os.path.join(workdir, "episodes.gif"), cfg) if video
                else "no video: no residual variant was evaluated")
  lines = [
      "# Residual RL over a retrieval prior: report",
      "",
      f"Device: {report['device']}. Wall time: {report['wall_seconds']:.0f} s. "
      f"Demonstrations: {cfg.demos.dir} ({cfg.demos.embodiment}). Evaluation: "
      f"{cfg.evaluation.episodes} episodes per condition on the robot embodiment, "
      "deterministic policies.",
      "",
      "| variant | split | condition | success [95% CI] | time to insert (s) "
      "| peak force mean / max (N) | safety stops | blow-ups |",
      "|---|---|---|---|---|---|---|---|",
  ]
  for r in results:
    lines.append(f"| {r['variant']} | {r['split']} | {r['condition']} | {fmt_rate(r)} | "
                 f"{r['time_to_insert_mean']:.2f} | {r['peak_force_mean']:.1f} / "
                 f"{r['peak_force_max']:.1f} | {r['safety_stops']} | {r['blowups']} |")
  lines += ["", "## Training", "",
            "| variant | env steps | wall s (with compile) | env steps/s (after compile) |",
            "|---|---|---|---|"]
  for t in report["training"]:
    lines.append(f"| {t['variant']} | {t['env_steps']} | {t['seconds']:.0f} | "
                 f"{t.get('env_steps_per_second_after_compile', float('nan')):.0f} |")
  lines += ["", f"Training distribution (PPO): {report['training_distribution']}. "
            f"Demonstrations (the prior's memory): {report['memory_distribution']}."]
  lines += ["", "## What the numbers say", ""] + [f"- {s}" for s in ordering_sentences(results)]
  lines += ["", "## Targets (issues 5 and 57; stated for one H100)", ""] + targets(results)
  lines += ["", f"TaMeSo-bot on the real robot (seed 001): {100 * SEED_001_REAL['seen']:.1f}% seen "
            f"(Table 1), {100 * SEED_001_REAL['unseen']:.1f}% unseen (Table 3).", ""]
  if curves:
    lines.append("![learning curves](learning_curves.png)")
  lines += ["![success by condition](success_by_condition.png)", "", video_line, ""]
  write_text(os.path.join(workdir, "report.md"), "\n".join(lines))
