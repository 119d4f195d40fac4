"""train.vttb's report: seed 004's Fig. 5 (A: modality ablations, B: baselines), Table I
(unseen parts) and Fig. 7 (force traces) in simulation, each beside the seed's numbers,
with computed verdicts on the issue's targets and the seed's orderings.

A model's evaluation summary (tasks.vttb.summarise) holds, per body part, the Completed,
Partially bathed and Failed counts with 95% Wilson intervals, the contact force's mean,
99th percentile and maximum over the live in-contact steps, and its trace (mean and std
over episodes, per step).
"""

import os

import numpy as np

from core import files

ABLATIONS = ("vttb", "no_tactile", "no_depth")          # Fig. 5 (A)
BASELINES = ("vttb", "bc", "bc_rnn", "bc_vit", "bc_vtt")  # Fig. 5 (B)
LABELS = {"vttb": "VTTB", "no_tactile": "No Tactile", "no_depth": "No Depth", "bc": "BC",
          "bc_rnn": "BC-RNN", "bc_vit": "BC-ViT", "bc_vtt": "BC-VTT"}
OUTCOMES = ("completed", "partial", "failed")
# seed 004, Table I: VTTB on parts unseen in the demonstrations, % of 20 trials
SEED_TABLE_I = {"chest": (80, 10, 10), "waist": (90, 5, 5), "back": (80, 15, 5)}
SEEN_TARGET, UNSEEN_TARGET, FORCE_LIMIT = 0.9, 0.8, 10.0


def _cell(cell: dict) -> str:
  lo, hi = cell["ci95"]
  return f"{100 * cell['rate']:.0f} [{100 * lo:.0f}, {100 * hi:.0f}]"


def verdicts(final: dict[str, dict], seen: tuple[str, ...], unseen: tuple[str, ...]
             ) -> list[tuple[str, str]]:
  """(claim, verdict) for the issue's targets and seed 004's orderings; "not measured"
  where a model or part was not evaluated."""
  out = []
  vttb = final.get("vttb")

  def parts_at(parts, target):
    if vttb is None or not all(p in vttb["parts"] for p in parts) or not parts:
      return "not measured"
    low = [f"{p} {_cell(vttb['parts'][p]['completed'])}%" for p in parts
           if vttb["parts"][p]["completed"]["rate"] < target]
    return "holds" if not low else "does not hold (" + ", ".join(low) + ")"

  out.append((f"VTTB at least {SEEN_TARGET:.0%} Completed on every seen part",
              parts_at(seen, SEEN_TARGET)))
  out.append((f"VTTB at least {UNSEEN_TARGET:.0%} Completed on every unseen part",
              parts_at(unseen, UNSEEN_TARGET)))
  if vttb is None:
    out.append((f"VTTB's mean force at or below {FORCE_LIMIT:g} N", "not measured"))
  else:
    worst = max(vttb["parts"].values(), key=lambda c: c["force_mean"])
    p99 = max(c["force_p99"] for c in vttb["parts"].values())
    out.append((f"VTTB's mean force at or below {FORCE_LIMIT:g} N (every part)",
                ("holds" if worst["force_mean"] <= FORCE_LIMIT else "does not hold")
                + f": highest part mean {worst['force_mean']:.2f} N, 99th percentile "
                  f"{p99:.2f} N"))
  for other in ABLATIONS[1:] + BASELINES[1:]:
    claim = f"VTTB ahead of {LABELS[other]} on Completed (every seen part)"
    if vttb is None or other not in final:
      out.append((claim, "not measured"))
      continue
    behind, separate = [], True
    for part in seen:
      if part not in vttb["parts"] or part not in final[other]["parts"]:
        continue
      a, b = vttb["parts"][part]["completed"], final[other]["parts"][part]["completed"]
      if not a["rate"] > b["rate"]:
        behind.append(part)
      separate &= a["ci95"][0] > b["ci95"][1]
    out.append((claim, "holds" + (" (intervals separate)" if separate else
                                  " (intervals overlap)")
                if not behind else "does not hold (" + ", ".join(behind) + ")"))
  return out


def _plot_fig5(final: dict[str, dict], parts: tuple[str, ...], path: str) -> None:
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  fig, panels = plt.subplots(1, 2, figsize=(13, 4.5), sharey=True)
  colours = {"completed": "tab:green", "partial": "tab:orange", "failed": "tab:red"}
  for panel, (title, names) in zip(panels, (("(A) modalities", ABLATIONS),
                                            ("(B) baselines", BASELINES))):
    names = [n for n in names if n in final]
    if not names:
      panel.set_axis_off()
      continue
    width = 0.8 / len(names)
    for j, name in enumerate(names):
      x = np.arange(len(parts)) + (j - (len(names) - 1) / 2) * width
      bottom = np.zeros(len(parts))
      for outcome in OUTCOMES:
        rate = np.array([100 * final[name]["parts"][p][outcome]["rate"]
                         if p in final[name]["parts"] else np.nan for p in parts])
        panel.bar(x, rate, width * 0.95, bottom=bottom, color=colours[outcome],
                  edgecolor="k", linewidth=0.3, label=outcome if j == 0 else None)
        if outcome == "completed":
          ci = np.array([[100 * final[name]["parts"][p]["completed"]["ci95"][k]
                          if p in final[name]["parts"] else np.nan for p in parts]
                         for k in (0, 1)])
          panel.errorbar(x, rate, yerr=np.clip([rate - ci[0], ci[1] - rate], 0.0, None),
                         fmt="none", ecolor="k",
                         capsize=2, linewidth=0.8)
        bottom = bottom + np.nan_to_num(rate)
      for xi in x:
        panel.text(xi, 101, LABELS[name], rotation=90, fontsize=6, ha="center", va="bottom")
    panel.set_xticks(np.arange(len(parts)), [p.replace("_", " ") for p in parts])
    panel.set_ylim(0, 130)
    panel.set_title(title)
  panels[0].set_ylabel("trials (%): Completed (95% interval), Partial, Failed")
  panels[0].legend(fontsize=8, loc="lower left")
  fig.tight_layout()
  with files.atomic_path(path) as tmp:
    fig.savefig(tmp, dpi=100, format="png")
  plt.close(fig)


def _plot_fig7(summary: dict, ctrl_dt: float, path: str) -> None:
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  traces = summary["force_trace"]
  fig, axes = plt.subplots(1, len(traces), figsize=(3.2 * len(traces), 3), squeeze=False,
                           sharey=True)
  for ax, (part, trace) in zip(axes[0], traces.items()):
    mean, std = np.asarray(trace["mean"]), np.asarray(trace["std"])
    t = np.arange(len(mean)) * ctrl_dt
    ax.plot(t, mean, color="tab:blue")
    ax.fill_between(t, mean - std, mean + std, color="tab:blue", alpha=0.3)
    ax.axhline(FORCE_LIMIT, color="tab:red", linestyle="--", linewidth=0.8)
    ax.set_title(part.replace("_", " "))
    ax.set_xlabel("time (s)")
  axes[0][0].set_ylabel("contact force (N), mean and 1 std")
  fig.tight_layout()
  with files.atomic_path(path) as tmp:
    fig.savefig(tmp, dpi=100, format="png")
  plt.close(fig)


def write_report(workdir: str, final: dict[str, dict], seen: tuple[str, ...],
                 unseen: tuple[str, ...], ctrl_dt: float, trained: dict[str, dict],
                 video: str) -> str:
  """workdir/report.md (+ fig5.png, fig7.png) of the models' final evaluations `final`
  (model -> summary), `trained` (model -> final_metrics) and the video line."""
  os.makedirs(workdir, exist_ok=True)
  path = os.path.join(workdir, "report.md")
  lines = ["# VTTB in simulation (seed 004: Fig. 5, Table I, Fig. 7)", ""]
  if not final:
    files.write_text(path, "\n".join(lines + ["Not evaluated in closed loop "
                                              "(eval_trials = 0).", ""]))
    return path
  parts = tuple(p for p in seen + unseen if any(p in s["parts"] for s in final.values()))
  _plot_fig5(final, tuple(p for p in seen if p in parts), os.path.join(workdir, "fig5.png"))
  trials = {s["parts"][p]["episodes"] for s in final.values() for p in s["parts"]}
  lines += [f"Closed-loop trials per part: {', '.join(map(str, sorted(trials)))} (every pose "
            "of the config, randomised joint angles and start poses); rates in % with 95% "
            "Wilson intervals. The seed gives Fig. 5 as a graph only (VTTB highest on every "
            "part); its Table I numbers are beside ours.", "",
            "## Completed / Partially bathed / Failed, per part", "",
            "| Model | " + " | ".join(p.replace("_", " ") for p in parts) + " |",
            "|---" * (len(parts) + 1) + "|"]
  for name, summary in final.items():
    cells = ["/".join(_cell(summary["parts"][p][o]) for o in OUTCOMES)
             if p in summary["parts"] else "-" for p in parts]
    lines.append(f"| {LABELS.get(name, name)} | " + " | ".join(cells) + " |")
  lines += ["", "![Fig. 5](fig5.png)", ""]
  vttb = final.get("vttb")
  if vttb is not None:
    lines += ["## Table I: VTTB on unseen parts", "",
              "| Part | Completed | Partially bathed | Failed | seed (C / P / F) |",
              "|---|---|---|---|---|"]
    for part in unseen:
      if part in vttb["parts"]:
        cell = vttb["parts"][part]
        seed = "/".join(map(str, SEED_TABLE_I[part])) if part in SEED_TABLE_I else "-"
        lines.append(f"| {part} | " + " | ".join(_cell(cell[o]) for o in OUTCOMES)
                     + f" | {seed} |")
    _plot_fig7(vttb, ctrl_dt, os.path.join(workdir, "fig7.png"))
    lines += ["", "## Fig. 7: VTTB's contact force", "",
              "| Part | mean (N) | 99th percentile (N) | max (N) |", "|---|---|---|---|"]
    lines += [f"| {p} | {c['force_mean']:.2f} | {c['force_p99']:.2f} | {c['force_max']:.2f} |"
              for p, c in vttb["parts"].items()]
    lines += ["", "![Fig. 7](fig7.png)", ""]
  lines += ["## Verdicts", ""]
  lines += [f"- {claim}: **{verdict}**" for claim, verdict in verdicts(final, seen, unseen)]
  lines += ["", video, ""]
  if trained:
    lines.append("Training: " + ", ".join(
        f"{LABELS.get(n, n)} {r['step']} steps in {r.get('train_seconds', r['seconds']):.0f} s of "
        f"training processes (best validation NLL "
        f"{r['best_val_loss']:.3f} at step {r['best_step']})" for n, r in trained.items())
        + f" on {next(iter(trained.values()))['device']}.")
  files.write_text(path, "\n".join(lines) + "\n")
  return path
