"""ContourWipe: wipe along a body part's surface with a visuo-tactile bathing tool (seed 004).

A body-part surrogate (`scene.part`, scenes/contour_wipe.py) lies on a bed in a pose drawn
per episode from `poses` (supine, prone, flexed, lateral; seed 004 IV-B) with randomised
joint angles; the tool starts hovering over a start point drawn along the part (seed 004
III-C.3) and must wipe along the surface to the end of the wipe segment, `wipe_length`
further on, keeping contact. The part, the pose's angles, the start point, the hover
height and the tool's tilt are traced: one compile per `scene.part` serves every draw
and every pose (`reset(rng, randomization={"pose": k})` picks one).

Action [6] in [-1, 1] (seed 004 III-C.2): a delta translation (times `max_translation` m)
and an axis-angle delta rotation (times `max_rotation` rad) from the current end-effector
pose; the result is the hand's target pose, sent to its position actuators. The seed does
not name the deltas' frame; `action_frame` "tool" (the default) expresses both in the
end-effector's own frame (x along the wipe, z out of the pad at the start), so that a
wipe's command does not depend on the part's heading; "world" in the world frame. One env
step is `ctrl_dt` = 0.1 s (the seed records every 0.1 s).

Observations (dict, seed 004 III-C.1):
- `depth` [H, W]: z-depth of the tool camera, m (max_depth where nothing is seen);
- `tactile` [h, w]: the pad's taxel depth minus the first frame's, m (the seed subtracts
  the initial raw frame);
- `proprio` [7]: end-effector position (3, m) and quaternion (4, w x y z) relative to the
  episode's start pose, both in the start frame.

Per step in `info`: `contact` (the pad touches the part), `normal_force` (the pad's summed
tactile F_n = k_n sum(depth), N), `contact_force` (MuJoCo's pad-part normal contact force,
N: the seed's wrist F/T, for evaluation), `progress` in [0, 1] (the tool's projection on
the wiped segment's axis, from the start point to the end of the wipe), and `outcome`
(OUTCOMES index, `classify_outcome` of the episode so far).
"""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from brax.envs.base import State
from ml_collections import config_dict
from mujoco import mjx

from core.numerics import safe_norm
from mjx_tactile import cameras, mjx_internals, tactile
from mjx_tactile.envs import mjx_env
from mjx_tactile.scenes import contour_wipe as scene

OUTCOMES = ("completed", "partially_bathed", "failed")   # seed 004 IV-B
COMPLETED, PARTIAL, FAILED = 0, 1, 2
POSES = ("supine", "prone", "flexed", "lateral")
ACTION_FRAMES = ("tool", "world")
CAMERA_GEOMGROUPS = (True, True, True, False, False, False)   # not the taxel plate (group 3)
_RAY_START = 1.0   # m above the mattress: where the surface rays start


def default_config() -> config_dict.ConfigDict:
  return config_dict.create(
      scene=scene.default_config(),
      ctrl_dt=0.1,                  # s, policy period (seed 004 records every 0.1 s)
      episode_length=150,           # policy steps
      max_translation=0.01,         # m per step at |a| = 1
      max_rotation=0.1,             # rad per step at |a| = 1
      action_frame="tool",          # the deltas' frame: "tool" (end effector) or "world"
      workspace_radius=0.4,         # m, targets clipped to this box around the hand's home
      max_tilt=1.2,                 # rad, each hinge target clipped to +-max_tilt
      poses="supine",               # comma-separated POSES; each episode draws one
      wipe_length=0.15,             # m along the part's axis, start point to end
      randomization=config_dict.create(
          yaw_max=0.15,             # rad, the part's heading about world z
          roll_noise=0.15,          # rad, about its axis, around the pose's roll
          supine_pitch_max=0.05,    # rad, part_a raised (supine, prone, lateral)
          supine_flex_max=0.15,     # rad, elbow or knee (supine, prone, lateral)
          flexed_pitch_min=0.2,     # rad, part_a raised in the flexed pose
          flexed_pitch_max=0.5,
          flexed_flex_min=0.5,      # rad, elbow or knee in the flexed pose
          flexed_flex_max=1.0,
          hover_min=0.015,          # m, the tool's start above the start point
          hover_max=0.035,
          tilt_max=0.1,             # rad, the tool's start tilt from the surface normal
      ),
      camera=config_dict.create(width=32, height=18, max_depth=0.5),   # pixels, m
      tactile=config_dict.create(
          # N/m per taxel: the summed F_n is MuJoCo's contact force on the upper arm's
          # middle (4.4 N at 5 N, 9.1 N at 9 N with the default contact, ~0.5 mm deep); a
          # proxy elsewhere (a narrow forearm capsule reads ~2.5x less)
          normal_stiffness=17.0,
          shear_stiffness=5.0,      # N s/m per taxel (k_t, on the slip speed; recorded only)
      ),
      contact_threshold=0.05,       # N of summed F_n that counts as contact
      outcome=config_dict.create(
          complete_progress=0.95,   # progress that counts as wiped to the end
          contact_fraction=0.9,     # of the steps from first contact to there, in contact
          partial_progress=0.2,     # progress wiped in contact that counts as partial
      ),
      force_limit=10.0,             # N, the seed's safe bound (seed 004 III-C.3)
      blowup_velocity=50.0,         # |qvel| above this ends the episode as a blow-up
      reward_config=config_dict.create(
          scales=config_dict.create(wipe=10.0, contact=0.05, force=-1.0, completed=5.0,
                                    blowup=-10.0),
      ),
  )


def pose_names(cfg) -> tuple[str, ...]:
  return tuple(p.strip() for p in cfg.poses.split(",") if p.strip())


def _validate(cfg: config_dict.ConfigDict) -> None:
  known = set(default_config().keys())
  unknown = set(cfg.keys()) - known
  if unknown:
    raise ValueError(f"unknown ContourWipe field(s) {sorted(unknown)}; known: {sorted(known)}")
  scene.validate(cfg.scene)
  if not 0.02 - 1e-9 <= cfg.ctrl_dt <= 0.2 + 1e-9:
    raise ValueError(f"ctrl_dt must be in [0.02, 0.2] s (5 to 50 Hz), got {cfg.ctrl_dt}")
  ratio = cfg.ctrl_dt / cfg.scene.timestep
  if abs(ratio - round(ratio)) > 1e-6:
    raise ValueError(f"ctrl_dt ({cfg.ctrl_dt}) must be a multiple of scene.timestep "
                     f"({cfg.scene.timestep})")
  if cfg.episode_length < 1:
    raise ValueError(f"episode_length must be >= 1, got {cfg.episode_length}")
  if cfg.action_frame not in ACTION_FRAMES:
    raise ValueError(f"action_frame must be one of {ACTION_FRAMES}, got {cfg.action_frame!r}")
  names = pose_names(cfg)
  if not names or set(names) - set(POSES) or len(set(names)) != len(names):
    raise ValueError(f"poses must be distinct names of {POSES}, comma-separated, got "
                     f"{cfg.poses!r}")
  lo, hi = scene.geometry(cfg.scene).wipe_range
  if not 0.02 <= cfg.wipe_length <= hi - lo:
    raise ValueError(f"wipe_length must be in [0.02, {hi - lo:.3f}] m for part "
                     f"{cfg.scene.part!r} (its wipe range), got {cfg.wipe_length}")
  positive = {"max_translation": cfg.max_translation, "max_rotation": cfg.max_rotation,
              "workspace_radius": cfg.workspace_radius, "max_tilt": cfg.max_tilt,
              "tactile.normal_stiffness": cfg.tactile.normal_stiffness,
              "tactile.shear_stiffness": cfg.tactile.shear_stiffness,
              "contact_threshold": cfg.contact_threshold, "force_limit": cfg.force_limit,
              "blowup_velocity": cfg.blowup_velocity,
              "camera.max_depth": cfg.camera.max_depth}
  for field, value in positive.items():
    if not value > 0:
      raise ValueError(f"{field} must be > 0, got {value}")
  if cfg.max_translation > 0.05:
    raise ValueError(f"max_translation must be in (0, 0.05] m per step, got {cfg.max_translation}")
  if cfg.max_rotation > 0.5:
    raise ValueError(f"max_rotation must be in (0, 0.5] rad per step, got {cfg.max_rotation}")
  if cfg.max_tilt >= np.pi / 2:
    raise ValueError(f"max_tilt must be in (0, pi/2) rad (the hinge chain's gimbal lock), got "
                     f"{cfg.max_tilt}")
  for field in ("width", "height"):
    value = cfg.camera[field]
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= 640:
      raise ValueError(f"camera.{field} must be an integer number of pixels in [1, 640], "
                       f"got {value!r}")
  r = cfg.randomization
  for field in ("yaw_max", "roll_noise", "supine_pitch_max", "supine_flex_max", "tilt_max"):
    if not 0 <= r[field] <= 0.5:
      raise ValueError(f"randomization.{field} must be in [0, 0.5] rad, got {r[field]}")
  for low, high, bound in (("flexed_pitch_min", "flexed_pitch_max", 0.8),
                           ("flexed_flex_min", "flexed_flex_max", 1.6),
                           ("hover_min", "hover_max", 0.1)):
    if not 0 <= r[low] <= r[high] <= bound:
      raise ValueError(f"randomization.{low} and {high} must satisfy 0 <= {low} <= {high} <= "
                       f"{bound}, got {r[low]}, {r[high]}")
  o = cfg.outcome
  if not 0 < o.partial_progress < o.complete_progress <= 1:
    raise ValueError(f"outcome.partial_progress and complete_progress must satisfy 0 < "
                     f"partial_progress < complete_progress <= 1, got {o.partial_progress}, "
                     f"{o.complete_progress}")
  if not 0 < o.contact_fraction <= 1:
    raise ValueError(f"outcome.contact_fraction must be in (0, 1], got {o.contact_fraction}")


def classify_outcome(contact: jax.Array, progress: jax.Array, config) -> jax.Array:
  """[] int32 OUTCOMES index of an episode from its traces contact [T] (bool) and progress
  [T] in [0, 1] (seed 004 IV-B); `config` is the env config (its `outcome` fields).

  - Completed: progress reaches `complete_progress` at a step in contact, and the pad was
    in contact for at least `contact_fraction` of the steps from the first contact to that
    step (both included): it wiped along the surface to the end keeping contact;
  - Partially bathed: otherwise, if the progress at some step in contact reached
    `partial_progress`: it wiped part of it, then left the body (or lost contact on the way);
  - Failed: the rest (no contact, or no wiping while in contact).
  Steps not yet taken may be padded with contact False and progress 0.
  """
  o = config.outcome
  contact = jnp.asarray(contact, bool)
  progress = jnp.asarray(progress, jnp.float32)
  if contact.shape[0] == 0:
    return jnp.asarray(FAILED, jnp.int32)
  steps = jnp.arange(contact.shape[0])
  touched = jnp.any(contact)
  first = jnp.argmax(contact)
  at_end = contact & (progress >= o.complete_progress)
  reached = jnp.any(at_end)
  end = jnp.argmax(at_end)
  window = (steps >= first) & (steps <= end)
  fraction = jnp.sum(contact & window) / jnp.maximum(jnp.sum(window), 1)
  completed = touched & reached & (fraction >= o.contact_fraction)
  wiped = jnp.max(jnp.where(contact, progress, 0.0), initial=0.0)
  partial = touched & (wiped >= o.partial_progress)
  return jnp.where(completed, COMPLETED, jnp.where(partial, PARTIAL, FAILED)).astype(jnp.int32)


# -- rotations (w x y z quaternions, matrices acting on column vectors) ---------------

def quat_mul(a: jax.Array, b: jax.Array) -> jax.Array:
  w1, v1, w2, v2 = a[0], a[1:], b[0], b[1:]
  return jnp.concatenate([(w1 * w2 - v1 @ v2)[None], w1 * v2 + w2 * v1 + jnp.cross(v1, v2)])


def quat_conj(q: jax.Array) -> jax.Array:
  return q * jnp.array([1.0, -1.0, -1.0, -1.0])


def axis_angle_quat(rotvec: jax.Array) -> jax.Array:
  """[4] quaternion of the rotation vector `rotvec` [3] (axis times angle, rad)."""
  angle = safe_norm(rotvec)
  axis = rotvec / jnp.maximum(angle, 1e-12)
  return jnp.concatenate([jnp.cos(angle / 2)[None], jnp.sin(angle / 2) * axis])


def quat_to_mat(q: jax.Array) -> jax.Array:
  w, x, y, z = q
  return jnp.array([
      [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
      [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
      [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def mat_to_quat(r: jax.Array) -> jax.Array:
  """[4] unit quaternion (w >= 0) of rotation matrix `r` [3, 3] (Shepperd's method)."""
  trace = jnp.trace(r)
  cands = jnp.stack([
      jnp.array([1 + trace, r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]]),
      jnp.array([r[2, 1] - r[1, 2], 1 + r[0, 0] - r[1, 1] - r[2, 2], r[0, 1] + r[1, 0],
                 r[0, 2] + r[2, 0]]),
      jnp.array([r[0, 2] - r[2, 0], r[0, 1] + r[1, 0], 1 - r[0, 0] + r[1, 1] - r[2, 2],
                 r[1, 2] + r[2, 1]]),
      jnp.array([r[1, 0] - r[0, 1], r[0, 2] + r[2, 0], r[1, 2] + r[2, 1],
                 1 - r[0, 0] - r[1, 1] + r[2, 2]])])
  best = jnp.argmax(jnp.array([trace, r[0, 0], r[1, 1], r[2, 2]]))
  q = cands[best]
  q = q / safe_norm(q)
  return jnp.where(q[0] < 0, -q, q)


def rot_x(a):
  c, s = jnp.cos(a), jnp.sin(a)
  return jnp.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a):
  c, s = jnp.cos(a), jnp.sin(a)
  return jnp.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a):
  c, s = jnp.cos(a), jnp.sin(a)
  return jnp.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def euler_xyz(r: jax.Array) -> jax.Array:
  """[3] hinge angles (a, b, c) of the hand's x-y-z chain with R = Rx(a) Ry(b) Rz(c)."""
  b = jnp.arcsin(jnp.clip(r[0, 2], -1.0, 1.0))
  a = jnp.arctan2(-r[1, 2], r[2, 2])
  c = jnp.arctan2(-r[0, 1], r[0, 0])
  return jnp.stack([a, b, c])


def rotation_vector(r: jax.Array) -> jax.Array:
  """[3] axis times angle of rotation matrix `r` [3, 3] (angle < pi)."""
  q = mat_to_quat(r)
  sin_half = jnp.sqrt(jnp.sum(q[1:] ** 2) + 1e-20)
  return 2.0 * jnp.arctan2(sin_half, q[0]) * q[1:] / sin_half


def frame_from_normal(normal: jax.Array, forward: jax.Array) -> jax.Array:
  """[3, 3] tool orientation with its z along `normal` (the pad, facing -z, on the surface)
  and its x along `forward` projected on the tangent plane."""
  z = normal / safe_norm(normal)
  x = forward - (forward @ z) * z
  x = x / safe_norm(x)
  return jnp.stack([x, jnp.cross(z, x), z], axis=1)


# -- the part's surface, from its capsules (privileged geometry) ----------------------

def ray_capsules(origin: jax.Array, direction: jax.Array, start: jax.Array, end: jax.Array,
                 radius: jax.Array) -> tuple[jax.Array, jax.Array]:
  """Nearest hit of a ray with capsules start, end [C, 3], radius [C]: (distance [] (inf
  for none), outward normal [3] there). `direction` is a unit vector."""
  ba = end - start
  oa = origin - start
  baba = jnp.sum(ba * ba, -1)
  bard = ba @ direction
  baoa = jnp.sum(ba * oa, -1)
  rdoa = oa @ direction
  oaoa = jnp.sum(oa * oa, -1)
  a = baba - bard * bard
  b = baba * rdoa - baoa * bard
  c = baba * oaoa - baoa * baoa - radius * radius * baba
  h = b * b - a * c
  t_side = (-b - jnp.sqrt(jnp.maximum(h, 0.0))) / jnp.where(jnp.abs(a) > 1e-12, a, 1.0)
  y = baoa + t_side * bard
  side_hit = (h >= 0) & (jnp.abs(a) > 1e-12) & (y > 0) & (y < baba) & (t_side >= 0)
  cap_centre = jnp.where((y <= 0)[:, None], start, end)
  oc = origin - cap_centre
  bc = oc @ direction
  cc = jnp.sum(oc * oc, -1) - radius * radius
  hc = bc * bc - cc
  t_cap = -bc - jnp.sqrt(jnp.maximum(hc, 0.0))
  cap_hit = (hc >= 0) & (t_cap >= 0)
  t = jnp.where(side_hit, t_side, jnp.where(cap_hit, t_cap, jnp.inf))
  k = jnp.argmin(t)
  point = origin + jnp.where(jnp.isfinite(t[k]), t[k], 0.0) * direction
  s = jnp.clip(jnp.sum((point - start[k]) * ba[k]) / jnp.maximum(baba[k], 1e-12), 0.0, 1.0)
  normal = point - (start[k] + s * ba[k])
  return t[k], normal / safe_norm(normal)


class ContourWipe(mjx_env.MjxEnv):
  """Brax-compatible env: `reset(rng) -> State`, `step(state, action) -> State`."""

  def __init__(self, config: config_dict.ConfigDict | None = None):
    self._config = config if config is not None else default_config()
    _validate(self._config)
    cfg = self._config
    self._mj_model = m = scene.load(cfg.scene)
    self._mjx_model = mjx.put_model(m)
    self._n_substeps = int(round(cfg.ctrl_dt / cfg.scene.timestep))
    self._sensors = tactile.TactileSensors(m, [scene.TACTILE_SENSOR])
    self._grid = self._sensors.grid_index(0)
    name2id = lambda kind, name: mujoco.mj_name2id(m, kind, name)
    # Ids are looked up once, here, never inside step.
    self._hand_ctrl = np.array([name2id(mujoco.mjtObj.mjOBJ_ACTUATOR, f"act_{j}")
                                for j in scene.HAND_JOINTS])
    self._hand_qpos = np.array([m.jnt_qposadr[name2id(mujoco.mjtObj.mjOBJ_JOINT, j)]
                                for j in scene.HAND_JOINTS])
    self._hand_body = name2id(mujoco.mjtObj.mjOBJ_BODY, "hand")
    self._ft_adr = np.concatenate([
        m.sensor_adr[name2id(mujoco.mjtObj.mjOBJ_SENSOR, n)] + np.arange(3)
        for n in ("wrist_force", "wrist_torque")])
    self._home = scene.hand_home(cfg.scene).astype(np.float32)
    self._num_segments = scene.num_segments(cfg.scene)
    self._mocap = np.array([m.body_mocapid[name2id(mujoco.mjtObj.mjOBJ_BODY, s)]
                            for s in scene.SEGMENTS[:self._num_segments]])
    caps = scene.capsule_arrays(cfg.scene)
    self._caps = {k: jnp.asarray(v, jnp.float32 if v.dtype.kind == "f" else jnp.int32)
                  for k, v in caps.items()}
    self._geometry = scene.geometry(cfg.scene)
    self._pose_ids = np.array([POSES.index(p) for p in pose_names(cfg)], np.int32)
    # The pad is the only geom that collides, so every contact slot is a pad-part one; a
    # condim-3 pyramidal contact has 4 efc rows whose forces sum to the normal force.
    contact = mjx_internals.contacts(mjx.make_data(self._mjx_model))
    self._pad_efc = np.asarray(contact.efc_address)[:, None] + np.arange(4)[None]
    self._camera = cameras.make_camera(m, scene.CAMERA, cfg.camera.width, cfg.camera.height,
                                       max_depth=float(cfg.camera.max_depth),
                                       geomgroup=CAMERA_GEOMGROUPS, bodyexclude=("hand", "tool"))

  # -- Brax Env interface ------------------------------------------------------------

  @property
  def observation_size(self):
    c = self._config.camera
    return {"depth": (c.height, c.width), "tactile": tuple(self._grid.shape), "proprio": (7,)}

  @property
  def action_size(self) -> int:
    return 6

  @property
  def camera(self) -> cameras.RayCamera:
    return self._camera

  @property
  def hand_body(self) -> int:
    """Body id of the hand, whose origin and frame are the tool centre point's."""
    return self._hand_body

  @property
  def home(self) -> np.ndarray:
    """[3] world position of the tool centre point with every hand joint at 0, m."""
    return self._home

  # -- the part's pose and surface ---------------------------------------------------

  def segment_poses(self, rng: jax.Array, pose: jax.Array) -> tuple[jax.Array, jax.Array]:
    """World origins [S, 3] and rotations [S, 3, 3] of the part's segments for POSES index
    `pose` (traced), its angles drawn from `rng`."""
    r = self._config.randomization
    k_yaw, k_roll, k_pitch, k_flex, k_side = jax.random.split(rng, 5)
    u = lambda k, lo, hi: jax.random.uniform(k, (), minval=lo, maxval=hi)
    flexed = pose == POSES.index("flexed")
    side = jnp.where(jax.random.bernoulli(k_side), 1.0, -1.0)
    roll = jnp.select([pose == POSES.index("prone"), pose == POSES.index("lateral")],
                      [jnp.pi, side * jnp.pi / 2], 0.0) + u(k_roll, -r.roll_noise, r.roll_noise)
    pitch = jnp.where(flexed, u(k_pitch, r.flexed_pitch_min, r.flexed_pitch_max),
                      u(k_pitch, 0.0, r.supine_pitch_max))
    flex = jnp.where(flexed, u(k_flex, r.flexed_flex_min, r.flexed_flex_max),
                     u(k_flex, 0.0, r.supine_flex_max))
    yaw = rot_z(u(k_yaw, -r.yaw_max, r.yaw_max))
    # raising part_a about its proximal end turns its +x up: a rotation of -pitch about y
    rot_a = yaw @ rot_y(-pitch) @ rot_x(roll)
    origin = jnp.asarray(scene.canonical_segment_poses(self._config.scene)[0], jnp.float32)
    origins, rots = [origin], [rot_a]
    if self._num_segments == 2:
      origins.append(origin + rot_a[:, 0] * self._geometry.a_length)
      rots.append(yaw @ rot_y(flex - pitch) @ rot_x(roll))
    return jnp.stack(origins), jnp.stack(rots)

  def world_capsules(self, origins: jax.Array, rots: jax.Array):
    """Capsule start, end [C, 3] and radius [C] in the world for segment poses [S, ...]."""
    seg = self._caps["segment"]
    place = lambda p: origins[seg] + jnp.einsum("cij,cj->ci", rots[seg], p)
    return place(self._caps["start"]), place(self._caps["end"]), self._caps["radius"]

  def surface_below(self, capsules, point: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """The part's surface straight below world `point` [3] (a ray down from above the bed):
    (surface point [3], outward normal [3], hit [] bool)."""
    origin = jnp.array([point[0], point[1], _RAY_START])
    t, normal = ray_capsules(origin, jnp.array([0.0, 0.0, -1.0]), *capsules)
    hit = jnp.isfinite(t)
    return origin - jnp.where(hit, t, _RAY_START) * jnp.array([0.0, 0.0, 1.0]), normal, hit

  def wipe_line(self, info: dict, s: jax.Array) -> jax.Array:
    """[3] the point `s` m along the wipe from its start, on the wiped segment's axis
    shifted by its lateral offset (below the surface: `surface_below` finds the surface)."""
    return info["wipe_start"] + s * info["wipe_axis"] + info["wipe_offset"]

  # -- reset and step ----------------------------------------------------------------

  def reset(self, rng: jax.Array, randomization: dict | None = None) -> State:
    """A fresh episode. `randomization` may hold "pose" (a traced POSES index) to replace
    the draw from `poses`."""
    cfg, r = self._config, self._config.randomization
    unknown = sorted(set(randomization or {}) - {"pose"})
    if unknown:
      raise ValueError(f"randomization overrides {unknown} are not runtime values; allowed: "
                       "['pose']")
    k_pose, k_angles, k_start, k_hover, k_tilt_axis, k_tilt = jax.random.split(rng, 6)
    pose = jnp.asarray(self._pose_ids)[jax.random.randint(k_pose, (), 0, len(self._pose_ids))]
    if randomization and "pose" in randomization:
      pose = jnp.asarray(randomization["pose"], jnp.int32)
    origins, rots = self.segment_poses(k_angles, pose)
    g = self._geometry
    seg = g.wipe_segment
    lo, hi = g.wipe_range
    s0 = jax.random.uniform(k_start, (), minval=lo, maxval=hi - cfg.wipe_length)
    axis = rots[seg][:, 0]
    info = {"wipe_start": origins[seg] + s0 * axis, "wipe_axis": axis,
            "wipe_offset": rots[seg][:, 1] * g.wipe_offset}
    capsules = self.world_capsules(origins, rots)
    surface, normal, _ = self.surface_below(capsules, self.wipe_line(info, 0.0))
    hover = jax.random.uniform(k_hover, (), minval=r.hover_min, maxval=r.hover_max)
    tilt_dir = jax.random.normal(k_tilt_axis, (3,))
    tilt = axis_angle_quat(tilt_dir / safe_norm(tilt_dir)
                           * jax.random.uniform(k_tilt, (), minval=0.0, maxval=r.tilt_max))
    start_rot = quat_to_mat(tilt) @ frame_from_normal(normal, axis)
    start_pos = surface + hover * normal
    target = jnp.concatenate([start_pos - jnp.asarray(self._home), euler_xyz(start_rot)])
    m = self._mjx_model
    quats = jax.vmap(mat_to_quat)(rots)
    data = mjx.make_data(m).replace(
        qpos=jnp.asarray(self._mj_model.qpos0, jnp.float32).at[self._hand_qpos].set(target),
        ctrl=jnp.zeros(self._mj_model.nu).at[self._hand_ctrl].set(target),
        mocap_pos=jnp.zeros((self._mj_model.nmocap, 3)).at[self._mocap].set(origins),
        mocap_quat=jnp.zeros((self._mj_model.nmocap, 4)).at[self._mocap].set(quats))
    data = mjx.forward(m, data)
    depth0 = self._sensors.read(data).depth[0]
    steps = cfg.episode_length
    info = {**info, "pose": pose, "wipe_length": jnp.asarray(cfg.wipe_length, jnp.float32),
            "segment_pos": origins, "segment_rot": rots,
            "start_pos": data.xpos[self._hand_body], "start_quat": data.xquat[self._hand_body],
            "taxel_depth0": depth0, "target": target, "rng": rng,
            "init_qpos": data.qpos, "init_ctrl": data.ctrl,
            "contact_trace": jnp.zeros((steps,), bool), "progress_trace": jnp.zeros((steps,)),
            "step_count": jnp.zeros((), jnp.int32)}   # not "steps": brax's EpisodeWrapper's
    sensed = self._sense(data, info)
    info = {**info, **sensed, "outcome": jnp.asarray(FAILED, jnp.int32)}
    obs = self._observation(data, info)
    metrics = {"progress": sensed["progress"], "normal_force": sensed["normal_force"],
               "contact": sensed["contact"].astype(jnp.float32), "completed": jnp.zeros(()),
               "blowup": jnp.zeros(())}
    return State(pipeline_state=data, obs=obs, reward=jnp.zeros(()), done=jnp.zeros(()),
                 metrics=metrics, info=info)

  def action_to_target(self, data: mjx.Data, action: jax.Array) -> jax.Array:
    """[6] hand joint targets (slides: offsets from home, m; hinges: the x-y-z chain's
    angles, rad) of `action` [6] from the current end-effector pose (seed 004 III-C.2), in
    `action_frame`: tool, p' = p + R d and R' = R exp([w]); world, p' = p + d and
    R' = exp([w]) R."""
    cfg = self._config
    action = jnp.clip(action, -1.0, 1.0)
    now_pos, now_rot = data.xpos[self._hand_body], data.xmat[self._hand_body]
    delta_pos = cfg.max_translation * action[:3]
    delta_rot = quat_to_mat(axis_angle_quat(cfg.max_rotation * action[3:]))
    if cfg.action_frame == "tool":
      pos, rot = now_pos + now_rot @ delta_pos, now_rot @ delta_rot
    else:
      pos, rot = now_pos + delta_pos, delta_rot @ now_rot
    lim = jnp.array([cfg.workspace_radius] * 3 + [cfg.max_tilt] * 2 + [jnp.pi])
    return jnp.clip(jnp.concatenate([pos - jnp.asarray(self._home), euler_xyz(rot)]), -lim, lim)

  def delta_action(self, data: mjx.Data, goal_pos: jax.Array, goal_rot: jax.Array) -> jax.Array:
    """[6] the action (unclipped) that `action_to_target` turns into world pose `goal_pos`
    [3], `goal_rot` [3, 3] from the current end-effector pose, in `action_frame` (rotations
    below pi)."""
    cfg = self._config
    now_pos, now_rot = data.xpos[self._hand_body], data.xmat[self._hand_body]
    if cfg.action_frame == "tool":
      delta_pos, delta_rot = now_rot.T @ (goal_pos - now_pos), now_rot.T @ goal_rot
    else:
      delta_pos, delta_rot = goal_pos - now_pos, goal_rot @ now_rot.T
    return jnp.concatenate([delta_pos / cfg.max_translation,
                            rotation_vector(delta_rot) / cfg.max_rotation])

  def step(self, state: State, action: jax.Array) -> State:
    cfg = self._config
    target = self.action_to_target(state.pipeline_state, action)
    data = state.pipeline_state.replace(
        ctrl=state.pipeline_state.ctrl.at[self._hand_ctrl].set(target))
    data = self._physics(data)
    blowup = self._blown_up(data)
    data = self._recover(data, state.info, blowup)
    info = {**state.info, "target": jnp.where(blowup, state.info["init_ctrl"][self._hand_ctrl],
                                              target)}
    sensed = self._sense(data, info)
    contact = sensed["contact"] & ~blowup
    k = jnp.minimum(state.info["step_count"], cfg.episode_length - 1)
    contact_trace = info["contact_trace"].at[k].set(contact)
    progress_trace = info["progress_trace"].at[k].set(sensed["progress"])
    outcome = classify_outcome(contact_trace, progress_trace, cfg)
    info = {**info, **sensed, "contact": contact, "outcome": outcome,
            "contact_trace": contact_trace, "progress_trace": progress_trace,
            "step_count": state.info["step_count"] + 1}
    obs = self._observation(data, info)
    obs = jax.tree.map(lambda x: jnp.where(blowup, jnp.zeros_like(x), x), obs)

    completed = outcome == COMPLETED
    gain = sensed["progress"] - state.info["progress"]
    terms = {"wipe": jnp.where(contact, gain, 0.0), "contact": contact.astype(jnp.float32),
             "force": jnp.maximum(sensed["normal_force"] - cfg.force_limit, 0.0) / cfg.force_limit,
             "completed": completed.astype(jnp.float32), "blowup": blowup.astype(jnp.float32)}
    scales = cfg.reward_config.scales
    reward = sum(terms[n] * scales[n] for n in terms)
    reward = jnp.where(jnp.isfinite(reward), reward, scales["blowup"])
    done = (completed | blowup | ~jnp.isfinite(reward)).astype(jnp.float32)
    metrics = {"progress": sensed["progress"], "normal_force": sensed["normal_force"],
               "contact": contact.astype(jnp.float32), "completed": completed.astype(jnp.float32),
               "blowup": blowup.astype(jnp.float32)}
    return state.replace(pipeline_state=data, obs=obs, reward=reward, done=done,
                         metrics=metrics, info=info)

  # -- pieces that compose in step ---------------------------------------------------

  def taxel_depth(self, data: mjx.Data) -> jax.Array:
    """[N] the pad's taxel depths, m (C MuJoCo's tactile convention)."""
    return self._sensors.read(data).depth[0]

  def taxel_forces(self, data: mjx.Data) -> jax.Array:
    """[N, 3] the pad's per-taxel TacSL penalty forces (F_n, F_t1, F_t2), N, with the
    pad's friction as the shear cap."""
    t = self._config.tactile
    return tactile.penalty_forces(self._sensors.read(data), t.normal_stiffness,
                                  t.shear_stiffness, self._config.scene.pad_friction)[0]

  def contact_force(self, data: mjx.Data) -> jax.Array:
    """[] MuJoCo's normal contact force between the pad and the part (pyramid rows summed), N."""
    return jnp.sum(mjx_internals.efc_force(data)[self._pad_efc])

  def progress(self, data: mjx.Data, info: dict) -> jax.Array:
    """[] the tool's projection on the wiped axis, 0 at the start point, 1 at the end."""
    along = (data.xpos[self._hand_body] - info["wipe_start"]) @ info["wipe_axis"]
    return jnp.clip(along / info["wipe_length"], 0.0, 1.0)

  def _sense(self, data: mjx.Data, info: dict) -> dict:
    normal_force = self._config.tactile.normal_stiffness * jnp.sum(self.taxel_depth(data))
    return {"normal_force": normal_force, "contact_force": self.contact_force(data),
            "contact": normal_force > self._config.contact_threshold,
            "progress": self.progress(data, info), "ft": data.sensordata[self._ft_adr]}

  def render_depth(self, data: mjx.Data) -> jax.Array:
    """[H, W] the tool camera's z-depth, m."""
    return cameras.render(self._camera, self._mjx_model, data).depth

  def _observation(self, data: mjx.Data, info: dict) -> dict:
    depth = self.taxel_depth(data) - info["taxel_depth0"]
    start_rot = quat_to_mat(info["start_quat"])
    rel_pos = start_rot.T @ (data.xpos[self._hand_body] - info["start_pos"])
    rel_quat = quat_mul(quat_conj(info["start_quat"]), data.xquat[self._hand_body])
    return {"depth": self.render_depth(data), "tactile": depth[jnp.asarray(self._grid)],
            "proprio": jnp.concatenate([rel_pos, rel_quat])}
