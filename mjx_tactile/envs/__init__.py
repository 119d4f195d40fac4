"""Env registry in the style of MuJoCo Playground: name -> (env class, default config)."""

from typing import Any, Callable

from ml_collections import config_dict

from core import dotted
from mjx_tactile.envs import (
  contour_wipe,
  exploratory_insertion,
  peg_insertion,
  velcro_fastening,
  zip_tie_insertion,
)

_ENVS: dict[str, tuple[type, Callable[[], config_dict.ConfigDict]]] = {
    "PegInsertion": (peg_insertion.PegInsertion, peg_insertion.default_config),
    "ZipTieInsertion": (zip_tie_insertion.ZipTieInsertion, zip_tie_insertion.default_config),
    "VelcroFastening": (velcro_fastening.VelcroFastening, velcro_fastening.default_config),
    "ExploratoryInsertion": (exploratory_insertion.ExploratoryInsertion,
                             exploratory_insertion.default_config),
    "ContourWipe": (contour_wipe.ContourWipe, contour_wipe.default_config),
}


def registered() -> tuple[str, ...]:
  return tuple(_ENVS)


def apply_overrides(cfg: config_dict.ConfigDict,
                    overrides: dict[str, Any]) -> config_dict.ConfigDict:
  """A copy of `cfg` with `overrides` applied; keys are dotted paths (`scene.peg_size`) or
  nested dicts. An unknown key raises ValueError listing the valid keys."""
  cfg = config_dict.ConfigDict(cfg.to_dict())
  flat = dotted.flatten(overrides)
  dotted.check_known(flat, cfg)
  for key, value in flat.items():
    *parents, leaf = key.split(".")
    node = cfg
    for p in parents:
      node = node[p]
    old = node[leaf]
    if isinstance(old, bool) and not isinstance(value, bool):
      raise ValueError(f"config key {key!r} must be a bool, got {value!r}")
    if isinstance(old, (int, float)) and not isinstance(old, bool):
      if not isinstance(value, (int, float)) or isinstance(value, bool):
        raise ValueError(f"config key {key!r} must be a number, got {value!r}")
      value = type(old)(value) if isinstance(old, float) else value
    node[leaf] = value
  return cfg


def get_default_config(name: str) -> config_dict.ConfigDict:
  if name not in _ENVS:
    raise ValueError(f"unknown env {name!r}; registered: {', '.join(_ENVS)}")
  return _ENVS[name][1]()


def make(name: str, config: config_dict.ConfigDict | None = None, **overrides):
  """Construct env `name` from its default config (or `config`) with `overrides` applied."""
  base = config if config is not None else get_default_config(name)
  return _ENVS[name][0](apply_overrides(base, overrides))
