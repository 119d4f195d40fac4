"""The read-only Brax `Env` interface every MJX env of this stack shares.

A subclass sets, in its constructor, `_config` (with `blowup_velocity`), `_mj_model`,
`_mjx_model`, `_sensors` (its tactile.TactileSensors) and `_n_substeps` (physics steps per
env step), keeps `init_qpos` and `init_ctrl` in its state's info at reset, and defines
`observation_size`, `action_size`, `reset` and `step`. The physics, blow-up check and
recovery below are what its `step` composes.
"""

import jax
import jax.numpy as jnp
import mujoco
from brax.envs.base import Env
from ml_collections import config_dict
from mujoco import mjx

from core.trees import tree_where
from mjx_tactile import tactile

# mjx.Data fields that a step reads and no step writes: a recovered env keeps them
_INPUTS = ("time", "plugin_state", "qfrc_applied", "xfrc_applied", "eq_active", "mocap_pos",
           "mocap_quat", "userdata")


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

  def _physics(self, data: mjx.Data) -> mjx.Data:
    """`n_substeps` physics steps, in one lax.scan."""
    def substep(data, _):
      return mjx.step(self._mjx_model, data), None
    data, _ = jax.lax.scan(substep, data, None, length=self._n_substeps)
    return data

  def _blown_up(self, data: mjx.Data) -> jax.Array:
    finite = jnp.all(jnp.isfinite(data.qpos)) & jnp.all(jnp.isfinite(data.qvel))
    fast = jnp.max(jnp.abs(jnp.nan_to_num(data.qvel, nan=jnp.inf))) > self._config.blowup_velocity
    return ~finite | fast

  def _recover(self, data: mjx.Data, info: dict, blowup: jax.Array) -> mjx.Data:
    """Put a blown-up env back at its reset pose so that NaNs never propagate: the reset's
    qpos and ctrl, everything else zero (velocities, warm start, every derived field)
    but the inputs (time, mocap poses, applied forces, ...). The next mjx.step derives
    the rest from that state, as every step does. No forward pass here: under vmap it
    would run on every step of every env (a third of a CPU step's compile time)."""
    clean = jax.tree.map(jnp.zeros_like, data).replace(
        qpos=info["init_qpos"], ctrl=info["init_ctrl"],
        **{name: getattr(data, name) for name in _INPUTS})
    return tree_where(blowup, clean, data)
