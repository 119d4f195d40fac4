"""The read-only Brax `Env` interface every MJX env of this stack shares.

A subclass sets, in its constructor, `_config` (with `blowup_velocity`), `_mj_model`,
`_mjx_model`, `_sensors` (its tactile.TactileSensors) and `_n_substeps` (physics steps per
env step), keeps `init_qpos` and `init_ctrl` in its state's info at reset, and defines
`observation_size`, `action_size`, `reset` and `step`. The physics, blow-up check and
recovery below are what its `step` composes.

Scenes as program inputs: a compiled program bakes in what it closes over, so by default
every scene (a 10 mm and a 25 mm peg, say) is its own compile. An env class that names
`SCENE_VALUE_FIELDS` (config fields that reach its programs only through its mjx.Model
and `_scene_arrays()`) lets scenes that differ only in those share one: a program takes
`env.scene_inputs()` as an argument and traces the env inside `env.bound_to(inputs)`;
`shares_programs_with` says whether two envs may (same class, same config apart from those
fields, same mjx.Model structure apart from `TRACE_FREE_STATICS`).
"""

import contextlib
import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from brax.envs.base import Env
from ml_collections import config_dict
from mujoco import mjx

from core import dotted
from core.trees import tree_where
from mjx_tactile import tactile

# mjx.Data fields that a step reads and no step writes: a recovered env keeps them
_INPUTS = ("time", "plugin_state", "qfrc_applied", "xfrc_applied", "eq_active", "mocap_pos",
           "mocap_quat", "userdata")


class MjxEnv(Env):
  # config fields (dotted) whose values reach this env's programs only through its
  # mjx.Model and `_scene_arrays()`; empty: every scene is its own program
  SCENE_VALUE_FIELDS: tuple[str, ...] = ()
  # mjx.Model statics (NumPy fields, which a program bakes in) that this env's programs
  # never read once put_model has built the model: in mujoco-mjx 3.17.0 the mesh arrays
  # are read by put_model (the convex hulls, which are jax arrays) and by mjx.ray on mesh
  # geoms, `names` by name lookups, `geom_rbound_hfield` by height-field collision only.
  # An env that casts rays at meshes or has height fields must not list them.
  TRACE_FREE_STATICS: tuple[str, ...] = ()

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

  # -- scenes as program inputs -------------------------------------------------------

  def _scene_arrays(self) -> dict:
    """The env's own values of its scene (beyond the mjx.Model) that its programs read."""
    return {}

  def _bind_scene_arrays(self, arrays: dict) -> None:
    del arrays

  def scene_inputs(self, reference: "MjxEnv | None" = None) -> dict:
    """{"model": mjx.Model, **_scene_arrays()}: the scene as a program's input. With a
    `reference` env, the model carries the reference's TRACE_FREE_STATICS, so that the
    inputs of every env that `shares_programs_with` it have one structure (one compile)."""
    model = self._mjx_model
    if reference is not None:
      model = _with_statics(model, reference._mjx_model, self.TRACE_FREE_STATICS)
    return {"model": model, **self._scene_arrays()}

  @contextlib.contextmanager
  def bound_to(self, inputs: dict):
    """Within the block, the env reads its scene from `inputs` (scene_inputs' structure,
    typically traced arguments of the program being traced) instead of its own."""
    saved_model, saved = self._mjx_model, self._scene_arrays()
    self._mjx_model = inputs["model"]
    self._bind_scene_arrays({k: v for k, v in inputs.items() if k != "model"})
    try:
      yield self
    finally:
      self._mjx_model = saved_model
      self._bind_scene_arrays(saved)

  def program_differences(self, other: "MjxEnv") -> list[str]:
    """Why one program of this env cannot serve `other` (empty: it can): another class,
    config fields outside SCENE_VALUE_FIELDS, mjx.Model statics outside TRACE_FREE_STATICS,
    or arrays of other shapes or dtypes."""
    if type(self) is not type(other):
      return [f"class {type(self).__name__} against {type(other).__name__}"]
    if not self.SCENE_VALUE_FIELDS:
      return [f"{type(self).__name__} names no SCENE_VALUE_FIELDS"]
    mine, theirs = dotted.flatten(self._config), dotted.flatten(other._config)
    why = [f"config {k}: {mine.get(k)!r} against {theirs.get(k)!r}"
           for k in sorted(set(mine) | set(theirs))
           if k not in self.SCENE_VALUE_FIELDS and mine.get(k) != theirs.get(k)]
    why += [f"mjx.Model {name}" for name in _static_differences(
        self._mjx_model, other._mjx_model, self.TRACE_FREE_STATICS)]
    a, b = (jax.tree.map(lambda x: (x.shape, x.dtype), e.scene_inputs())
            for e in (self, other))
    if not why and jax.tree.leaves(a) != jax.tree.leaves(b):
      why.append("scene arrays of other shapes or dtypes")
    return why

  def shares_programs_with(self, other: "MjxEnv") -> bool:
    return not self.program_differences(other)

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


def run_on_scene(scene_env: MjxEnv | None, scene, fn, *args):
  """`fn(*args)`, traced with `scene_env` bound to `scene` (its scene_inputs' structure)
  where `scene_env` is given; without it `scene` is ignored and the env's own scene is
  baked in."""
  if scene_env is None:
    return fn(*args)
  with scene_env.bound_to(scene):
    return fn(*args)


def program_owners(envs: list) -> list[int]:
  """For each env, the index of the first one whose programs it can share (its own where
  it shares with no earlier one)."""
  owners = []
  for i, env in enumerate(envs):
    owners.append(next((j for j in dict.fromkeys(owners) if envs[j].shares_programs_with(env)),
                       i))
  return owners


def _static_differences(a, b, ignored: tuple[str, ...], path: str = "") -> list[str]:
  """Dotted names of the non-array (static) fields where mjx.Models `a` and `b` differ,
  apart from `ignored`."""
  if dataclasses.is_dataclass(a):
    if type(a) is not type(b):
      return [path or type(a).__name__]
    out = []
    for field in dataclasses.fields(a):
      name = f"{path}.{field.name}" if path else field.name
      if name not in ignored:
        out += _static_differences(getattr(a, field.name), getattr(b, field.name), ignored, name)
    return out
  if isinstance(a, jax.Array) or isinstance(b, jax.Array):
    return []   # an array: an input of the program, checked by shape
  if isinstance(a, (tuple, list)):
    if not isinstance(b, (tuple, list)) or len(a) != len(b):
      return [path]
    return [d for i, (x, y) in enumerate(zip(a, b))
            for d in _static_differences(x, y, ignored, f"{path}[{i}]")]
  if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
    same = (isinstance(a, np.ndarray) and isinstance(b, np.ndarray) and a.shape == b.shape
            and np.array_equal(a, b, equal_nan=True))
    return [] if same else [path]
  return [] if a == b else [path]


def _with_statics(model, reference, names: tuple[str, ...]):
  """`model` with `reference`'s values of the (dotted) static fields `names`."""
  for name in names:
    head, _, rest = name.partition(".")
    if rest:
      model = model.replace(**{head: _with_statics(getattr(model, head), getattr(reference, head),
                                                   (rest,))})
    else:
      model = model.replace(**{head: getattr(reference, head)})
  return model
