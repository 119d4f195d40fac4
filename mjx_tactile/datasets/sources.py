"""Which scripted expert records each env's demonstrations, and how its batched rollouts
become episode files (used by mjx_tactile.demos)."""

import dataclasses
import functools
import types
from collections.abc import Callable

from mjx_tactile.datasets import recording
from mjx_tactile.experts import bimanual, contour_wipe, exploratory, peg_insertion, teleoperation


@dataclasses.dataclass(frozen=True)
class Source:
  expert: types.ModuleType   # default_config(), validate(cfg), PHASE_NAMES, episode_keys(),
                             # EMBODIMENT where has_embodiments is False
  make_run: Callable         # (env, cfg, steps) -> run(keys [B]) -> the expert's Demonstrations
  record: Callable           # (demo, env, body, first_index, seed, config) -> (episode, attrs)...
  pads: tuple[str, ...]      # pad names, in the env's tactile order
  attrs: tuple[str, ...]     # attrs beyond episodes.REQUIRED_ATTRS that every episode carries
  has_embodiments: bool      # whether --embodiment applies (else the expert's EMBODIMENT)
  tactile_images: bool       # whether `record` writes observations/tactile_image/<pad>
  ee_z: tuple[int, ...]      # index into observations/ee_pose [T, ..., 7] of each hand's z
  shapes: Callable | None = None   # env -> per-step shape of every key, where the env's
                                   # observations are not the peg layout's (demos.declared_shapes)


def _bimanual(task_name: str) -> Source:
  record = lambda demo, env, body, first, seed, config: bimanual.episodes_from_demonstrations(
      demo, env, first, seed, config)
  return Source(expert=bimanual,
                make_run=functools.partial(bimanual.make_run, task_name=task_name),
                record=record, pads=bimanual.PADS,
                attrs=("episode_index", "subtasks", "flipped"), has_embodiments=False,
                tactile_images=False,
                ee_z=((0, 2), (1, 2)))


SOURCES = {
    "PegInsertion": Source(
        expert=peg_insertion, make_run=peg_insertion.make_run,
        record=recording.episodes_from_demonstrations, pads=recording.PADS,
        attrs=("episode_index", "hole_pos", "tactile_fps"), has_embodiments=True,
        tactile_images=True,
        ee_z=((2,),)),
    "ZipTieInsertion": _bimanual("ZipTieInsertion"),
    "VelcroFastening": _bimanual("VelcroFastening"),
    "ExploratoryInsertion": Source(
        expert=exploratory, make_run=exploratory.make_run,
        record=lambda demo, env, body, first, seed, config: (
            exploratory.episodes_from_demonstrations(demo, env, first, seed, config)),
        pads=exploratory.PADS,
        attrs=("episode_index", "label_mm", "direction", "shape", "motion", "collision_step",
               "baseline_step", "slipped", "sample_steps", "sensor_range", "taxel_grid"),
        has_embodiments=False, tactile_images=False, ee_z=((2,),)),
    "ContourWipe": Source(
        expert=contour_wipe, make_run=contour_wipe.make_run,
        record=lambda demo, env, body, first, seed, config: (
            contour_wipe.episodes_from_demonstrations(demo, env, first, seed, config)),
        pads=contour_wipe.PADS, attrs=("episode_index", "part", "pose", "outcome"),
        has_embodiments=False, tactile_images=True, ee_z=((2,),),
        shapes=contour_wipe.declared_shapes),
}


# PegInsertion's other demonstrator: the scripted strategy done as a person would, varied
# per episode (experts/teleoperation); "scripted" is SOURCES' expert
DEMONSTRATORS = ("scripted", "teleoperation")
TELEOPERATION = dataclasses.replace(SOURCES["PegInsertion"], expert=teleoperation,
                                    make_run=teleoperation.make_run)


def get(env_name: str, demonstrator: str = "scripted") -> Source:
  if env_name not in SOURCES:
    raise ValueError(f"no scripted expert records {env_name!r}; envs with one: {sorted(SOURCES)}")
  if demonstrator not in DEMONSTRATORS:
    raise ValueError(f"unknown demonstrator {demonstrator!r}; valid: {', '.join(DEMONSTRATORS)}")
  if demonstrator == "teleoperation":
    if env_name != "PegInsertion":
      raise ValueError(f"--demonstrator teleoperation records PegInsertion only, not "
                       f"{env_name}")
    return TELEOPERATION
  return SOURCES[env_name]
