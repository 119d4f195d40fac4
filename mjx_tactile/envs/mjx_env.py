"""The read-only Brax `Env` interface every MJX env of this stack shares.

A subclass sets, in its constructor, `_config`, `_mj_model`, `_mjx_model`, `_sensors` (its
tactile.TactileSensors) and `_n_substeps` (physics steps per env step), and defines
`observation_size`, `action_size`, `reset` and `step`.
"""

import mujoco
from brax.envs.base import Env
from ml_collections import config_dict
from mujoco import mjx

from mjx_tactile import tactile


class MjxEnv(Env):
  @property
  def backend(self) -> str:
    return "mjx"

  @property
  def mj_model(self) -> mujoco.MjModel:
    return self._mj_model

  @property
  def mjx_model(self) -> mjx.Model:
    return self._mjx_model

  @property
  def config(self) -> config_dict.ConfigDict:
    return self._config

  @property
  def tactile_sensors(self) -> tactile.TactileSensors:
    return self._sensors

  @property
  def n_substeps(self) -> int:
    return self._n_substeps
