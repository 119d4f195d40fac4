"""train.exploratory's report: the validation MSE of every run laid out as seed 002's Table I
(models x motions), Table II (ablations) and Fig. 6 (the Conv3D kernel's receptive field),
each beside the seed's numbers, with a computed verdict on each ordering the seed reports.
A cell no run measured reads "not measured", and so does every verdict that needs it.

Writes report.md, results.json, tables.png and fig6.png into the job's workdir.
"""

import math
import os

import numpy as np
from ml_collections import config_dict
from scipy import stats

from core import files
from tasks import exploratory_estimation as estimation

NOT_MEASURED = "not measured"
# seed 002, Table I: validation MSE (mm^2) per motion and model
SEED_TABLE_I = {"press": {"cnn_lstm": 7.394, "cnn_lstm_ae": 6.793, "conv3d_ts": 5.998},
                "press_tilt": {"cnn_lstm": 6.099, "cnn_lstm_ae": 5.966, "conv3d_ts": 4.1}}
# seed 002, Table II (the proposed motion)
SEED_TABLE_II = {"conv3d": 6.014, "conv3d_temporal": 4.246, "conv3d_spatial": 4.184,
                 "conv3d_ts": 4.1}
# seed 002, Fig. 6 is a plot; its text gives one point, the best: 4.1 at (d, h, w) = (150, 4, 6)
SEED_FIG6 = {"kernel": (150, 4, 6), "val_mse": 4.1, "best_depth": 150}
LABELS = {"cnn_lstm": "CNN-LSTM", "cnn_lstm_ae": "CNN-LSTM-AE", "conv3d_ts": "Conv3D-TS",
          "conv3d": "Conv3D", "conv3d_temporal": "Conv3D-temporal transformer",
          "conv3d_spatial": "Conv3D-spatial transformer"}
MOTION_LABELS = {"press": "parallel pressing motion", "press_tilt": "proposed motion"}
TABLE_I_ROWS = ("press", "press_tilt")   # the seed's order


def tables(config: config_dict.ConfigDict, results: dict[str, dict]) -> dict:
  """The runs' best validation MSE (mm^2; None where no run measured it) as Table I
  {motion: {model: mse}}, Table II {model: mse} on `config.motion`, and Fig. 6: "area"
  [(h, w, mse)] at the default d, "depth" [(d, mse)] at the default (h, w)."""
  kernel = estimation.default_kernel(config.model_overrides)

  def mse(model, motion, k=kernel):
    spec = estimation.RunSpec(model, motion, k if model in estimation.CONV3D_MODELS else None)
    run = results.get(spec.name)
    return None if run is None or run["val_mse"] is None else float(run["val_mse"])

  d, h, w = kernel
  return {
      "kernel": list(kernel), "motion": config.motion,
      "table1": {motion: {m: mse(m, motion) for m in estimation.TABLE_I_MODELS}
                 for motion in estimation.MOTIONS},
      "table2": {m: mse(m, config.motion) for m in estimation.TABLE_II_MODELS},
      "fig6": {"area": [(hi, wi, mse(estimation.PROPOSAL, config.motion, (d, hi, wi)))
                        for hi in config.fig6.heights for wi in config.fig6.widths],
               "depth": [(di, mse(estimation.PROPOSAL, config.motion, (di, h, w)))
                         for di in config.fig6.depths]},
  }


def _value(v: float | None) -> str:
  return NOT_MEASURED if v is None else f"{v:.3f}"


def below(values: dict, first: str, others: tuple[str, ...], labels: dict,
          strict: bool = True) -> str:
  """Whether values[first] is below (strict) or at most (not strict) each of `others`:
  "holds", "does not hold: ..." naming each that fails, or "not measured"."""
  if any(values.get(k) is None for k in (first,) + others):
    return NOT_MEASURED
  a = values[first]
  fails = [k for k in others if not (a < values[k] if strict else a <= values[k])]
  if not fails:
    return "holds"
  return "does not hold: " + "; ".join(
      f"{labels[first]} {a:.3f} is {'not below' if strict else 'above'} {labels[k]} "
      f"{values[k]:.3f} mm^2" for k in fails)


def area_verdict(area: list[tuple[int, int, float | None]]) -> str:
  """Whether the loss falls as the receptive area h*w grows (Spearman's rho < 0 over the
  measured kernels)."""
  points = [(h * w, v) for h, w, v in area if v is not None]
  if len(points) < 3 or len({a for a, _ in points}) < 2:
    return f"{NOT_MEASURED} ({len(points)} kernels measured; needs 3 of 2 areas or more)"
  areas, losses = zip(*points)
  rho = float(stats.spearmanr(areas, losses).statistic)
  if math.isnan(rho):
    return f"does not hold: the loss is the same for every h*w ({len(points)} kernels)"
  if rho < 0:
    return f"holds (Spearman rho = {rho:+.2f} over {len(points)} kernels)"
  return (f"does not hold: Spearman rho = {rho:+.2f} over {len(points)} kernels, the loss "
          "does not fall as h*w grows")


def _best_depth(depth: list[tuple[int, float | None]]) -> tuple[int, float] | None:
  measured = [(d, v) for d, v in depth if v is not None]
  return min(measured, key=lambda p: p[1]) if measured else None


def inner_depth_verdict(depth: list[tuple[int, float | None]]) -> str:
  """Whether the best d lies inside the sweep (seed: the loss falls as d grows, up to an
  optimum at 150), not at its smallest or largest d."""
  measured = [d for d, v in depth if v is not None]
  if len(measured) < 3:
    return f"{NOT_MEASURED} ({len(measured)} depths measured; needs 3)"
  best, loss = _best_depth(depth)
  if min(measured) < best < max(measured):
    return f"holds (best d = {best}, {loss:.3f} mm^2)"
  end = "smallest" if best == min(measured) else "largest"
  return f"does not hold: the best d = {best} ({loss:.3f} mm^2) is the {end} swept"


def seed_depth_verdict(depth: list[tuple[int, float | None]]) -> str:
  """Whether the best d is the seed's, 150."""
  want = SEED_FIG6["best_depth"]
  at = dict(depth).get(want)
  if at is None:
    return f"{NOT_MEASURED} (d = {want} was not measured)"
  best, loss = _best_depth(depth)
  if best == want:
    return f"holds ({loss:.3f} mm^2)"
  return f"does not hold: the best d is {best} ({loss:.3f} mm^2; {at:.3f} at d = {want})"


def orderings(t: dict) -> list[tuple[str, str]]:
  """(the seed's ordering, verdict) for each ordering of Tables I, II and Fig. 6 that
  seed 002 reports, from `tables`' output."""
  table1, table2 = t["table1"], t["table2"]
  out = []
  for motion in TABLE_I_ROWS:
    out.append((f"Table I: Conv3D-TS is below both CNN-LSTM baselines "
                f"({MOTION_LABELS[motion]})",
                below(table1[motion], "conv3d_ts", ("cnn_lstm", "cnn_lstm_ae"), LABELS)))
  for motion in TABLE_I_ROWS:
    out.append((f"Table I: the autoencoder helps, CNN-LSTM-AE below CNN-LSTM "
                f"({MOTION_LABELS[motion]})",
                below(table1[motion], "cnn_lstm_ae", ("cnn_lstm",), LABELS)))
  for model in estimation.TABLE_I_MODELS:
    by_motion = {m: table1[m][model] for m in estimation.MOTIONS}
    out.append((f"Table I: the proposed motion is below parallel pressing ({LABELS[model]})",
                below(by_motion, "press_tilt", ("press",), MOTION_LABELS)))
  out.append(("Table II: the full Conv3D-TS is at or below every ablation",
              below(table2, "conv3d_ts", ("conv3d", "conv3d_temporal", "conv3d_spatial"),
                    LABELS, strict=False)))
  for single in ("conv3d_temporal", "conv3d_spatial"):
    out.append((f"Table II: {LABELS[single]} is below Conv3D alone",
                below(table2, single, ("conv3d",), LABELS)))
  out.append(("Fig. 6: the loss falls as the receptive area h*w grows",
              area_verdict(t["fig6"]["area"])))
  out.append(("Fig. 6: the best depth d lies inside the sweep", inner_depth_verdict(
      t["fig6"]["depth"])))
  out.append(("Fig. 6: the best depth is d = 150", seed_depth_verdict(t["fig6"]["depth"])))
  return out


def _save(fig, path: str) -> None:
  import matplotlib.pyplot as plt
  fig.tight_layout()
  with files.atomic_path(path) as tmp:
    fig.savefig(tmp, dpi=100, format="png")
  plt.close(fig)


def _bars(ax, groups: list[str], series: dict[str, list], seed: dict[str, list], title: str):
  """Bars of `series` (label -> a value or None per group) with the seed's as markers."""
  width = 0.8 / max(len(series), 1)
  for j, (label, values) in enumerate(series.items()):
    x = np.arange(len(groups)) + (j - (len(series) - 1) / 2) * width
    ours = [(xi, v) for xi, v in zip(x, values) if v is not None]
    if ours:
      ax.bar(*zip(*ours), width, label=label)
    for xi, v in zip(x, values):
      if v is None:
        ax.text(xi, 0, NOT_MEASURED, rotation=90, ha="center", va="bottom", fontsize=7)
    theirs = [(xi, v) for xi, v in zip(x, seed[label]) if v is not None]
    if theirs:
      ax.plot(*zip(*theirs), "k_", markersize=14, markeredgewidth=2,
              label="seed 002" if j == 0 else None)
  ax.set_xticks(np.arange(len(groups)), groups, rotation=15, fontsize=8)
  ax.set_ylabel("validation MSE (mm$^2$)")
  ax.set_title(title)
  ax.legend(fontsize=8)


def plot_tables(t: dict, path: str) -> None:
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  fig, (one, two) = plt.subplots(1, 2, figsize=(12, 4.5))
  models = estimation.TABLE_I_MODELS
  _bars(one, [LABELS[m] for m in models],
        {MOTION_LABELS[mo]: [t["table1"][mo][m] for m in models] for mo in estimation.MOTIONS},
        {MOTION_LABELS[mo]: [SEED_TABLE_I[mo][m] for m in models] for mo in estimation.MOTIONS},
        "Table I: models x motions")
  ablations = estimation.TABLE_II_MODELS
  _bars(two, [LABELS[m] for m in ablations], {"ours": [t["table2"][m] for m in ablations]},
        {"ours": [SEED_TABLE_II[m] for m in ablations]},
        f"Table II: ablations ({MOTION_LABELS[t['motion']]})")
  _save(fig, path)


def plot_fig6(t: dict, path: str) -> None:
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  d, h, w = t["kernel"]
  fig, (area, depth) = plt.subplots(1, 2, figsize=(11, 4.5))
  measured = [(hi, wi, v) for hi, wi, v in t["fig6"]["area"] if v is not None]
  missing = [(hi, wi) for hi, wi, v in t["fig6"]["area"] if v is None]
  if measured:
    hs, ws, losses = zip(*measured)
    points = area.scatter(hs, ws, c=losses, s=200, cmap="coolwarm")   # cooler: smaller loss
    fig.colorbar(points, ax=area, label="validation MSE (mm$^2$)")
  if missing:
    area.scatter(*zip(*missing), s=120, marker="x", color="grey", label=NOT_MEASURED)
    area.legend(fontsize=8)
  area.set_xticks(sorted({hi for hi, _, _ in t["fig6"]["area"]}))
  area.set_yticks(sorted({wi for _, wi, _ in t["fig6"]["area"]}))
  area.set_xlabel("kernel height h (taxel rows)")
  area.set_ylabel("kernel width w (taxel columns)")
  area.set_title(f"Fig. 6 left: receptive area at d = {d}")
  swept = [(di, v) for di, v in t["fig6"]["depth"] if v is not None]
  if swept:
    depth.plot(*zip(*swept), "o-", label="ours")
    depth.legend(fontsize=8)
  depths = [di for di, _ in t["fig6"]["depth"]]
  seed_d = SEED_FIG6["best_depth"]
  if depths and min(depths) <= seed_d <= max(depths):
    depth.plot([seed_d], [SEED_FIG6["val_mse"]], "k*", markersize=12, label="seed 002 (its best)")
  else:
    depth.text(0.02, 0.97, f"seed 002's best, {SEED_FIG6['val_mse']} at d = {seed_d}, lies "
               "outside this sweep", transform=depth.transAxes, fontsize=8, va="top")
  depth.set_xticks(depths)
  for di, v in t["fig6"]["depth"]:
    if v is None:
      depth.axvline(di, color="grey", linestyle=":", linewidth=1)
  depth.set_xlabel("kernel depth d (time steps)")
  depth.set_ylabel("validation MSE (mm$^2$)")
  depth.set_title(f"Fig. 6 right: depth at (h, w) = ({h}, {w}); dotted: {NOT_MEASURED}")
  _save(fig, path)


def _cell(v: float | None, seed: float | None) -> str:
  return _value(v) + ("" if seed is None else f" (seed {seed:g})")


def _markdown(config: config_dict.ConfigDict, t: dict, verdicts, results: dict) -> list[str]:
  d, h, w = t["kernel"]
  models, ablations = estimation.TABLE_I_MODELS, estimation.TABLE_II_MODELS
  lines = [
      "# Seed 002 offline studies: insertion-error estimators (Tables I, II, Fig. 6)", "",
      f"Best validation MSE (mm^2, mean over dY and dZ) of each run on {config.data_dir}: "
      f"{config.steps} Adam steps at lr {config.learning_rate}, batch "
      f"{'/'.join(str(b) for b in sorted({r['batch_size'] for r in results.values()}))}, "
      f"{100 * (1 - config.validation_fraction):.0f}/{100 * config.validation_fraction:.0f} "
      f"split by shape, seed {config.seed}; the seed's real-robot numbers beside them. One "
      "training seed per cell: a difference smaller than the spread between training seeds "
      "is not resolved here.", "",
      "## Table I: models x motions", "",
      "| Validation MSE (mm^2) | " + " | ".join(LABELS[m] for m in models) + " |",
      "|---" * (1 + len(models)) + "|"]
  for motion in TABLE_I_ROWS:
    lines.append(f"| {MOTION_LABELS[motion]} | " + " | ".join(
        _cell(t["table1"][motion][m], SEED_TABLE_I[motion][m]) for m in models) + " |")
  baseline = {r["motion"]: r["mean_offset_mse"] for r in results.values()}
  if baseline:
    lines += ["", "An estimator that learnt nothing from the clips, predicting the training "
              "offsets' mean, scores " + ", ".join(
                  f"{v:.3f} ({MOTION_LABELS[m]})" for m, v in sorted(baseline.items())) +
              " mm^2 (seed 002's offsets, 3-10 mm in 36 directions, give about 23 for r "
              "uniform in that range)."]
  lines += ["", f"## Table II: ablations ({MOTION_LABELS[t['motion']]}, kernel {d}x{h}x{w})",
            "", "| | " + " | ".join(LABELS[m] if m != "conv3d_ts" else "Proposal (Conv3D-TS)"
                                    for m in ablations) + " |",
            "|---" * (1 + len(ablations)) + "|",
            "| Validation MSE (mm^2) | " + " | ".join(
                _cell(t["table2"][m], SEED_TABLE_II[m]) for m in ablations) + " |",
            "", f"## Fig. 6: receptive field ({MOTION_LABELS[t['motion']]})", "",
            f"Left, h x w at d = {d} (rows h, columns w). The seed gives Fig. 6 as a plot; its "
            f"text's one number is {SEED_FIG6['val_mse']} at (d, h, w) = (150, 4, 6).", ""]
  widths = list(config.fig6.widths)
  grid = {(hi, wi): v for hi, wi, v in t["fig6"]["area"]}
  lines += ["| h \\ w | " + " | ".join(map(str, widths)) + " |", "|---" * (1 + len(widths)) + "|"]
  lines += [f"| {hi} | " + " | ".join(_value(grid[(hi, wi)]) for wi in widths) + " |"
            for hi in config.fig6.heights]
  lines += ["", f"Right, d at (h, w) = ({h}, {w}):", "", "| d | Validation MSE (mm^2) |",
            "|---|---|"]
  lines += [f"| {di} | " + _cell(v, SEED_FIG6["val_mse"] if di == SEED_FIG6["best_depth"]
                                 and (h, w) == SEED_FIG6["kernel"][1:] else None) + " |"
            for di, v in t["fig6"]["depth"]]
  lines += ["", "## The seed's orderings", ""]
  lines += [f"- {text}: **{verdict}**" for text, verdict in verdicts]
  lines += ["", "![Tables I and II](tables.png)", "", "![Fig. 6](fig6.png)", "",
            "## Every run", "",
            "| Run | Best val MSE | Best step | Final val MSE | Mean-offset MSE | Steps | "
            "Train / val clips | Training s |", "|---" * 8 + "|"]
  for name, r in results.items():
    lines.append(f"| {name} | {_value(r['val_mse'])} | {r['best_step']} | "
                 f"{_value(r['final_val_mse'])} | {r['mean_offset_mse']:.3f} | {r['step']} | "
                 f"{r['train_samples']} / {r['val_samples']} | "
                 f"{r.get('train_seconds', r['seconds']):.0f} |")
  devices = sorted({r["device"] for r in results.values()})
  lines += ["", f"Device: {', '.join(devices) or 'none'}. Seconds: the invocation that "
            "finished each run (a resumed run counts only its last part)."]
  return lines


def write_report(config: config_dict.ConfigDict, results: dict[str, dict]) -> str:
  """workdir/report.md, results.json, tables.png and fig6.png of `results` (run name ->
  train.exploratory's final metrics); returns report.md's path."""
  os.makedirs(config.workdir, exist_ok=True)
  t = tables(config, results)
  verdicts = orderings(t)
  files.write_json(os.path.join(config.workdir, "results.json"), {
      **t, "runs": results, "orderings": [{"ordering": o, "verdict": v} for o, v in verdicts],
      "seed": {"table1": SEED_TABLE_I, "table2": SEED_TABLE_II, "fig6": SEED_FIG6},
      "config": config.to_dict()}, indent=2, default=list)
  plot_tables(t, os.path.join(config.workdir, "tables.png"))
  plot_fig6(t, os.path.join(config.workdir, "fig6.png"))
  path = os.path.join(config.workdir, "report.md")
  files.write_text(path, "\n".join(_markdown(config, t, verdicts, results)) + "\n")
  return path
