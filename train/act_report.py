"""train.act's evaluations and report: subtask success per variant with 95% Wilson
intervals beside seed 003's Tables I and II, whether each of the seed's orderings holds,
a bar plot with the intervals, the training curves, and a video of evaluation episodes."""

import csv
import os

import numpy as np
from ml_collections import config_dict

from core import files
from mjx_tactile.datasets import chunks
from tasks import bimanual_act

EVALUATIONS = "evaluations.json"
VIDEO_QPOS = "video_qpos.npy"

# seed 003, Table I (both tasks) and Table II (zip tie): success % per subtask
SEED_TABLE_I = {
    "ZipTieInsertion": {"act": (80, 30, 5), "act_tactile": (80, 75, 25), "ours": (90, 90, 35)},
    "VelcroFastening": {"act": (90, 45, 30), "act_tactile": (95, 95, 85),
                        "ours": (100, 100, 90)},
}
SEED_TABLE_II = {"ours": (90, 90, 35), "ours_act_te": (80, 75, 15), "wo_edl": (85, 85, 30),
                 "wo_tpe": (70, 60, 10), "wo_tac": (65, 25, 5), "edl_tpe": (90, 40, 15)}


def seed_numbers(task: str) -> dict[str, tuple]:
  """Seed 003's success % per subtask of each variant it reports for `task`."""
  return {**SEED_TABLE_I.get(task, {}), **(SEED_TABLE_II if task == "ZipTieInsertion" else {})}


def read_evaluations(workdir: str) -> dict[int, dict]:
  """{training step: summary} of the evaluations already in `workdir` (none: {})."""
  path = os.path.join(workdir, EVALUATIONS)
  content = files.read_json(path) if os.path.exists(path) else {}
  return {int(step): summary for step, summary in content.items()}


def write_evaluations(run, evaluations: dict[int, dict]) -> None:
  run.write_json(EVALUATIONS, {str(k): v for k, v in sorted(evaluations.items())})


def evaluate(evaluator, params, env, config: config_dict.ConfigDict, workdir: str) -> dict:
  """The summary of `config.eval_episodes` closed-loop episodes; the recorded episodes'
  qpos are kept in `workdir` for the report's video."""
  out, qpos = bimanual_act.evaluate(evaluator, params, config.eval_episodes, config.eval_batch,
                                    config.seed + 1000)
  if qpos is not None:
    with files.atomic_path(os.path.join(workdir, VIDEO_QPOS)) as tmp:
      with open(tmp, "wb") as f:
        np.save(f, np.asarray(qpos))
  return bimanual_act.summarise(out, tuple(env.SUBTASKS))


def _rate(cell: dict) -> str:
  lo, hi = cell["ci95"]
  return f"{100 * cell['rate']:.0f} [{100 * lo:.0f}, {100 * hi:.0f}]"


def format_summary(summary: dict, subtasks) -> str:
  return ", ".join(f"{s} {_rate(summary[s])}%" for s in subtasks) + (
      f" over {summary['episodes']} episodes")


def orderings(task: str, final: dict[str, dict]) -> list[tuple[str, str]]:
  """(the seed's ordering, verdict) for each ordering seed 003 reports: "holds", "does
  not hold", with "(intervals separate)" where the 95% intervals do not overlap, or "not
  measured" where a variant it compares was not run."""
  last = "insert" if task == "ZipTieInsertion" else "fasten"
  checks = [
      ("tactile beats vision-only on Align (ACT with Tactile > ACT)",
       "act_tactile", "act", "align", lambda a, b: a > b),
      (f"ours is at least ACT+tactile on {last.capitalize()} (Ours >= ACT with Tactile)",
       "ours", "act_tactile", last, lambda a, b: a >= b),
      (f"ACT's ensemble with EDL is worse than TPE on {last.capitalize()} "
       "(Ours with ACT's TE < Ours)", "ours_act_te", "ours", last, lambda a, b: a < b),
      ("W/O Tac. fails Align (W/O Tac. < Ours)", "wo_tac", "ours", "align", lambda a, b: a < b),
  ]
  verdicts = []
  for text, first, second, subtask, holds in checks:
    if first not in final or second not in final:
      verdicts.append((text, "not measured"))
      continue
    a, b = final[first][subtask], final[second][subtask]
    apart = a["ci95"][0] > b["ci95"][1] or b["ci95"][0] > a["ci95"][1]
    verdict = "holds" if holds(a["rate"], b["rate"]) else "does not hold"
    verdicts.append((text, verdict + (" (intervals separate)" if apart else "")))
  return verdicts


def _plot(config, final: dict[str, dict], subtasks, path: str, curves: dict) -> None:
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  fig, (bars, losses) = plt.subplots(1, 2, figsize=(12, 4.5))
  names = list(final)
  if not names:
    bars.set_axis_off()
  width = 0.8 / max(len(subtasks), 1)
  seed = seed_numbers(config.task)
  for j, subtask in enumerate(subtasks):
    x = np.arange(len(names)) + (j - (len(subtasks) - 1) / 2) * width
    rate = np.array([100 * final[n][subtask]["rate"] for n in names])
    ci = np.array([[100 * final[n][subtask]["ci95"][0] for n in names],
                   [100 * final[n][subtask]["ci95"][1] for n in names]])
    bars.bar(x, rate, width, yerr=np.clip([rate - ci[0], ci[1] - rate], 0.0, None),
             capsize=3, label=subtask)
    seeded = [(xi, seed[n][j]) for xi, n in zip(x, names) if n in seed]
    if seeded:
      bars.plot(*zip(*seeded), "k_", markersize=12, label="seed 003" if j == 0 else None)
  bars.set_xticks(np.arange(len(names)),
                  [bimanual_act.VARIANTS[n].label for n in names], rotation=20, fontsize=8)
  bars.set_ylabel("success (%), 95% Wilson interval")
  bars.set_ylim(0, 105)
  bars.set_title(f"{config.task}: closed-loop subtask success")
  if names:
    bars.legend(fontsize=8)
  for name, (steps, loss) in curves.items():
    losses.plot(steps, loss, label=bimanual_act.VARIANTS[name].label)
  losses.set_xlabel("training step")
  losses.set_ylabel("validation L1 (uniform over the chunk)")
  losses.set_yscale("log")
  losses.legend(fontsize=8)
  fig.tight_layout()
  with files.atomic_path(path) as tmp:
    fig.savefig(tmp, dpi=100, format="png")
  plt.close(fig)


def _validation_curve(workdir: str) -> tuple[list[int], list[float]]:
  steps, losses = [], []
  with open(os.path.join(workdir, "metrics.csv")) as f:
    for row in csv.DictReader(f):
      if row.get("val_loss"):
        steps.append(int(row["step"]))
        losses.append(float(row["val_loss"]))
  return steps, losses


def render_video(config, workdir: str, path: str, variant: str) -> str:
  """An animated GIF of the evaluation episodes recorded in `workdir`, or why there is
  none."""
  from train import gif
  if gif.disabled():
    return gif.disabled()
  qpos_path = os.path.join(workdir, VIDEO_QPOS)
  if not os.path.exists(qpos_path):
    return "no video: no evaluation episodes were recorded (video_episodes = 0)"
  env = chunks.recorded_env(config.data_dir, config.task)
  qpos = np.load(qpos_path)
  why_not = gif.render_gif(env.mj_model, qpos, path, (config.video.height, config.video.width),
                           ([0.02, 0.0, 0.12], 0.32, 120.0, -20.0), config.video.every,
                           env.config.ctrl_dt)
  return why_not or f"video: {os.path.basename(path)}, {len(qpos)} evaluation episodes of {variant}"


def write_report(config: config_dict.ConfigDict, results: dict[str, dict]) -> str:
  """workdir/report.md (+ report.png, episodes.gif) of the variants' final evaluations."""
  os.makedirs(config.workdir, exist_ok=True)
  workdirs = {n: config.workdir if len(results) == 1 else os.path.join(config.workdir, n)
              for n in results}
  curves = {n: _validation_curve(w) for n, w in workdirs.items()}
  final = {n: r["evaluation"] for n, r in results.items() if r["evaluation"]}
  path = os.path.join(config.workdir, "report.md")
  if not final:
    _plot(config, {}, (), os.path.join(config.workdir, "report.png"), curves)
    files.write_text(path, f"# ACT variants in {config.task}\n\nNot evaluated in closed loop "
                     "(eval_episodes = 0).\n\n![validation loss](report.png)\n")
    return path
  subtasks = tuple(next(iter(final.values()))["subtasks"])
  _plot(config, final, subtasks, os.path.join(config.workdir, "report.png"), curves)
  shown = "ours" if "ours" in results else next(iter(results))
  video = render_video(config, workdirs[shown], os.path.join(config.workdir, "episodes.gif"),
                       bimanual_act.VARIANTS[shown].label)
  seed = seed_numbers(config.task)
  header = " | ".join(f"{s.capitalize()} (ours) | {s.capitalize()} (seed)" for s in subtasks)
  lines = [f"# ACT variants in {config.task} (seed 003, Tables I and II)", "",
           f"Closed-loop success (%) with 95% Wilson intervals over "
           f"{next(iter(final.values()))['episodes']} episodes per variant, after "
           f"{config.steps} training steps on {config.data_dir}; the seed's real-robot "
           "numbers (20 trials each) beside them.", "",
           f"| Variant | EDL | TPE | Tac. | {header} |",
           "|---" * (4 + 2 * len(subtasks)) + "|"]
  for name, summary in final.items():
    v = bimanual_act.VARIANTS[name]
    cells = []
    for j, s in enumerate(subtasks):
      cells += [_rate(summary[s]), str(seed[name][j]) if name in seed else "-"]
    ensemble = {"tpe": "yes", "act": "ACT's TE", "none": "no"}[v.ensemble]
    lines.append(f"| {v.label} | {'yes' if v.chunk_weighting == 'edl' else 'no'} | {ensemble} "
                 f"| {'yes' if v.tactile else 'no'} | " + " | ".join(cells) + " |")
  lines += ["", "## The seed's orderings", ""]
  lines += [f"- {text}: **{verdict}**" for text, verdict in orderings(config.task, final)]
  lines += ["", "![success and validation loss](report.png)", "", video, ""]
  lines += ["Training: " + ", ".join(
      f"{bimanual_act.VARIANTS[n].label} {r['step']} steps in "
      f"{r.get('train_seconds', r['seconds']):.0f} s of training processes"
      for n, r in results.items()) + f" on {next(iter(results.values()))['device']}."]
  files.write_text(path, "\n".join(lines) + "\n")
  return path
