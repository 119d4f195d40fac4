"""PegInsertion: insert a compliantly grasped peg into a randomly placed, tilted hole.

Action [6]: a delta end-effector pose (dx, dy, dz, d-roll, d-pitch, d-yaw) in [-1, 1],
scaled by `action_scale` and added to the hand's position-actuator targets (the hand's
rotation joints form an x-y-z Euler chain). One env step runs `n_substeps` physics steps.

Observations (dict): `tactile` [pads, N, 3] penalty forces (F_n, F_t1, F_t2) from the JAX
tactile proxy; `ft` [6] wrist force/torque; `ee_pose` and `gripper_pose` [7] (pos, quat wxyz);
`audio` [frames, 64] log-mel of the last 0.5 s of hole-base contact force, when enabled.
"""

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from brax.envs.base import State
from ml_collections import config_dict
from mujoco import mjx

from mjx_tactile import audio, mjx_internals, tactile
from mjx_tactile.envs import mjx_env
from mjx_tactile.scenes import peg_insertion as scene

# randomization fields that reset() also takes as runtime values (the rest shape the scene)
RUNTIME_RANDOMIZATION = ("hole_offset_min", "hole_offset_max", "hole_tilt_min", "hole_tilt_max",
                         "grasp_misalignment_min", "grasp_misalignment_max")


def default_config() -> config_dict.ConfigDict:
  return config_dict.create(
      scene=scene.default_config(),
      ctrl_dt=0.05,                 # s, policy period (20 Hz; 5-60 Hz allowed)
      episode_length=200,           # policy steps
      action_scale=config_dict.create(position=0.002, rotation=0.02),  # m, rad per step
      workspace_radius=0.05,        # m, hand targets are clipped to this box around home
      randomization=config_dict.create(
          hole_offset_min=0.003,    # m, hole position offset magnitude, any direction
          hole_offset_max=0.010,
          # Seen conditions by default (seed 001, Table 1); the unseen ones of Table 3 are
          # a 3 deg hole tilt and a 10 deg grasp misalignment (min = max for exactly those).
          hole_tilt_min=0.0,        # rad, magnitude in [min, max] about a random
          hole_tilt_max=0.0,        # horizontal axis
          grasp_misalignment_min=0.0,  # rad, peg rotation in the pad plane: magnitude in
          grasp_misalignment_max=0.0,  # [min, max], either sign
      ),
      tactile=config_dict.create(
          normal_stiffness=2.0e4,   # N/m per taxel (TacSL penalty k_n)
          shear_stiffness=50.0,     # N s/m per taxel (k_t, applied to slip speed)
          friction=1.0,             # mu of the shear clip
      ),
      grasp_offset=config_dict.create(x=0.0, z=0.0),  # m, peg offset in the grasp
      success_depth=0.015,          # m, peg tip below the hole surface
      audio=False,
      blowup_velocity=50.0,         # |qvel| above this ends the episode as a blow-up
      reward_config=config_dict.create(
          scales=config_dict.create(progress=1.0, success=10.0, blowup=-10.0),
      ),
  )


def check_rate_and_offsets(cfg: config_dict.ConfigDict, rates_hz: tuple[int, int]) -> None:
  """The checks every peg-scene env shares: ctrl_dt within `rates_hz` (low, high) and a
  multiple of the physics step, the hole offsets, the grasp offset, the episode length."""
  low, high = rates_hz
  if not 1 / high - 1e-9 <= cfg.ctrl_dt <= 1 / low + 1e-9:
    raise ValueError(f"ctrl_dt must be in [1/{high}, {1 / low:g}] s ({low} to {high} Hz), "
                     f"got {cfg.ctrl_dt}")
  ratio = cfg.ctrl_dt / cfg.scene.timestep
  if abs(ratio - round(ratio)) > 1e-6:
    raise ValueError(f"ctrl_dt ({cfg.ctrl_dt}) must be a multiple of scene.timestep "
                     f"({cfg.scene.timestep})")
  r = cfg.randomization
  if not 0 <= r.hole_offset_min <= r.hole_offset_max <= 0.02:
    raise ValueError("randomization.hole_offset_min/max must satisfy 0 <= min <= max <= 0.02 m, "
                     f"got {r.hole_offset_min}, {r.hole_offset_max}")
  if max(abs(cfg.grasp_offset.x), abs(cfg.grasp_offset.z)) > 0.005:
    raise ValueError(f"grasp_offset.x and .z must be within +-0.005 m, got "
                     f"{cfg.grasp_offset.x}, {cfg.grasp_offset.z}")
  if cfg.episode_length < 1:
    raise ValueError(f"episode_length must be >= 1, got {cfg.episode_length}")


def _validate(cfg: config_dict.ConfigDict) -> None:
  check_rate_and_offsets(cfg, (5, 60))
  r = cfg.randomization
  if not 0 <= r.hole_tilt_min <= r.hole_tilt_max <= np.deg2rad(10):
    raise ValueError("randomization.hole_tilt_min/max must satisfy 0 <= min <= max <= 10 deg, "
                     f"got {r.hole_tilt_min}, {r.hole_tilt_max} rad")
  if not 0 <= r.grasp_misalignment_min <= r.grasp_misalignment_max <= np.deg2rad(20):
    raise ValueError("randomization.grasp_misalignment_min/max must satisfy 0 <= min <= max "
                     f"<= 20 deg, got {r.grasp_misalignment_min}, {r.grasp_misalignment_max} rad")
  # ranges where the physics needs them: a negative stiffness pulls taxels into contact,
  # zero solver iterations leave constraints unsolved
  positive = {"tactile.normal_stiffness": cfg.tactile.normal_stiffness,
              "action_scale.position": cfg.action_scale.position,
              "workspace_radius": cfg.workspace_radius, "success_depth": cfg.success_depth,
              "blowup_velocity": cfg.blowup_velocity}
  for field, value in positive.items():
    if not value > 0:
      raise ValueError(f"{field} must be > 0, got {value}")
  non_negative = {"tactile.shear_stiffness": cfg.tactile.shear_stiffness,
                  "tactile.friction": cfg.tactile.friction,
                  "action_scale.rotation": cfg.action_scale.rotation}
  for field, value in non_negative.items():
    if not value >= 0:
      raise ValueError(f"{field} must be >= 0, got {value}")
  for field in ("solver_iterations", "solver_ls_iterations"):
    if cfg.scene[field] < 1:
      raise ValueError(f"scene.{field} must be an integer >= 1, got {cfg.scene[field]}")
  if cfg.success_depth > cfg.scene.hole_depth:
    raise ValueError(f"success_depth must be in (0, scene.hole_depth={cfg.scene.hole_depth}] m, "
                     f"got {cfg.success_depth}")
  if cfg.audio and cfg.ctrl_dt > 0.5:
    raise ValueError("audio needs ctrl_dt <= 0.5 s")


def _rotate_inverse(quat: jax.Array, vec: jax.Array) -> jax.Array:
  """Rotate `vec` [3] by the inverse of unit quaternion `quat` [4] (w, x, y, z)."""
  w, u = quat[0], -quat[1:]
  return vec + 2.0 * jnp.cross(u, jnp.cross(u, vec) + w * vec)


def _quat_axis_angle(axis: jax.Array, angle: jax.Array) -> jax.Array:
  return jnp.concatenate([jnp.cos(angle / 2)[None], jnp.sin(angle / 2) * axis])


class PegInsertion(mjx_env.MjxEnv):
  """Brax-compatible env: `reset(rng) -> State`, `step(state, action) -> State`."""
  default_config = staticmethod(default_config)
  validate_config = staticmethod(_validate)   # subclasses with other fields replace both
  # the peg's size reaches the programs through the model and the hole's inner radius
  # (tests/test_scene_inputs.py: one program for 10, 15 and 25 mm pegs gives each scene's
  # own result); the scene casts no rays and has no height field. The `*_sameframe` flags
  # say whether a frame coincides with its body's inertial frame, so they follow the mass
  # distribution (a 10 mm cube's pads against a 20 mm one's), as does `mesh_quat` (a
  # hexagonal prism's principal axes); mujoco-mjx 3.17.0 stores these but never reads them.
  # The name addresses move with the mesh names' lengths (shaft_8mm, shaft_16mm); they
  # travel with `names`, so a lookup reads the reference's names at the reference's offsets
  SCENE_VALUE_FIELDS = ("scene.peg_size",)
  TRACE_FREE_STATICS = ("mesh_vert", "mesh_normal", "mesh_face", "mesh_graph", "mesh_pos",
                        "mesh_quat", "names", "_impl.geom_rbound_hfield", "body_sameframe",
                        "geom_sameframe", "site_sameframe") + tuple(
                            f.name for f in dataclasses.fields(mjx.Model)
                            if f.name.startswith("name_") and f.name.endswith("adr"))

  def __init__(self, config: config_dict.ConfigDict | None = None):
    self._config = config if config is not None else self.default_config()
    self.validate_config(self._config)
    cfg = self._config
    self._mj_model = scene.load(cfg.scene)
    self._mjx_model = mjx.put_model(self._mj_model)
    self._n_substeps = int(round(cfg.ctrl_dt / cfg.scene.timestep))
    self._sensors = tactile.TactileSensors(self._mj_model, ["tactile_left", "tactile_right"])
    m = self._mj_model
    name2id = lambda kind, name: mujoco.mj_name2id(m, kind, name)
    # Ids are looked up once, here, never inside step.
    self._hand_ctrl = np.array([name2id(mujoco.mjtObj.mjOBJ_ACTUATOR, f"act_{j}")
                                for j in scene.HAND_JOINTS])
    self._hand_body = name2id(mujoco.mjtObj.mjOBJ_BODY, "hand")
    self._gripper_body = name2id(mujoco.mjtObj.mjOBJ_BODY, "gripper")
    self._peg_tip = name2id(mujoco.mjtObj.mjOBJ_SITE, "peg_tip")
    self._ft_adr = m.sensor_adr[name2id(mujoco.mjtObj.mjOBJ_SENSOR, "wrist_force")]
    self._tq_adr = m.sensor_adr[name2id(mujoco.mjtObj.mjOBJ_SENSOR, "wrist_torque")]
    self._home_ctrl = np.zeros(m.nu, np.float32)
    grasp = {j: name2id(mujoco.mjtObj.mjOBJ_ACTUATOR, f"act_{j}") for j in scene.GRASP_JOINTS}
    # grasp offsets in the pad plane: along x, along z, and the rotation about the pad normal
    self._grasp_ctrl = np.array([grasp["grasp_x"], grasp["grasp_z"], grasp["grasp_ry"]])
    self._grasp_qpos = np.array([m.jnt_qposadr[m.actuator_trnid[a, 0]] for a in self._grasp_ctrl])
    self._hand_qpos = np.array([m.jnt_qposadr[m.actuator_trnid[a, 0]] for a in self._hand_ctrl])
    self._geom_role, self._normal_rows, self._normal_mask = self._hole_contact_rows()
    self._hole_inner_radius = (min(cfg.scene.peg_size, scene.hole_peg_size(cfg.scene)) / 2
                               + cfg.scene.clearance / 2)
    self._audio_len = int(round(0.5 / cfg.scene.timestep))

  def _scene_arrays(self) -> dict:
    return {"hole_inner_radius": np.float32(self._hole_inner_radius)}

  def _bind_scene_arrays(self, arrays: dict) -> None:
    self._hole_inner_radius = arrays["hole_inner_radius"]

  def _hole_contact_rows(self):
    """Each geom's role [G + 1] (1 hole, 2 peg, 0 other; the last entry is geom -1, an
    empty slot), and per contact slot its constraint rows [C, R] with a mask [C, R] of the
    rows whose forces sum to the normal force (all 2 (condim - 1) rows of a pyramidal cone,
    1 for condim 1; row 0 of an elliptic one). Slots and rows are fixed by the model;
    which geoms a slot holds is only known after collision (`mjx.make_data` leaves
    `contact.geom` at -1), so `_hole_force` reads it."""
    m = self._mj_model
    contact = mjx_internals.contacts(mjx.make_data(self._mjx_model))
    dim = np.asarray(contact.dim)
    elliptic = m.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
    normal_rows = np.where(elliptic | (dim == 1), 1, 2 * (dim - 1))
    width = int(normal_rows.max()) if len(dim) else 1
    rows = np.asarray(contact.efc_address)[:, None] + np.arange(width)[None]
    mask = np.arange(width)[None] < normal_rows[:, None]
    role = np.zeros(m.ngeom + 1, np.int32)
    role[:-1][m.geom_bodyid == m.body("hole").id] = 1
    role[:-1][m.geom_bodyid == m.body("peg").id] = 2
    return role, np.where(mask, rows, 0), mask

  # -- Brax Env interface ------------------------------------------------------------

  @property
  def observation_size(self):
    sizes = {"tactile": (2, self._sensors.num_taxels[0], 3), "ft": (6,),
             "ee_pose": (7,), "gripper_pose": (7,)}
    if self._config.audio:
      sizes["audio"] = (audio.contact_mic_frames(), 64)
    return sizes

  @property
  def action_size(self) -> int:
    return 6

  def reset(self, rng: jax.Array, randomization: dict | None = None) -> State:
    """A fresh episode. `randomization` optionally replaces config values of
    RUNTIME_RANDOMIZATION with (traceable) scalars, so one compiled reset serves several
    evaluation conditions of the same scene, and may hold "hole_offset_direction" (rad, a
    traceable scalar) to fix the hole offset's direction in place of its draw (seed 001's
    trials from four initial directions)."""
    episode = self.draw_episode(rng, randomization)
    hole_pos, hole_quat, grasp_yaw = (episode[k] for k in ("hole_pos", "hole_quat",
                                                             "grasp_yaw"))
    offset = self._config.grasp_offset
    grasp = jnp.stack([jnp.asarray(offset.x), jnp.asarray(offset.z), grasp_yaw])
    ctrl = jnp.asarray(self._home_ctrl).at[self._grasp_ctrl].set(grasp)
    m = self._mjx_model
    data = mjx.make_data(m).replace(
        qpos=m.qpos0.at[self._grasp_qpos].set(grasp),
        ctrl=ctrl, mocap_pos=hole_pos[None], mocap_quat=hole_quat[None])
    data = mjx.forward(m, data)
    info = {
        "hole_pos": hole_pos, "hole_quat": hole_quat, "grasp_yaw": grasp_yaw,
        "target": ctrl[self._hand_ctrl], "rng": rng,
        "hole_force": jnp.zeros((self._audio_len,)),
        "init_qpos": data.qpos, "init_ctrl": ctrl,
        "step_count": jnp.zeros((), jnp.int32),  # not "steps": brax's EpisodeWrapper owns that
    }
    obs = self._observation(data, info)
    metrics = {"insertion_depth": jnp.zeros(()), "success": jnp.zeros(()),
               "blowup": jnp.zeros(())}
    return State(pipeline_state=data, obs=obs, reward=jnp.zeros(()), done=jnp.zeros(()),
                 metrics=metrics, info=info)

  def draw_episode(self, rng: jax.Array, randomization: dict | None = None) -> dict:
    """What `reset(rng, randomization)` draws, without the physics: "hole_pos" [3] m,
    "hole_quat" [4] and "grasp_yaw" [] rad."""
    randomization = dict(randomization or {})
    direction = randomization.pop("hole_offset_direction", None)
    r = self.randomization_values(randomization)
    k_dir, k_mag, k_tilt_axis, k_tilt, k_grasp = jax.random.split(rng, 5)
    angle = (self._offset_direction(k_dir) if direction is None
             else jnp.asarray(direction, jnp.float32))
    magnitude = jax.random.uniform(k_mag, (), minval=r["hole_offset_min"],
                                   maxval=r["hole_offset_max"])
    hole_pos = jnp.stack([magnitude * jnp.cos(angle), magnitude * jnp.sin(angle), 0.0])
    tilt_dir = jax.random.uniform(k_tilt_axis, (), minval=0.0, maxval=2 * jnp.pi)
    tilt_axis = jnp.stack([jnp.cos(tilt_dir), jnp.sin(tilt_dir), 0.0])
    tilt = jax.random.uniform(k_tilt, (), minval=r["hole_tilt_min"], maxval=r["hole_tilt_max"])
    hole_quat = _quat_axis_angle(tilt_axis, tilt)
    # one draw in [-1, 1) for the sign and the magnitude: min = 0 is uniform in +-max
    u = jax.random.uniform(k_grasp, (), minval=-1.0, maxval=1.0)
    lo, hi = r["grasp_misalignment_min"], r["grasp_misalignment_max"]
    grasp_yaw = jnp.sign(u) * (lo + (hi - lo) * jnp.abs(u))
    return {"hole_pos": hole_pos, "hole_quat": hole_quat, "grasp_yaw": grasp_yaw}

  def hand_tracking_error(self, state: State) -> jax.Array:
    """[6] the hand joints' measured positions minus their actuator targets (m, rad): how
    far a blocked hand lags the target that its actions have moved."""
    return state.pipeline_state.qpos[self._hand_qpos] - state.info["target"]

  def _offset_direction(self, rng: jax.Array) -> jax.Array:
    """[] rad, direction of the hole's offset from under the peg."""
    return jax.random.uniform(rng, (), minval=0.0, maxval=2 * jnp.pi)

  def randomization_values(self, overrides: dict | None = None) -> dict:
    """The config's RUNTIME_RANDOMIZATION values as a dict, with `overrides` (a subset of
    its keys, values possibly traced) in place of them."""
    r = self._config.randomization
    values = {k: r[k] for k in RUNTIME_RANDOMIZATION}
    unknown = sorted(set(overrides or {}) - set(values))
    if unknown:
      raise ValueError(f"randomization overrides {unknown} are not runtime values; allowed: "
                       f"{list(RUNTIME_RANDOMIZATION)}")
    return {**values, **(overrides or {})}

  def step(self, state: State, action: jax.Array) -> State:
    cfg = self._config
    scale = jnp.array([cfg.action_scale.position] * 3 + [cfg.action_scale.rotation] * 3)
    delta = jnp.clip(action, -1.0, 1.0) * scale
    lim = jnp.array([cfg.workspace_radius] * 3 + [0.5] * 3)
    target = jnp.clip(state.info["target"] + delta, -lim, lim)
    data = state.pipeline_state.replace(
        ctrl=state.pipeline_state.ctrl.at[self._hand_ctrl].set(target))

    def substep(data, _):
      data = mjx.step(self._mjx_model, data)
      return data, self._hole_force(data)

    data, force = jax.lax.scan(substep, data, None, length=self._n_substeps)
    hole_force = jnp.concatenate([state.info["hole_force"], force])[-self._audio_len:]
    info = {**state.info, "target": target, "hole_force": hole_force,
            "step_count": state.info["step_count"] + 1}

    blowup = self._blown_up(data)
    data = self._recover(data, info, blowup)
    info = {**info, "target": jnp.where(blowup, info["init_ctrl"][self._hand_ctrl], target),
            "hole_force": jnp.where(blowup, 0.0, hole_force)}
    obs = self._observation(data, info)
    obs = jax.tree.map(lambda x: jnp.where(blowup, jnp.zeros_like(x), x), obs)

    tip_local = self._tip_in_hole_frame(data, info)
    depth = -tip_local[2]
    success = self._success(tip_local)
    terms = {"progress": jnp.clip(depth / cfg.success_depth, -1.0, 1.0),
             "success": success.astype(jnp.float32),
             "blowup": blowup.astype(jnp.float32)}
    scales = cfg.reward_config.scales
    reward = sum(terms[k] * scales[k] for k in terms)
    reward = jnp.where(jnp.isfinite(reward), reward, scales["blowup"])
    done = (success | blowup).astype(jnp.float32)
    metrics = {"insertion_depth": jnp.where(blowup, 0.0, depth),
               "success": success.astype(jnp.float32), "blowup": blowup.astype(jnp.float32)}
    return state.replace(pipeline_state=data, obs=obs, reward=reward, done=done,
                         metrics=metrics, info=info)

  # -- pieces that compose in step ---------------------------------------------------

  def _hole_force(self, data: mjx.Data) -> jax.Array:
    """Total normal contact force between peg and hole, N."""
    if self._normal_rows.size == 0:
      return jnp.zeros(())
    roles = jnp.asarray(self._geom_role)[mjx_internals.contacts(data).geom]   # [C, 2]
    between = roles.sum(-1) == 3   # one hole geom and one peg geom
    normal = jnp.sum(mjx_internals.efc_force(data)[self._normal_rows] * self._normal_mask, -1)
    return jnp.sum(jnp.where(between, normal, 0.0))

  def tip_in_hole_frame(self, state: State) -> jax.Array:
    """[3] peg tip in the hole frame of `state`; z < 0 is below the hole surface, m."""
    return self._tip_in_hole_frame(state.pipeline_state, state.info)

  def _tip_in_hole_frame(self, data: mjx.Data, info: dict) -> jax.Array:
    """[3] peg tip in the hole frame; z < 0 is below the hole surface, m."""
    return _rotate_inverse(info["hole_quat"], data.site_xpos[self._peg_tip] - info["hole_pos"])

  def _success(self, tip_local: jax.Array) -> jax.Array:
    lateral = jnp.sqrt(jnp.sum(tip_local[:2] ** 2) + 1e-20)
    return (-tip_local[2] >= self._config.success_depth) & (lateral < self._hole_inner_radius)

  def _observation(self, data: mjx.Data, info: dict) -> dict:
    t = self._config.tactile
    reading = self._sensors.read(data, self._mjx_model.geom_size)
    obs = {
        "tactile": tactile.penalty_forces(reading, t.normal_stiffness, t.shear_stiffness,
                                          t.friction),
        "ft": jnp.concatenate([data.sensordata[self._ft_adr:self._ft_adr + 3],
                               data.sensordata[self._tq_adr:self._tq_adr + 3]]),
        "ee_pose": jnp.concatenate([data.xpos[self._hand_body], data.xquat[self._hand_body]]),
        "gripper_pose": jnp.concatenate([data.xpos[self._gripper_body],
                                         data.xquat[self._gripper_body]]),
    }
    if self._config.audio:
      obs["audio"] = audio.contact_mic(info["hole_force"], 1.0 / self._config.scene.timestep)
    return obs
