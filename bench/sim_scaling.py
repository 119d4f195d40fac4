"""Physics throughput against the batch size and against the taxels per pad: MJX with the
tactile proxy beside C MuJoCo with its own tactile sensor on all CPU cores (issue 58).

  python -m bench.sim_scaling [--batches 256 1024 4096 8192 16384 32768]
      [--grids 3x3 6x4 12x9 32x24 64x48] [--grid-batch 8192] [--start inserting]
      [--steps 20] [--out bench/results/sim_scaling]

- Against B: the PapillArray scene (3 x 3 taxels a pad), MJX at each B and C MuJoCo with
  B rollouts on every core.
- Against taxels: `grid:COLSxROWS` pads (scenes.layouts; 9 to 3072 taxels in the
  GelSight pad's 16 x 12 mm), both engines at B = --grid-batch.

Both engines step bench.sim's start states. Each figure prints as it comes; <out>.json
and <out>.png (both sweeps, log-log, one line per engine and start state) are rewritten
atomically after each, so a run cut short keeps what it finished.
"""

import argparse
import os
import time

import jax
import mujoco

import mjx_tactile
from bench import sim
from core import files
from mjx_tactile.scenes import layouts

GRID_DEFAULT = ("3x3", "6x4", "12x9", "32x24", "64x48")


def measure(layout: str, batches, starts, steps: int, nthread: int, emit) -> None:
  """Calls emit(point) for each (start state, B) of one pad layout; a point is a dict of
  sweep keys and the two engines' steps/s."""
  env = mjx_tactile.make("PegInsertion", **{"scene.tactile_layout": layout})
  taxels = env.tactile_sensors.num_taxels[0]
  states = sim.start_states(env)
  program = {"physics_tactile": sim.mjx_programs(env, steps)["physics_tactile"]}
  for start in starts:
    data, ctrl = states[start]
    for batch in batches:
      t0 = time.perf_counter()
      t_mjx = sim.bench_mjx(env, program, data, ctrl, batch)["physics_tactile"]
      t_c = sim.bench_c(env, data, ctrl, batch, steps, nthread, sensors_on=True)
      emit({"layout": layout, "taxels_per_pad": int(taxels), "start": start, "batch": batch,
            "contacts": int(data.ncon), "mjx_steps_per_s": batch * steps / t_mjx,
            "c_steps_per_s": batch * steps / t_c, "seconds": time.perf_counter() - t0})


def plot(points: list[dict], batch_layout: str, grid_batch: int, path: str) -> None:
  """Two log-log panels: steps/s against B (batch_layout) and against taxels per pad (at
  grid_batch), MJX solid and C dashed, one colour per start state."""
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  import matplotlib.ticker
  fig, axes = plt.subplots(1, 2, figsize=(11, 4))
  panels = ((axes[0], "batch", lambda p: p["layout"] == batch_layout and p["sweep"] == "batch",
             f"batch size B ({batch_layout} pads)"),
            (axes[1], "taxels_per_pad", lambda p: p["sweep"] == "taxels",
             f"taxels per pad (B = {grid_batch})"))
  starts = list(dict.fromkeys(p["start"] for p in points))
  for ax, key, chosen, label in panels:
    ticks = sorted({p[key] for p in points if chosen(p)})
    if not ticks:   # a sweep not reached (yet)
      ax.set(xlabel=label)
      ax.text(0.5, 0.5, "not measured", ha="center", va="center", transform=ax.transAxes)
      continue
    for colour, start in zip(("C0", "C3", "C2"), starts):
      rows = sorted((p for p in points if chosen(p) and p["start"] == start),
                    key=lambda p: p[key])
      if not rows:
        continue
      x = [p[key] for p in rows]
      ax.plot(x, [p["mjx_steps_per_s"] for p in rows], "-o", color=colour,
              label=f"MJX + tactile, {start}")
      ax.plot(x, [p["c_steps_per_s"] for p in rows], "--s", color=colour,
              label=f"C MuJoCo ({rows[0]['nthread']} threads), {start}")
    ax.set(xscale="log", yscale="log", xlabel=label, ylabel="physics steps/s")
    ax.set_xticks(ticks, [str(t) for t in ticks], fontsize=8)
    ax.xaxis.set_minor_locator(matplotlib.ticker.NullLocator())
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
  fig.suptitle(f"PegInsertion, {points[0]['device']}", fontsize=9)
  fig.tight_layout()
  with files.atomic_path(path) as tmp:
    fig.savefig(tmp, dpi=120, format="png")
  plt.close(fig)


def main(argv=None):
  parser = argparse.ArgumentParser(description=__doc__,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument("--batches", type=int, nargs="+",
                      default=[256, 1024, 4096, 8192, 16384, 32768])
  parser.add_argument("--layout", default="papillarray", help="the pads of the B sweep")
  parser.add_argument("--grids", nargs="*", default=list(GRID_DEFAULT),
                      help="COLSxROWS taxel grids of the taxel sweep (given empty: no taxel sweep)")
  parser.add_argument("--grid-batch", type=int, default=8192)
  parser.add_argument("--start", nargs="+", default=["inserting"],
                      choices=["grasped", "inserting"])
  parser.add_argument("--steps", type=int, default=20, help="physics steps per timing")
  parser.add_argument("--out", default="bench/results/sim_scaling",
                      help="writes OUT.json and OUT.png")
  args = parser.parse_args(argv)
  if min(args.batches + [args.grid_batch]) < 1 or args.steps < 1:
    parser.error("--batches, --grid-batch and --steps must be positive")
  for grid in args.grids:
    layouts.get_layout(f"grid:{grid}")   # a bad grid fails before any timing
  nthread = os.cpu_count()
  device = sim._device()
  print(f"device {device} | {nthread} CPU cores | mujoco {mujoco.__version__} "
        f"jax {jax.__version__}", flush=True)
  points = []

  def emit(sweep):
    def keep(point):
      point.update(sweep=sweep, device=device, nthread=nthread, steps=args.steps)
      points.append(point)
      print(f"[{sweep}] {point['layout']} ({point['taxels_per_pad']} taxels/pad), "
            f"{point['start']} ({point['contacts']} contacts), B={point['batch']}: MJX + tactile "
            f"{point['mjx_steps_per_s']:,.0f} steps/s | C MuJoCo {nthread} threads "
            f"{point['c_steps_per_s']:,.0f} steps/s | MJX / C "
            f"{point['mjx_steps_per_s'] / point['c_steps_per_s']:.2f}x "
            f"({point['seconds']:.0f} s)", flush=True)
      files.write_json(args.out + ".json", points, indent=1)
      plot(points, args.layout, args.grid_batch, args.out + ".png")   # a cut run keeps both
    return keep

  measure(args.layout, args.batches, args.start, args.steps, nthread, emit("batch"))
  for grid in args.grids:
    measure(f"grid:{grid}", [args.grid_batch], args.start, args.steps, nthread,
            emit("taxels"))
  print(f"wrote {args.out}.json and {args.out}.png")


if __name__ == "__main__":
  main()
