"""Seed 002's dataset: exploratory-motion episodes -> (tactile clip, offset) samples.

  python -m mjx_tactile.datasets.exploration --out data/exploratory --episodes 500 \\
      [--motions press_tilt press] [--shapes cube cylinder elliptic hexagonal] [--batch 500]

records `episodes` trials per shape and motion through `mjx_tactile.demos` (the seed's
~2000: 4 shapes x ~500) into `<out>/<motion>/<shape>/`, each an ordinary dataset
directory (manifest, `--validate`, `--lerobot` all work on it). `load_samples(<out>/<motion>)`
gathers every shape's samples: the `sample_steps` steps from the collision on, minus the
baseline before the insertion, scaled to [-1, 1] by the sensor range
(`experts.exploratory.sample_window`), labelled with the (dY, dZ) offset in mm.
"""

import argparse
import dataclasses
import os
import sys

import numpy as np

from mjx_tactile import demos, envs
from mjx_tactile.datasets import episodes as episode_files
from mjx_tactile.datasets import manifest
from mjx_tactile.experts import exploratory
from mjx_tactile.scenes import peg_insertion as scene

SCENE = "ExploratoryInsertion"


@dataclasses.dataclass(frozen=True)
class Samples:
  x: np.ndarray        # [N, T, H, W, C] float32 in [-1, 1]; C = pads x (F_n, F_t1, F_t2)
  label: np.ndarray    # [N, 2] float32 mm, the object's offset from the hole centre
  shape: np.ndarray    # [N] str, the object's shape
  motion: str          # "press_tilt" or "press"
  paths: tuple[str, ...]   # the episode file of each sample
  skipped: int         # episodes without a full sample (no collision, or a slip)


def _dataset_dirs(directory: str) -> list[str]:
  return manifest.dataset_directories(
      directory, f"python -m mjx_tactile.datasets.exploration --out "
                 f"{os.path.dirname(directory) or '.'} ...")


def episode_sample(arrays: dict, attrs: dict) -> np.ndarray:
  """[T, H, W, C] the sample of one episode read by `episodes.read_episode`."""
  pads = np.stack([arrays[f"observations/tactile/{p}"][..., 1:] for p in exploratory.PADS], 1)
  return exploratory.sample_window(pads, int(attrs["baseline_step"]),
                                   int(attrs["collision_step"]), int(attrs["sample_steps"]),
                                   np.asarray(attrs["taxel_grid"]), attrs["sensor_range"])


def load_samples(directory: str) -> Samples:
  """Every sample under `directory` (one motion's dataset, any shapes). Raises ValueError
  naming the file for an episode of another scene, motion or sample length."""
  dirs = _dataset_dirs(directory)
  paths = [p for d in dirs for p in episode_files.episode_files(d)]
  if not paths:
    raise ValueError(f"{directory}: no episode files in it or its subdirectories")
  xs, labels, shapes, kept, skipped, first = [], [], [], [], 0, None
  for path in paths:
    arrays, attrs = episode_files.read_episode(path)
    if attrs["scene"] != SCENE:
      raise ValueError(f"{path}: scene {attrs['scene']!r}, not {SCENE}")
    key = (attrs["motion"], int(attrs["sample_steps"]))
    first = first or (key, path)
    if key != first[0]:
      raise ValueError(f"{path}: motion {key[0]!r} with {key[1]} sample steps, but {first[1]} "
                       f"has {first[0][0]!r} with {first[0][1]}: one dataset, one motion")
    if not attrs["success"]:
      skipped += 1
      continue
    xs.append(episode_sample(arrays, attrs))
    labels.append(attrs["label_mm"])
    shapes.append(attrs["shape"])
    kept.append(path)
  if not xs:
    raise ValueError(f"{directory}: none of its {len(paths)} episodes has a full sample "
                     "(no collision within the episode, or a slip)")
  return Samples(x=np.stack(xs), label=np.asarray(labels, np.float32),
                 shape=np.asarray(shapes, dtype=object), motion=first[0][0], paths=tuple(kept),
                 skipped=skipped)


def generate(out: str, episodes: int, motions, shapes, batch: int, seed: int,
             overrides: dict, expert_overrides: dict, mode: str = "new",
             progress: bool = True) -> dict:
  """Record `episodes` per (motion, shape) into `out/<motion>/<shape>`; returns the
  summaries by "<motion>/<shape>". Shapes take distinct seeds, so their offsets differ."""
  for name in shapes:
    if name not in scene.PEG_SHAPES:
      raise ValueError(f"shape {name!r} is not one of {scene.PEG_SHAPES}")
  for motion in motions:
    if motion not in exploratory.MOTIONS:
      raise ValueError(f"motion {motion!r} is not one of {exploratory.MOTIONS}")
  if "episode_length" not in overrides:   # the motion's own length, not the env default's
    motion_cfg = envs.apply_overrides(exploratory.default_config(), expert_overrides)
    ctrl_dt = overrides.get("ctrl_dt", envs.get_default_config(SCENE).ctrl_dt)
    overrides = {**overrides, "episode_length": exploratory.steps_needed(motion_cfg, ctrl_dt)}
  summaries = {}
  for motion in motions:
    for i, name in enumerate(shapes):
      target = os.path.join(out, motion, name)
      summaries[f"{motion}/{name}"] = demos.generate(
          SCENE, episodes, None, target, batch, seed + i,
          {**overrides, "scene.peg_shape": name},
          {**expert_overrides, "motion": motion}, progress=progress, mode=mode)
  return summaries


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--out", required=True, help="dataset root: <out>/<motion>/<shape>/")
  parser.add_argument("--episodes", type=int, default=500, help="per shape and motion")
  parser.add_argument("--motions", nargs="+", default=list(exploratory.MOTIONS))
  parser.add_argument("--shapes", nargs="+", default=list(scene.PEG_SHAPES))
  parser.add_argument("--batch", type=int, default=500, help="episodes simulated at once")
  parser.add_argument("--seed", type=int, default=0)
  parser.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="env overrides")
  parser.add_argument("--expert", nargs="*", default=[], metavar="KEY=VALUE",
                      help="motion overrides, e.g. sample_steps=750")
  parser.add_argument("--resume", action="store_true", help="make the missing episodes")
  args = parser.parse_args(argv)
  try:
    summaries = generate(args.out, args.episodes, args.motions, args.shapes, args.batch,
                         args.seed, demos.parse_set(args.set), demos.parse_set(args.expert),
                         mode="resume" if args.resume else "new")
  except (ValueError, FileNotFoundError, demos.OutError) as e:
    print(f"error: {e}", file=sys.stderr)
    return 2
  total = sum(s["seconds"] for s in summaries.values())
  for name, s in summaries.items():
    print(f"{name}: {s['episodes']} episodes, {100 * s['success_rate']:.1f}% with a full "
          f"sample, {s['seconds']:.1f} s")
  print(f"all: {total:.1f} s")
  return 0


if __name__ == "__main__":
  sys.exit(main())
