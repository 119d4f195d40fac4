"""report.md of `train.eval_retrieval`: the seeds' tables (seed 001 Tables 5-7, seed 000
Tables 1-2) with the simulation's numbers beside them, a computed sentence per table on
whether the seed's ordering holds, and the CDF plots of Table 5."""

import os

import numpy as np

from train.retrieval_evaluation import MIMICTOUCH_VARIANTS, MODES

# The seeds' numbers (seed 001 Tables 5-7; seed 000 Tables 1-2).
SEED_TABLE5 = {
    "naive": {"position": dict(rmse=8.055, std=6.776, p50=10.975, p95=24.648),
              "rotation": dict(rmse=0.837, std=0.442, p50=0.612, p95=1.622)},
    "no_masking": {"position": dict(rmse=6.536, std=6.036, p50=8.312, p95=21.506),
                   "rotation": dict(rmse=0.644, std=0.331, p50=0.485, p95=1.190)},
    "full": {"position": dict(rmse=6.025, std=5.456, p50=7.803, p95=19.732),
             "rotation": dict(rmse=0.629, std=0.309, p50=0.486, p95=1.109)},
}
SEED_TABLE6 = {"no_context": (7.53, 0.722), "no_ft": (6.29, 0.647), "no_arm": (5.95, 0.623),
               "no_grip": (5.90, 0.664), "full": (6.025, 0.629)}   # full: Table 5
SEED_TABLE7 = {
    "window_5": {"position": dict(rmse=5.984, std=5.402, p50=7.673, p95=19.479),
                 "rotation": dict(rmse=0.672, std=0.348, p50=0.497, p95=1.244)},
    "window_10": {"position": dict(rmse=5.992, std=5.431, p50=7.673, p95=19.576),
                  "rotation": dict(rmse=0.635, std=0.318, p50=0.482, p95=1.119)},
    "full": SEED_TABLE5["full"],
    "window_20": {"position": dict(rmse=6.129, std=5.506, p50=7.946, p95=19.568),
                  "rotation": dict(rmse=0.614, std=0.306, p50=0.468, p95=1.090)},
}
SEED_TABLE1 = {"desired": 0.14, "current": 0.21, "current_noise": 0.26}
SEED_TABLE2 = {"pose_only": 0.62, "tactile": 0.38, "audio": 0.48, "tactile_audio": 0.26}

LABELS = {"naive": "Naive state-action concatenation", "no_masking": "Ours (w/o masking)",
          "full": "Ours (full)", "no_context": "No auxiliary context", "no_ft": "w/o force/torque",
          "no_arm": "w/o arm pose", "no_grip": "w/o gripper pose", "window_5": "H = 5",
          "window_10": "H = 10", "window_20": "H = 20", "desired": "Desired states",
          "current": "Current states", "current_noise": "Current states + noise",
          "pose_only": "MimicTouch w/o T & A", "tactile": "MimicTouch (T)",
          "audio": "MimicTouch (A)", "tactile_audio": "MimicTouch (T + A)"}


def ordering_verdict(metric: str, seed: dict, sim: dict, tolerance: float = 1e-6) -> str:
  """One sentence: does the simulation order the variants (lower is better) as the seed
  does? Compared pair by pair over the variants present in both; values within
  `tolerance` (relative, plus 1e-12 absolute) are ties."""
  names = [n for n in seed if n in sim]
  if len(names) < 2:
    return (f"{metric}: fewer than two of the seed's variants were run, so there is no "
            "ordering to compare.")
  def chain(values):
    return " < ".join(f"{LABELS.get(n, n)} ({values[n]:.4g})"
                      for n in sorted(names, key=lambda n: values[n]))
  agree = tie = total = 0
  for i, a in enumerate(names):
    for b in names[i + 1:]:
      if seed[a] == seed[b]:
        continue
      lo, hi = (a, b) if seed[a] < seed[b] else (b, a)
      total += 1
      if abs(sim[lo] - sim[hi]) <= tolerance * max(abs(sim[lo]), abs(sim[hi])) + 1e-12:
        tie += 1
      elif sim[lo] < sim[hi]:
        agree += 1
  if tie == total:
    return (f"{metric}: every variant ties in simulation ({chain(sim)}), so the seed's ordering "
            f"({chain(seed)}) cannot be tested here.")
  verdict = ("holds" if agree == total else
             "holds except for ties" if agree + tie == total else "does not hold")
  ties = f", {tie} tied" if tie else ""
  return (f"{metric}: the seed orders {chain(seed)}; simulation gives {chain(sim)}. The seed's "
          f"ordering {verdict} in simulation ({agree} of {total} pairs in the seed's order{ties}).")


REFERENCE_LABELS = {"mean_action": "the database's mean action",
                    "previous_action": "the query's previous action (a_t = a_{t-1})"}


def reference_sentence(sim: dict[str, float], references: dict[str, float]) -> str:
  """One sentence on the variants' position RMSEs `sim` against predictions that use no
  retrieval (`references`: mean_action, previous_action RMSEs)."""
  mean, previous = references["mean_action"], references["previous_action"]
  best = min(sim, key=sim.get)
  beat = [n for n in sim if sim[n] < mean]
  if not beat:
    text = (f"No variant predicts the recorded action better than the database's mean action "
            f"({mean:.3f} mm; the best variant, {LABELS.get(best, best)}, {sim[best]:.3f} mm). "
            "k = 1 retrieval copies one neighbour's action with its noise, so it loses to the "
            "mean when the part of the next action that the window cannot predict outweighs "
            "the part it can. On these demonstrations the variants' differences are therefore "
            "not evidence about the encoders.")
  else:
    text = (f"{len(beat)} of {len(sim)} variants predict the recorded action better than the "
            f"database's mean action ({mean:.3f} mm): "
            + ", ".join(f"{LABELS.get(n, n)} ({sim[n]:.3f})" for n in sorted(beat, key=sim.get))
            + ".")
  if previous < sim[best]:
    text += (f" Repeating the query's previous action gives {previous:.3f} mm, below every "
             "variant: the demonstrator's actions are more predictable from its last action "
             "than from the sensed state.")
  else:
    text += (f" Repeating the query's previous action gives {previous:.3f} mm, above the best "
             "variant.")
  return text


def _fmt(x, digits=3):
  return "-" if x is None else f"{x:.{digits}f}"


def _error_table(rows: list[str], variants: dict, seed: dict, quantity: str, unit: str,
                 label) -> list[str]:
  key = f"{quantity}_{unit}"
  lines = [f"| {label} | RMSE ± std (sim) | RMSE ± std (seed) | p50 (sim) | p50 (seed) | "
           "p95 (sim) | p95 (seed) |", "|---|---|---|---|---|---|---|"]
  digits = 3 if quantity == "position" else 4
  for name in rows:
    s = variants[name][key]
    p = seed.get(name, {}).get(quantity)
    lines.append(f"| {LABELS[name]} | {_fmt(s['rmse'], digits)} ± {_fmt(s['std'], digits)} | "
                 + (f"{p['rmse']:.3f} ± {p['std']:.3f}" if p else "-")
                 + f" | {_fmt(s['p50'], digits)} | {_fmt(p['p50'] if p else None)} | "
                 f"{_fmt(s['p95'], digits)} | {_fmt(p['p95'] if p else None)} |")
  return lines


def build_report(results: dict) -> str:
  """report.md: the seeds' tables with simulation numbers beside them, and a sentence per
  table on whether the seed's ordering holds, computed from the numbers."""
  lines = ["# Offline retrieval evaluation", "",
           f"Run on {results['device']} in {results['seconds']:.0f} s. Simulation numbers come "
           "from this run; seed numbers are copied from the papers (seed 001 Tables 5-7, seed 000 "
           "Tables 1-2). Lower is better everywhere.", ""]
  if results.get("unfinished"):
    lines += [f"**Unfinished run**: {results['unfinished']}. The tables hold the variants that "
              "finished.", ""]
  verdicts = results.setdefault("verdicts", {})
  t = results.get("tameso")
  if t:
    v = t["variants"]
    lines += ["## TaMeSo-bot (seed 001)", "",
              f"Data: {t['demonstrations']}." if "demonstrations" in t else "",
              f"{t['database_episodes']} database / {t['query_episodes']} query episodes (80/20 "
              "by episode, as `train.masked_encoder` splits them); every step of the query "
              "episodes is a query (histories before step 0 repeat step 0 with zero actions); "
              "k = 1. Error: L2 distance of retrieved and recorded action, in mm "
              f"({t['action_scale']['position_m'] * 1e3:g} mm per action unit) and degrees "
              f"({np.degrees(t['action_scale']['rotation_rad']):.4g} deg per unit).", ""]
    if not t["rotation_commanded"]:
      lines += ["The demonstrator commands no rotation (every recorded action[3:] is 0), so "
                "every rotation error is 0 by construction and the rotation columns cannot rank "
                "the variants.", ""]
    trained = [n for n in v if v[n]["training"]]
    if trained:
      lines += ["Final training losses: " + "; ".join(
          f"{n} train {_fmt(v[n]['training']['train_loss'], 4)}, "
          f"val {_fmt(v[n]['training']['val_loss'], 4)}" for n in trained)
          + ". The w/o-masking autoencoder reconstructs every token from an unmasked input (a "
          "mask ratio of 0 alone would reconstruct nothing).", ""]
    for table, rows, seed in (("5", ["naive", "no_masking", "full"], SEED_TABLE5),
                              ("7", ["window_5", "window_10", "full", "window_20"], SEED_TABLE7)):
      rows = [r for r in rows if r in v]
      if not rows:
        continue
      label = "Method" if table == "5" else "Window (full = H 15)"
      lines += [f"### Table {table}", "", "Δ position error [mm]", ""]
      lines += _error_table(rows, v, seed, "position", "mm", label)
      lines += ["", "Δ rotation error [deg]", ""]
      lines += _error_table(rows, v, seed, "rotation", "deg", label)
      lines.append("")
      for quantity, unit in (("position", "mm"), ("rotation", "deg")):
        sentence = ordering_verdict(
            f"Table {table} {quantity} RMSE", {n: seed[n][quantity]["rmse"] for n in rows},
            {n: v[n][f"{quantity}_{unit}"]["rmse"] for n in rows})
        verdicts[f"table{table}_{quantity}"] = sentence
        lines += [sentence, ""]
      if table == "5":
        lines += ["CDFs: `cdf_position.png`, `cdf_rotation.png`.", ""]
        refs = t.get("references")
        if refs:
          lines += ["Predictions without retrieval, on the same query steps:", "",
                    "| Reference | Position RMSE [mm] (sim) |", "|---|---|"]
          lines += [f"| {REFERENCE_LABELS[r]} | {refs[r]['position_mm']['rmse']:.3f} |"
                    for r in REFERENCE_LABELS]
          sentence = reference_sentence({n: v[n]["position_mm"]["rmse"] for n in v},
                                        {r: refs[r]["position_mm"]["rmse"] for r in refs})
          verdicts["table5_references"] = sentence
          lines += ["", sentence, ""]
    rows = [r for r in ("no_context", "no_ft", "no_arm", "no_grip", "full") if r in v]
    if rows:
      lines += ["### Table 6", "", "| Input contexts | w_ft | w_arm | w_grip | "
                "Position RMSE [mm] (sim) | (seed) | Rotation RMSE [deg] (sim) | (seed) |",
                "|---|---|---|---|---|---|---|---|"]
      for n in rows:
        w = v[n]["weights"]
        lines.append(f"| {LABELS[n]} | {w[0]:g} | {w[1]:g} | {w[2]:g} | "
                     f"{v[n]['position_mm']['rmse']:.3f} | {SEED_TABLE6[n][0]:.3f} | "
                     f"{v[n]['rotation_deg']['rmse']:.4f} | {SEED_TABLE6[n][1]:.3f} |")
      lines.append("")
      for i, (quantity, unit) in enumerate((("position", "mm"), ("rotation", "deg"))):
        sentence = ordering_verdict(f"Table 6 {quantity} RMSE",
                                    {n: SEED_TABLE6[n][i] for n in rows},
                                    {n: v[n][f"{quantity}_{unit}"]["rmse"] for n in rows})
        verdicts[f"table6_{quantity}"] = sentence
        lines += [sentence, ""]
  m = results.get("mimictouch")
  if m:
    e = m["evaluations"]
    lines += ["## MimicTouch (seed 000)", "",
              f"Data: {m['demonstrations']}." if "demonstrations" in m else "",
              f"{m['database_episodes']} database episodes, {m['test_sequences']} unseen test "
              "sequences. VINN (k = 5) over per-input normalised (max pairwise distance 1) BYOL "
              "tactile, BYOL-A audio and pose inputs. \"Current states\": the pose the hand "
              "reaches when the generated actions replace the recorded ones, with the recorded "
              "sensors. Noise (appendix H): ±3 cm on the pose, N(0, 100) on image pixels, "
              "N(0, 0.4) on audio mapped to [0, 1], as observation noise. MSE: per-step squared "
              "error of "
              "actions normalised by the database's RMS translation and rotation lengths, "
              "averaged over steps, then mean ± std over sequences.", ""]
    lines += [f"Note: {n}." for n in m["notes"]] + ([""] if m["notes"] else [])
    rows = [mode for mode in MODES if f"tactile_audio/{mode}" in e]
    if rows:
      lines += ["### Table 1 (T + A)", "", "| States | Noise | MSE (sim) | MSE (seed) |",
                "|---|---|---|---|"]
      for mode in rows:
        r = e[f"tactile_audio/{mode}"]
        lines.append(f"| {LABELS[mode]} | {'yes' if MODES[mode][1] else 'no'} | "
                     f"{r['mse_mean']:.4f} ± {r['mse_std']:.4f} | {SEED_TABLE1[mode]:.2f} |")
      sentence = ordering_verdict("Table 1 MSE", {mode: SEED_TABLE1[mode] for mode in rows},
                                  {mode: e[f"tactile_audio/{mode}"]["mse_mean"] for mode in rows})
      verdicts["table1"] = sentence
      lines += ["", sentence, ""]
    rows = [n for n in MIMICTOUCH_VARIANTS if f"{n}/current_noise" in e]
    if rows:
      lines += ["### Table 2 (current states + noise)", "", "| Model | MSE (sim) | MSE (seed) |",
                "|---|---|---|"]
      for n in rows:
        r = e[f"{n}/current_noise"]
        lines.append(f"| {LABELS[n]} | {r['mse_mean']:.4f} ± {r['mse_std']:.4f} | "
                     f"{SEED_TABLE2[n]:.2f} |")
      sentence = ordering_verdict("Table 2 MSE", {n: SEED_TABLE2[n] for n in rows},
                                  {n: e[f"{n}/current_noise"]["mse_mean"] for n in rows})
      verdicts["table2"] = sentence
      lines += ["", sentence, ""]
  lines += ["## Stage times", "", "| stage | seconds |", "|---|---|"]
  lines += [f"| {k} | {s:.1f} |" for k, s in results["stages"].items()]
  return "\n".join(lines) + "\n"


def plot_cdfs(errors: dict, workdir: str) -> list[str]:
  """cdf_position.png and cdf_rotation.png of Table 5's variants (seed 001, Figure 4)."""
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  paths = []
  for j, (quantity, unit) in enumerate((("position", "mm"), ("rotation", "deg"))):
    fig, ax = plt.subplots(figsize=(5, 4))
    for name, marker in zip(("naive", "no_masking", "full"), ("o", "s", "^")):
      if name in errors:
        x = np.sort(errors[name][j])
        y = np.arange(1, len(x) + 1) / len(x)
        ax.plot(x, y, marker=marker, markevery=max(1, len(x) // 10), label=LABELS[name])
    ax.set_xlabel(f"Δ {quantity} error [{unit}]")
    ax.set_ylabel("cumulative fraction of query steps")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path = os.path.join(workdir, f"cdf_{quantity}.png")
    fig.savefig(path, dpi=100)
    plt.close(fig)
    paths.append(path)
  return paths

