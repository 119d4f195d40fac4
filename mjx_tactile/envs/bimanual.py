"""What the two TactileAloha envs share (seed 003): the 14-D action of two floating
grippers, physics substeps, four dense pads with their tactile-only textures, two wrist
F/T sensors, ray-cast depth cameras, latched subtask flags and NaN/blow-up recovery.

Action [14]: per arm (left, then right) [dx, dy, dz, d-roll, d-pitch, d-yaw, gripper] in
[-1, 1]. The first six are deltas of the hand's position-actuator targets, scaled by
`action_scale` (the rotations are an x-y-z Euler chain about the tool centre point); the
gripper is absolute, -1 closed (half gap `finger_close`) to +1 open (`finger_open`).

Observations (dict): `tactile` [4, N, 3] penalty forces (F_n, F_t1, F_t2) of the pads in the
order left a, left b, right a, right b (a: the hand's +y finger); `ft` [2, 6] wrist force and
torque per arm; `qpos` [14] ALOHA-style joint state (per arm six hand joints, then the
finger's half gap); `ee_pose` [2, 7] tool centre points (pos, quat wxyz); `images` {camera:
[H, W]} z-depth in metres (mjx_tactile.cameras), when cameras are enabled.

Subtasks (seed 003, Sec. V-A and Table I): each task defines per-step conditions in the
order the seed reports them; a subtask counts once it holds after every earlier one has
been achieved (a failed Grasp fails Align and Insert too, as in the seed's evaluation).
`metrics` carries each subtask's latched flag; `info["subtask_now"]` the per-step ones.
"""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from brax.envs.base import State
from ml_collections import config_dict
from mujoco import mjx

from mjx_tactile import cameras, tactile
from mjx_tactile.envs import mjx_env
from mjx_tactile.scenes import bimanual as rig

CAMERA_NAMES = rig.CAMERAS
CAMERA_GEOMGROUPS = (True, True, True, False, False, False)


def common_config() -> config_dict.ConfigDict:
  """The fields every bimanual env has (a task adds `scene`, its own fields and rewards)."""
  return config_dict.create(
      ctrl_dt=0.05,                 # s, policy period (seed 003 records at 50 Hz; 5-60 allowed)
      episode_length=200,           # policy steps
      action_scale=config_dict.create(position=0.004, rotation=0.1),  # m, rad per step
      workspace_radius=0.15,        # m, hand targets are clipped to this box around home
      tactile=config_dict.create(
          normal_stiffness=2.0e4,   # N/m per taxel (TacSL penalty k_n)
          shear_stiffness=50.0,     # N s/m per taxel
          friction=1.0,
      ),
      cameras=config_dict.create(
          enabled=True,
          names="top,left_wrist,right_wrist",   # comma-separated, of rig.CAMERAS
          width=32, height=24,      # pixels (<= 64 x 48 keeps a step cheap)
          max_depth=1.0,            # m, far clip
      ),
      blowup_velocity=50.0,         # |qvel| above this ends the episode as a blow-up
  )


def validate_common(cfg: config_dict.ConfigDict, timestep: float) -> None:
  if not 1 / 60 - 1e-9 <= cfg.ctrl_dt <= 0.2 + 1e-9:
    raise ValueError(f"ctrl_dt must be in [1/60, 0.2] s (5 to 60 Hz), got {cfg.ctrl_dt}")
  ratio = cfg.ctrl_dt / timestep
  if abs(ratio - round(ratio)) > 1e-6:
    raise ValueError(f"ctrl_dt ({cfg.ctrl_dt}) must be a multiple of scene.rig.timestep "
                     f"({timestep})")
  if cfg.episode_length < 1:
    raise ValueError(f"episode_length must be >= 1, got {cfg.episode_length}")
  positive = {"tactile.normal_stiffness": cfg.tactile.normal_stiffness,
              "action_scale.position": cfg.action_scale.position,
              "action_scale.rotation": cfg.action_scale.rotation,
              "workspace_radius": cfg.workspace_radius, "blowup_velocity": cfg.blowup_velocity,
              "cameras.max_depth": cfg.cameras.max_depth}
  for field, value in positive.items():
    if not value > 0:
      raise ValueError(f"{field} must be > 0, got {value}")
  for field in ("shear_stiffness", "friction"):
    if not cfg.tactile[field] >= 0:
      raise ValueError(f"tactile.{field} must be >= 0, got {cfg.tactile[field]}")
  names = camera_names(cfg)
  unknown = sorted(set(names) - set(CAMERA_NAMES))
  if unknown or len(set(names)) != len(names):
    raise ValueError(f"cameras.names must be distinct names of {list(CAMERA_NAMES)}, comma-"
                     f"separated, got {cfg.cameras.names!r}")
  for field in ("width", "height"):
    value = cfg.cameras[field]
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= 640:
      raise ValueError(f"cameras.{field} must be an integer number of pixels in [1, 640], "
                       f"got {value!r}")


def camera_names(cfg) -> tuple[str, ...]:
  if not cfg.cameras.enabled:
    return ()
  return tuple(n.strip() for n in cfg.cameras.names.split(",") if n.strip())


class BimanualEnv(mjx_env.MjxEnv):
  """Brax-compatible base. A task subclass sets `_scene`, `SUBTASKS` and implements
  `_initial_qpos` and `_subtask_conditions`."""

  SUBTASKS: tuple[str, ...] = ()

  def __init__(self, config: config_dict.ConfigDict, mj_model: mujoco.MjModel,
               distance_offsets: dict):
    self._config = config
    cfg = config
    self._mj_model = m = mj_model
    self._mjx_model = mjx.put_model(m)
    self._n_substeps = int(round(cfg.ctrl_dt / m.opt.timestep))
    self._sensors = tactile.TactileSensors(m, rig.sensor_names(), distance_offsets)
    name2id = lambda kind, name: mujoco.mj_name2id(m, kind, name)
    act = lambda name: name2id(mujoco.mjtObj.mjOBJ_ACTUATOR, name)
    # Ids are looked up once, here, never inside step.
    self._hand_ctrl = np.array([[act(f"act_{a}_{j}") for j in rig.HAND_JOINTS] for a in rig.ARMS])
    self._finger_ctrl = np.array([[act(f"act_finger_{a}_{f}") for f in rig.FINGERS]
                                  for a in rig.ARMS])
    qadr = lambda joint: int(m.jnt_qposadr[name2id(mujoco.mjtObj.mjOBJ_JOINT, joint)])
    self._hand_qpos = np.array([[qadr(f"{a}_{j}") for j in rig.HAND_JOINTS] for a in rig.ARMS])
    self._finger_qpos = np.array([[qadr(f"finger_{a}_{f}") for f in rig.FINGERS] for a in rig.ARMS])
    self._hand_body = np.array([name2id(mujoco.mjtObj.mjOBJ_BODY, f"{a}_hand") for a in rig.ARMS])
    sensor_adr = lambda name: int(m.sensor_adr[name2id(mujoco.mjtObj.mjOBJ_SENSOR, name)])
    self._ft_adr = np.array([[sensor_adr(f"{a}_wrist_force") + k for k in range(3)] +
                             [sensor_adr(f"{a}_wrist_torque") + k for k in range(3)]
                             for a in rig.ARMS])
    scene_rig = cfg.scene.rig
    self._finger_range = (scene_rig.finger_close, scene_rig.finger_open)
    # groups 0-2, as mujoco.Renderer shows by default: the taxel plates (group 3, 768
    # vertices each) are sensor geometry, and casting rays at them was 99% of a CPU step
    self._cameras = {name: cameras.make_camera(m, name, cfg.cameras.width, cfg.cameras.height,
                                               max_depth=float(cfg.cameras.max_depth),
                                               geomgroup=CAMERA_GEOMGROUPS)
                     for name in camera_names(cfg)}

  # -- Brax Env interface ------------------------------------------------------------

  @property
  def observation_size(self):
    sizes = {"tactile": (4, self._sensors.num_taxels[0], 3), "ft": (2, 6), "qpos": (14,),
             "ee_pose": (2, 7)}
    if self._cameras:
      sizes["images"] = {n: (self._config.cameras.height, self._config.cameras.width)
                         for n in self._cameras}
    return sizes

  @property
  def action_size(self) -> int:
    return 14

  @property
  def camera_names(self) -> tuple[str, ...]:
    return tuple(self._cameras)

  def gripper_half_gap(self, command: jax.Array) -> jax.Array:
    """Finger half gap (m) of a gripper command in [-1, 1] (-1 closed, +1 open)."""
    close, open_ = self._finger_range
    return close + 0.5 * (jnp.clip(command, -1.0, 1.0) + 1.0) * (open_ - close)

  def reset(self, rng: jax.Array, randomization: dict | None = None) -> State:
    values = self.randomization_values(randomization)
    qpos, task_info = self._initial_qpos(rng, values)
    open_ = self._finger_range[1]
    qpos = qpos.at[self._finger_qpos.ravel()].set(open_)
    ctrl = jnp.zeros(self._mj_model.nu).at[self._finger_ctrl.ravel()].set(open_)
    data = mjx.make_data(self._mjx_model).replace(qpos=qpos, ctrl=ctrl)
    data = mjx.forward(self._mjx_model, data)
    info = {**task_info, "target": jnp.zeros((2, 6)), "gripper": jnp.ones((2,)), "rng": rng,
            "init_qpos": data.qpos, "init_ctrl": ctrl,
            "subtask_now": jnp.zeros((len(self.SUBTASKS),), bool),
            "subtask_done": jnp.zeros((len(self.SUBTASKS),), bool),
            "step_count": jnp.zeros((), jnp.int32)}
    info = self._initial_task_state(data, info)
    obs = self._observation(data)
    metrics = {**{n: jnp.zeros(()) for n in self.SUBTASKS}, "blowup": jnp.zeros(())}
    return State(pipeline_state=data, obs=obs, reward=jnp.zeros(()), done=jnp.zeros(()),
                 metrics=metrics, info=info)

  def randomization_values(self, overrides: dict | None = None) -> dict:
    """The config's runtime randomization values, with `overrides` (a subset of its keys,
    values possibly traced) in their place."""
    r = self._config.randomization
    values = {k: r[k] for k in r.keys()}
    unknown = sorted(set(overrides or {}) - set(values))
    if unknown:
      raise ValueError(f"randomization overrides {unknown} are not runtime values; allowed: "
                       f"{sorted(values)}")
    return {**values, **(overrides or {})}

  def step(self, state: State, action: jax.Array) -> State:
    cfg = self._config
    action = jnp.clip(action, -1.0, 1.0).reshape(2, 7)
    scale = jnp.array([cfg.action_scale.position] * 3 + [cfg.action_scale.rotation] * 3)
    lim = jnp.array([cfg.workspace_radius] * 3 + [2 * jnp.pi] * 3)
    target = jnp.clip(state.info["target"] + action[:, :6] * scale, -lim, lim)
    gap = self.gripper_half_gap(action[:, 6])
    ctrl = state.pipeline_state.ctrl.at[self._hand_ctrl.ravel()].set(target.ravel())
    ctrl = ctrl.at[self._finger_ctrl.ravel()].set(jnp.repeat(gap, 2))
    data = state.pipeline_state.replace(ctrl=ctrl)
    data = self._physics(data)

    blowup = self._blown_up(data)
    data = self._recover(data, state.info, blowup)
    info = {**state.info, "step_count": state.info["step_count"] + 1,
            "target": jnp.where(blowup, 0.0, target),
            "gripper": jnp.where(blowup, 1.0, action[:, 6])}
    obs = self._observation(data)
    obs = jax.tree.map(lambda x: jnp.where(blowup, jnp.zeros_like(x), x), obs)

    now, info = self._subtask_conditions(data, info)
    now = now & ~blowup
    done_before = state.info["subtask_done"]
    earlier = jnp.concatenate([jnp.ones((1,), bool), jnp.cumprod(done_before[:-1]).astype(bool)])
    subtask_done = done_before | (now & earlier)
    info = {**info, "subtask_now": now, "subtask_done": subtask_done}

    terms = {n: subtask_done[i].astype(jnp.float32) for i, n in enumerate(self.SUBTASKS)}
    terms["blowup"] = blowup.astype(jnp.float32)
    scales = cfg.reward_config.scales
    reward = sum(terms[k] * scales[k] for k in terms)
    reward = jnp.where(jnp.isfinite(reward), reward, scales["blowup"])
    done = (subtask_done[-1] | blowup).astype(jnp.float32)
    metrics = terms
    return state.replace(pipeline_state=data, obs=obs, reward=reward, done=done,
                         metrics=metrics, info=info)

  # -- pieces that compose in step ---------------------------------------------------

  def tactile_reading(self, data: mjx.Data) -> tactile.TaxelReading:
    """Depth [4, N] (textures included) and slip [4, N, 2] of the four pads."""
    return self._sensors.read(data)

  def render(self, data: mjx.Data) -> dict:
    """{camera: [H, W]} z-depth images of one scene, m."""
    return {n: cameras.render(cam, self._mjx_model, data).depth for n, cam in self._cameras.items()}

  def _observation(self, data: mjx.Data) -> dict:
    t = self._config.tactile
    reading = self.tactile_reading(data)
    qpos = jnp.concatenate([data.qpos[self._hand_qpos], data.qpos[self._finger_qpos[:, :1]]],
                           axis=1)
    obs = {
        "tactile": tactile.penalty_forces(reading, t.normal_stiffness, t.shear_stiffness,
                                          t.friction),
        "ft": data.sensordata[self._ft_adr],
        "qpos": qpos.ravel(),
        "ee_pose": jnp.concatenate([data.xpos[self._hand_body], data.xquat[self._hand_body]],
                                   axis=1),
    }
    if self._cameras:
      obs["images"] = self.render(data)
    return obs

  # -- what a task defines -----------------------------------------------------------

  def _initial_qpos(self, rng: jax.Array, values: dict) -> tuple[jax.Array, dict]:
    """(qpos [nq] of a fresh episode, task entries of info)."""
    raise NotImplementedError

  def _initial_task_state(self, data: mjx.Data, info: dict) -> dict:
    return info

  def _subtask_conditions(self, data: mjx.Data, info: dict) -> tuple[jax.Array, dict]:
    """([len(SUBTASKS)] bool: whether each subtask's condition holds at this step, info
    with the task's own running state updated)."""
    raise NotImplementedError
