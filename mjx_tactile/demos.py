"""Generate scripted-expert demonstrations, or validate a dataset.

  python -m mjx_tactile.demos --env PegInsertion --episodes 300 --embodiment demonstrator --out data/peg
  python -m mjx_tactile.demos --validate data/peg [--lerobot data/peg_lerobot]

Writes one HDF5 file per episode (README: dataset format), `metadata.json`,
`summary.json` (success rate, lengths, steps to success) and `summary.png`.
"""

import argparse
import json
import os
import sys
import time

import jax
import numpy as np
from tqdm import tqdm

from mjx_tactile import embodiment as embodiments
from mjx_tactile import envs
from mjx_tactile.datasets import episodes as episode_files
from mjx_tactile.datasets import lerobot
from mjx_tactile.datasets import recording
from mjx_tactile.datasets import replay as replay_lib
from mjx_tactile.experts import peg_insertion as expert


def _parse_set(pairs):
  out = {}
  for pair in pairs:
    if "=" not in pair:
      raise SystemExit(f"--set expects key=value, got {pair!r}")
    key, value = pair.split("=", 1)
    try:
      out[key] = json.loads(value)
    except json.JSONDecodeError:
      out[key] = value
  return out


def generate(env_name: str, episodes: int, body_name: str, out: str, batch: int, seed: int,
             overrides: dict, expert_overrides: dict, progress: bool = True,
             replay: bool = False) -> dict:
  """Record `episodes` expert demonstrations into `out`; returns the summary. With
  `replay`, also replays them open loop on the robot embodiment (the embodiment gap)."""
  body = embodiments.get(body_name)
  cfg = envs.apply_overrides(expert.default_config(), expert_overrides)
  expert.validate(cfg)   # before the env is built: a bad value fails in a second
  env = envs.make(env_name, **{**body.env_overrides, **overrides})
  steps = env.config.episode_length
  run = expert.make_run(env, cfg, steps)
  os.makedirs(out, exist_ok=True)
  config = {"env": env.config.to_dict(), "expert": cfg.to_dict(), "embodiment": body.name}
  lengths, successes, t0 = [], [], time.perf_counter()
  bar = tqdm(total=episodes, desc=f"demos ({body.name})", unit="ep", disable=not progress)
  examples = []
  compiled, seconds_in = None, {"compile": 0.0, "rollout": 0.0, "write": 0.0}
  for first in range(0, episodes, batch):
    count = min(batch, episodes - first)
    keys = expert.episode_keys(seed, first, batch)   # fixed batch: one compile
    t = time.perf_counter()
    if compiled is None:
      compiled = run.lower(keys).compile()
      seconds_in["compile"] = time.perf_counter() - t
      t = time.perf_counter()
    demo = jax.device_get(compiled(keys))
    seconds_in["rollout"] += time.perf_counter() - t
    t = time.perf_counter()
    for episode, attrs in recording.episodes_from_demonstrations(demo, env, body, first, seed, config):
      if attrs["episode_index"] >= first + count:
        break
      episode_files.write_episode(os.path.join(out, f"episode_{attrs['episode_index']:05d}.hdf5"),
                                  episode, attrs)
      lengths.append(len(episode["action"]))
      successes.append(attrs["success"])
      if len(examples) < 4:
        examples.append(episode)
    seconds_in["write"] += time.perf_counter() - t
    bar.update(count)
  bar.close()
  seconds = time.perf_counter() - t0
  if progress:
    print(f"[demos] {episodes} episodes in {seconds:.1f} s: compile {seconds_in['compile']:.1f} s, "
          f"rollout {seconds_in['rollout']:.1f} s, recording and writing {seconds_in['write']:.1f} s")
  layouts = {p: {"taxels": env.tactile_sensors.num_taxels[i],
                 "grid": list(env.tactile_sensors.grid_shapes[i]),
                 "layout": env.config.scene.tactile_layout} for i, p in enumerate(recording.PADS)}
  episode_files.write_index(out, layouts)
  lengths, successes = np.array(lengths), np.array(successes)
  summary = {
      "env": env_name, "embodiment": body.name, "episodes": int(episodes), "seed": seed,
      "success_rate": float(successes.mean()),
      "length_mean": float(lengths.mean()), "length_min": int(lengths.min()),
      "length_max": int(lengths.max()),
      "steps_to_success_mean": float(lengths[successes].mean()) if successes.any() else None,
      "seconds": seconds, **{f"{k}_seconds": v for k, v in seconds_in.items()},
      "device": str(jax.devices()[0]),
  }
  if replay:
    t1 = time.perf_counter()
    recorded = [episode_files.read_episode(p) for p in episode_files.episode_files(out)]
    replayed = replay_lib.replay_success(recorded, demonstrator_name=body.name)
    summary["replay_on_robot_success_rate"] = float(replayed.mean())
    summary["gap_success_loss"] = float(successes.mean() - replayed.mean())
    summary["replay_seconds"] = time.perf_counter() - t1
  with open(os.path.join(out, "summary.json"), "w") as f:
    json.dump(summary, f, indent=2)
  _plot(examples, os.path.join(out, "summary.png"), env.config.ctrl_dt)
  return summary


def _plot(examples, path, dt):
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
  names = expert.PHASE_NAMES
  for i, ep in enumerate(examples):
    t = np.arange(len(ep["action"])) * dt
    z = 1e3 * ep["observations/ee_pose"][:, 2]
    line, = axes[0].plot(t, z, lw=1, label=f"episode {i}")
    phase = ep["phase"]
    for p in range(1, len(names)):
      start = np.argmax(phase == p) if (phase == p).any() else None
      if start is not None:
        axes[0].axvline(t[start], color=line.get_color(), lw=0.5, ls=":")
    fn = ep["observations/tactile"]["left"][:, :, 1]
    axes[1].plot(t, fn.mean(1), color=line.get_color(), lw=1)
  axes[0].set_ylabel("hand z (mm)")
  axes[0].set_title("expert trajectories (dotted: phase changes " + " > ".join(names) + ")")
  axes[0].legend(fontsize=7)
  axes[1].set_ylabel("left pad mean F_n (N)")
  axes[1].set_xlabel("time (s)")
  fig.tight_layout()
  fig.savefig(path, dpi=100)
  plt.close(fig)


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument("--env", default="PegInsertion", choices=envs.registered())
  parser.add_argument("--episodes", type=int, default=16)
  parser.add_argument("--embodiment", default="robot", choices=sorted(embodiments.EMBODIMENTS))
  parser.add_argument("--out", help="dataset directory to write")
  parser.add_argument("--batch", type=int, default=16, help="episodes simulated at once")
  parser.add_argument("--seed", type=int, default=0)
  parser.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                      help="env config overrides, e.g. scene.peg_size=0.015")
  parser.add_argument("--expert", nargs="*", default=[], metavar="KEY=VALUE",
                      help="expert config overrides, e.g. hole_noise=0")
  parser.add_argument("--replay", action="store_true",
                      help="replay the demos open loop on the robot and report the success lost")
  parser.add_argument("--validate", metavar="DIR", help="check a dataset and report every problem")
  parser.add_argument("--lerobot", metavar="OUT",
                      help="export the dataset (--out, or --validate DIR) to LeRobot v3.0 in OUT")
  args = parser.parse_args(argv)
  if args.validate:
    problems = episode_files.validate_dataset(args.validate)
    for p in problems:
      print(p)
    print(f"{args.validate}: {'valid' if not problems else f'{len(problems)} problem(s)'}")
    if args.lerobot and not problems:
      lerobot.export(args.validate, args.lerobot)
      print(f"LeRobot v3.0 export written to {args.lerobot}")
    return 1 if problems else 0
  if not args.out:
    parser.error("--out is required (or --validate DIR)")
  if args.episodes < 1 or args.batch < 1:
    parser.error("--episodes and --batch must be >= 1")
  from mjx_tactile import compilation_cache
  compilation_cache.enable()
  summary = generate(args.env, args.episodes, args.embodiment, args.out, args.batch, args.seed,
                     _parse_set(args.set), _parse_set(args.expert), replay=args.replay)
  print(json.dumps(summary, indent=2))
  if args.lerobot:
    lerobot.export(args.out, args.lerobot)
    print(f"LeRobot v3.0 export written to {args.lerobot}")
  return 0


if __name__ == "__main__":
  sys.exit(main())
