"""The bed-bathing scene of seed 004 as an MJCF string: a body-part surrogate lying on a bed
and a bathing tool on a 6-DoF position-controlled floating hand, with a dense DIGIT-like
`<tactile>` pad on its contact face and a depth camera at a fixed offset looking ahead.

Frames (metres): the mattress top is z = 0 and the body's long axis is world x. The hand
body's origin is the tool centre point, the middle of the pad's contact face; its frame
is the tool's: the pad faces -z, the wipe goes along +x, the camera sits behind and above
the pad looking at the surface ahead of it (seed 004 IV-A: the tool holds both sensors at
a fixed offset). Joints: x, y, z slides (world axes, offsets from `hand_home`), then an
x-y-z hinge chain, all position-actuated. The tool is a welded child body carrying the
pad, the taxel plate, the camera and a wrist F/T site (the seed's FT300, for evaluation).

Body parts (`PARTS`) are unions of capsules in one or two mocap bodies, `part_a` (upper
arm, thigh or torso piece) and `part_b` (forearm or shin), so an env poses them per
episode through `mocap_pos` / `mocap_quat` with no dynamics and a flat body tree. Each
segment's frame has its long axis along +x from its proximal end; +z is the surface the
part shows in the supine pose. Tapered limbs are chains of overlapping capsules of
decreasing radius with a muscle capsule on one side, not convex meshes: C MuJoCo's
tactile sensor (and so the JAX proxy) skips meshes without an octree, so a mesh limb
would read no taxel at all.

Collision bits: only the pad collides, and only with the part's capsules; the part does
not collide with itself or the bed.
"""

import dataclasses

import mujoco
import numpy as np
from ml_collections import config_dict

from mjx_tactile.scenes import layouts

_PAD_BIT = 2
HAND_JOINTS = ("hand_x", "hand_y", "hand_z", "hand_rx", "hand_ry", "hand_rz")
SEGMENTS = ("part_a", "part_b")
CAMERA = "tool_camera"
TACTILE_SENSOR = "tactile_pad"
HOVER_HEIGHT = 0.05     # m, the hand's home above the wipe's middle in the canonical pose


@dataclasses.dataclass(frozen=True)
class Capsule:
  segment: int          # 0: part_a, 1: part_b
  start: tuple          # (x, y, z) m in the segment frame
  end: tuple
  radius: float         # m


@dataclasses.dataclass(frozen=True)
class PartGeometry:
  capsules: tuple[Capsule, ...]
  a_length: float       # m, part_a's origin to part_b's (the elbow or knee)
  rest_height: float    # m, part_a's axis above the mattress in the canonical pose
  wipe_segment: int     # the segment wiped
  wipe_range: tuple     # (x_lo, x_hi) m along the wiped segment's axis
  wipe_offset: float    # m, the wiped line's y offset in the segment frame
  limb: bool            # a two-segment limb (flexes at its middle joint)


def _axial(segment, x0, x1, radius, y=0.0, z=0.0):
  return Capsule(segment, (x0, y, z), (x1, y, z), radius)


_ARM = (
    _axial(0, 0.00, 0.10, 0.046), _axial(0, 0.09, 0.19, 0.042), _axial(0, 0.18, 0.28, 0.038),
    _axial(0, 0.07, 0.19, 0.030, z=0.018),                         # biceps
    _axial(1, 0.00, 0.09, 0.036), _axial(1, 0.08, 0.17, 0.032), _axial(1, 0.16, 0.25, 0.026),
    _axial(1, 0.02, 0.12, 0.026, z=0.012),                         # forearm flexors
)
_LEG = (
    _axial(0, 0.00, 0.15, 0.075), _axial(0, 0.14, 0.29, 0.066), _axial(0, 0.28, 0.42, 0.056),
    _axial(0, 0.05, 0.30, 0.050, z=0.030),                         # quadriceps
    _axial(1, 0.00, 0.14, 0.050), _axial(1, 0.13, 0.27, 0.046), _axial(1, 0.26, 0.40, 0.036),
    _axial(1, 0.04, 0.20, 0.045, z=-0.020),                        # calf, posterior
)
PARTS = {
    "upper_arm": PartGeometry(_ARM, 0.28, 0.046, 0, (0.04, 0.26), 0.0, True),
    "lower_arm": PartGeometry(_ARM, 0.28, 0.046, 1, (0.03, 0.22), 0.0, True),
    "upper_leg": PartGeometry(_LEG, 0.42, 0.075, 0, (0.05, 0.38), 0.0, True),
    "lower_leg": PartGeometry(_LEG, 0.42, 0.075, 1, (0.04, 0.36), 0.0, True),
    # torso pieces, unseen in the demonstrations (seed 004 IV-E, Table I)
    "chest": PartGeometry((
        _axial(0, 0.00, 0.22, 0.120),
        Capsule(0, (0.15, -0.06, 0.07), (0.15, 0.06, 0.07), 0.060),   # pectoral rise
    ), 0.0, 0.10, 0, (0.00, 0.22), 0.0, False),
    "waist": PartGeometry((
        _axial(0, 0.00, 0.12, 0.125), _axial(0, 0.11, 0.25, 0.105),   # ribs, then the waist
        _axial(0, 0.26, 0.36, 0.115),                                # hips
    ), 0.0, 0.09, 0, (0.02, 0.34), 0.0, False),
    "back": PartGeometry((
        _axial(0, 0.00, 0.30, 0.100, y=0.045), _axial(0, 0.00, 0.30, 0.100, y=-0.045),
        Capsule(0, (0.22, 0.02, 0.06), (0.22, 0.11, 0.06), 0.050),   # shoulder blade
    ), 0.0, 0.08, 0, (0.02, 0.28), 0.045, False),
}
SEEN_PARTS = ("upper_arm", "lower_arm", "upper_leg", "lower_leg")
UNSEEN_PARTS = ("chest", "waist", "back")


def default_config() -> config_dict.ConfigDict:
  return config_dict.create(
      part="upper_arm",             # one of PARTS
      tactile_layout="gelsight",    # 32 x 24 taxels over 16 x 12 mm, a DIGIT-like gel
      # the pad face is the taxel grid's: an edge outside it would carry force unsensed
      pad_half_width=0.008,         # m, pad face half extent along the tool's x (the wipe)
      pad_half_height=0.006,        # m, along the tool's y
      pad_half_thickness=0.002,     # m
      pad_friction=0.4,             # cloth on skin
      # The part's contact: skin over a manikin under a gel pad and cloth. A low impedance
      # makes it soft, as a gel pad is, so that a tilt of a few degrees still leaves the pad
      # reading a patch, not one edge.
      part_solref_timeconst=0.05,   # s
      part_solimp=[0.3, 0.4, 0.001],  # MuJoCo solimp (dmin, dmax, width m)
      hand_kp_translation=1000.0,   # N/m, the hand's position actuators
      hand_kp_rotation=30.0,        # N m/rad
      camera_pos=[-0.01, 0.0, 0.10],     # m, camera in the tool frame
      camera_target=[0.05, 0.0, 0.0],    # m, the tool-frame point it looks at (ahead of the pad)
      camera_fovy=60.0,             # deg
      timestep=0.002,               # s
      solver_iterations=4,
      solver_ls_iterations=8,
  )


def validate(cfg: config_dict.ConfigDict) -> None:
  """Raise ValueError naming the field and its allowed range for any bad scene field."""
  if cfg.part not in PARTS:
    raise ValueError(f"scene.part must be one of {tuple(PARTS)}, got {cfg.part!r}")
  layout = layouts.get_layout(cfg.tactile_layout)
  half_w, half_h = layout.half_extent
  if half_w > cfg.pad_half_width + 1e-12 or half_h > cfg.pad_half_height + 1e-12:
    raise ValueError(
        f"scene.tactile_layout {layout.name!r} spans {2 * half_w * 1e3:.1f} x "
        f"{2 * half_h * 1e3:.1f} mm but the pad face is {2 * cfg.pad_half_width * 1e3:.1f} x "
        f"{2 * cfg.pad_half_height * 1e3:.1f} mm (scene.pad_half_width, pad_half_height)")
  if not 0 < cfg.pad_half_thickness <= 0.01:
    raise ValueError(f"scene.pad_half_thickness must be in (0, 0.01] m, got "
                     f"{cfg.pad_half_thickness}")
  if not 0.1 <= cfg.pad_friction <= 2.0:
    raise ValueError(f"scene.pad_friction must be in [0.1, 2.0], got {cfg.pad_friction}")
  if not 2 * cfg.timestep <= cfg.part_solref_timeconst <= 0.1:
    raise ValueError(f"scene.part_solref_timeconst must be in [2 timestep = {2 * cfg.timestep}, "
                     f"0.1] s, got {cfg.part_solref_timeconst}")
  solimp = cfg.part_solimp
  if len(solimp) != 3 or not 0 < solimp[0] <= solimp[1] < 1 or not solimp[2] > 0:
    raise ValueError(f"scene.part_solimp must be [dmin, dmax, width] with 0 < dmin <= dmax < 1 "
                     f"and width > 0 m, got {list(solimp)}")
  for field in ("hand_kp_translation", "hand_kp_rotation"):
    if not cfg[field] > 0:
      raise ValueError(f"scene.{field} must be > 0, got {cfg[field]}")
  for field in ("camera_pos", "camera_target"):
    if len(cfg[field]) != 3:
      raise ValueError(f"scene.{field} must be [x, y, z] m in the tool frame, got {cfg[field]}")
  if np.linalg.norm(np.subtract(cfg.camera_target, cfg.camera_pos)) < 1e-3:
    raise ValueError("scene.camera_target must be >= 1 mm from scene.camera_pos")
  if not 10 <= cfg.camera_fovy <= 120:
    raise ValueError(f"scene.camera_fovy must be in [10, 120] deg, got {cfg.camera_fovy}")
  if not 0 < cfg.timestep <= 0.005:
    raise ValueError(f"scene.timestep must be in (0, 0.005] s, got {cfg.timestep}")
  for field in ("solver_iterations", "solver_ls_iterations"):
    if cfg[field] < 1:
      raise ValueError(f"scene.{field} must be an integer >= 1, got {cfg[field]}")


def geometry(cfg) -> PartGeometry:
  return PARTS[cfg.part]


def num_segments(cfg) -> int:
  return 2 if geometry(cfg).limb else 1


def capsule_arrays(cfg) -> dict[str, np.ndarray]:
  """The part's capsules as arrays: segment [C] int, start and end [C, 3] (segment frame,
  m), radius [C] m."""
  caps = geometry(cfg).capsules
  return {"segment": np.array([c.segment for c in caps], np.int32),
          "start": np.array([c.start for c in caps], np.float64),
          "end": np.array([c.end for c in caps], np.float64),
          "radius": np.array([c.radius for c in caps], np.float64)}


def canonical_segment_poses(cfg) -> np.ndarray:
  """[S, 3] segment origins (world, m) of the supine pose with no joint angles."""
  g = geometry(cfg)
  origin = np.array([0.0, 0.0, g.rest_height])
  return np.stack([origin, origin + [g.a_length, 0.0, 0.0]])[:num_segments(cfg)]


def hand_home(cfg) -> np.ndarray:
  """[3] world position of the tool centre point when every hand joint is at 0, m: above
  the middle of the wipe range in the canonical pose."""
  g = geometry(cfg)
  origin = canonical_segment_poses(cfg)[g.wipe_segment]
  top = max(max(c.start[2], c.end[2]) + c.radius for c in g.capsules if c.segment == g.wipe_segment)
  return origin + np.array([0.5 * sum(g.wipe_range), g.wipe_offset, top + HOVER_HEIGHT])


def fmt(v) -> str:
  return " ".join(f"{x:.6g}" for x in np.ravel(v))


def camera_xyaxes(cfg) -> np.ndarray:
  """[6] MJCF xyaxes of the tool camera: looking from camera_pos at camera_target, the
  image's up along the tool's +x (the wipe direction) as far as the view allows."""
  z = np.subtract(cfg.camera_pos, cfg.camera_target).astype(float)
  z /= np.linalg.norm(z)
  up = np.array([1.0, 0.0, 0.0])
  if abs(up @ z) > 0.99:
    up = np.array([0.0, 1.0, 0.0])
  y = up - z * (up @ z)
  y /= np.linalg.norm(y)
  return np.concatenate([np.cross(y, z), y])


def _part_bodies(cfg) -> str:
  g = geometry(cfg)
  poses = canonical_segment_poses(cfg)
  bodies = []
  for s in range(num_segments(cfg)):
    geoms = []
    for k, c in enumerate(g.capsules):
      if c.segment == s:
        geoms.append(f'<geom name="{SEGMENTS[s]}_{k}" type="capsule" class="part" '
                     f'fromto="{fmt(c.start)} {fmt(c.end)}" size="{c.radius:.6g}"/>')
    bodies.append(f"""
    <body name="{SEGMENTS[s]}" mocap="true" pos="{fmt(poses[s])}">
      {chr(10).join("      " + geom for geom in geoms).strip()}
    </body>""")
  return "".join(bodies)


def _hand(cfg) -> str:
  joints = []
  damping = (60, 60, 60, 2, 2, 2)
  armature = (0.0, 0.0, 0.0, 0.02, 0.02, 0.02)
  for k, name in enumerate(HAND_JOINTS):
    jtype = "slide" if k < 3 else "hinge"
    joints.append(f'<joint name="{name}" type="{jtype}" axis="{fmt(np.eye(3)[k % 3])}" '
                  f'damping="{damping[k]}" armature="{armature[k]}"/>')
  t = cfg.pad_half_thickness
  pad_box = fmt([cfg.pad_half_width, cfg.pad_half_height, t])
  xyaxes = fmt(camera_xyaxes(cfg))
  return f"""
    <body name="hand" pos="{fmt(hand_home(cfg))}" gravcomp="1">
      {chr(10).join("      " + j for j in joints).strip()}
      <geom name="flange" type="box" size="0.02 0.02 0.005" pos="0 0 0.12" mass="0.4"
            rgba="0.4 0.4 0.45 1"/>
      <body name="tool" gravcomp="1">
        <site name="ft_site" pos="0 0 0.11" size="0.003"/>
        <geom name="handle" type="box" size="0.012 0.012 0.05" pos="0 0 {2 * t + 0.055:.6g}"
              mass="0.1" rgba="0.85 0.85 0.9 1"/>
        <geom name="pad" type="box" size="{pad_box}" pos="0 0 {t:.6g}" class="pad" mass="0.02"/>
        <geom name="taxels" class="taxels" mesh="plate" pos="0 0 {t:.6g}"/>
        <camera name="{CAMERA}" pos="{fmt(cfg.camera_pos)}" xyaxes="{xyaxes}"
                fovy="{cfg.camera_fovy:.6g}"/>
      </body>
    </body>"""


def _actuators(cfg) -> str:
  kp = [cfg.hand_kp_translation] * 3 + [cfg.hand_kp_rotation] * 3
  return "\n    ".join(f'<position name="act_{j}" joint="{j}" kp="{k:g}"/>'
                       for j, k in zip(HAND_JOINTS, kp))


def build_xml(cfg: config_dict.ConfigDict) -> str:
  """The MJCF of the scene described by `cfg` (validated first)."""
  validate(cfg)
  layout = layouts.get_layout(cfg.tactile_layout)
  half_w, half_h = layout.half_extent
  plate = (f'builtin="plate" params="{layout.cols} {layout.rows}" '
           f'scale="{fmt([half_w, half_h, cfg.pad_half_thickness])}"')
  part_default = (f'<geom contype="0" conaffinity="{_PAD_BIT}" '
                  f'solref="{cfg.part_solref_timeconst:.6g} 1" solimp="{fmt(cfg.part_solimp)}" '
                  'rgba="0.87 0.72 0.6 1"/>')
  pad_default = (f'<geom contype="{_PAD_BIT}" friction="{cfg.pad_friction:.6g} 0.005 0.0001" '
                 'rgba="0.2 0.3 0.8 1"/>')
  return f"""<mujoco model="contour_wipe_{cfg.part}">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{cfg.timestep:.6g}" integrator="Euler" cone="pyramidal" solver="Newton"
          iterations="{cfg.solver_iterations}" ls_iterations="{cfg.solver_ls_iterations}">
    <flag filterparent="disable" eulerdamp="disable"/>
  </option>
  <default>
    <geom contype="0" conaffinity="0" friction="0.6 0.005 0.0001"/>
    <default class="part">{part_default}</default>
    <default class="pad">{pad_default}</default>
    <default class="taxels"><geom type="mesh" mass="0" group="3" rgba="0.9 0.2 0.2 0.6"/></default>
  </default>
  <asset>
    <mesh name="plate" {plate}/>
  </asset>
  <worldbody>
    <light pos="0 0 1.0" dir="0 0 -1"/>
    <geom name="bed" type="box" size="1.0 0.5 0.05" pos="0.2 0 -0.05" rgba="0.9 0.9 0.95 1"/>
    {_part_bodies(cfg)}
    {_hand(cfg)}
  </worldbody>
  <actuator>
    {_actuators(cfg)}
  </actuator>
  <sensor>
    <tactile name="{TACTILE_SENSOR}" geom="taxels" mesh="plate"/>
    <force name="wrist_force" site="ft_site"/>
    <torque name="wrist_torque" site="ft_site"/>
  </sensor>
</mujoco>
"""


def load(cfg: config_dict.ConfigDict) -> mujoco.MjModel:
  return mujoco.MjModel.from_xml_string(build_xml(cfg))


def contact_pair_count(m: mujoco.MjModel) -> int:
  """Geom pairs the collision filter lets through (what MJX computes every step)."""
  count = 0
  for g1 in range(m.ngeom):
    for g2 in range(g1 + 1, m.ngeom):
      if m.geom_bodyid[g1] == m.geom_bodyid[g2]:
        continue
      count += bool((m.geom_contype[g1] & m.geom_conaffinity[g2])
                    or (m.geom_contype[g2] & m.geom_conaffinity[g1]))
  return count
