"""The peg-insertion scene as an MJCF string: floating hand, optional soft wrist, two
sensorised finger pads, a compliantly grasped peg and a hole built from convex pieces.

Frames (metres): the hole's top surface is z = 0; the hole is a mocap body, so an env
moves and tilts it per episode through `mocap_pos` / `mocap_quat`. The hand carries the
gripper (through the soft wrist when enabled); the gripper carries the pads and, through
six spring joints (position actuators, so a grasp offset is just a control), the peg.

MJX-JAX has no cylinder-box or ellipsoid-box collision, so round, elliptic and hexagonal
pegs are convex meshes of at most 32 vertices; the cube peg is a box. The pads touch a box
handle at the top of the peg, so that C MuJoCo's tactile sensor and the JAX proxy see a
primitive (C MuJoCo skips meshes without an octree).
"""

import math

import mujoco
import numpy as np
from ml_collections import config_dict

from mjx_tactile.scenes import layouts

PEG_SHAPES = ("cube", "cylinder", "elliptic", "hexagonal")
PEG_SIZES_MM = (10.0, 15.0, 20.0, 25.0)
ELLIPSE_AXIS_RATIO = 0.7           # minor / major axis of the elliptic peg
SOFT_WRIST_SPRING = 4112.0         # N/m per coil spring, TaMeSo-bot (seed 001, appendix)

# Collision bits: pads touch only the handle, the shaft only the hole.
_PAD_BIT, _HOLE_BIT = 2, 4


def default_config() -> config_dict.ConfigDict:
  return config_dict.create(
      peg_shape="cylinder",
      peg_size=0.020,            # m: diameter, side, across-flats, or major axis
      peg_length=0.040,          # m, shaft below the handle
      hole_peg_size=-1.0,        # m, the peg the hole was made for; < 0: same as peg_size
      clearance=0.001,           # m, hole width minus peg width (diametral)
      hole_depth=0.020,          # m
      wall_thickness=0.020,      # m, rim of the hole
      round_segments=12,         # polygon sides of round and elliptic pegs (<= 16: 32 vertices)
      soft_wrist=False,
      wrist_spring_radius=0.03,  # m, radius of the three springs of the soft wrist
      # the soft wrist's moving mass, as the grasp's below: with 0.02 kg and 1e-4 kg m^2 it
      # diverged at rest at 5 ms in C MuJoCo and MJX (every TaMeSo episode blew up)
      wrist_armature_translation=0.1,   # kg, on wrist_x/y/z
      wrist_armature_rotation=1e-3,     # kg m^2, on wrist_rx/ry/rz
      tactile_layout="papillarray",
      pad_half_width=0.014,      # m, pad face half extent along x
      pad_half_height=0.012,     # m, pad face half extent along z
      pad_half_thickness=0.002,  # m
      pad_friction=1.0,
      grasp_squeeze=3e-4,        # m, nominal pad penetration into the handle per side
      # the compliant grasp's reflected inertia (the gel pads' moving mass): with 0.01 kg and
      # 1e-4 kg m^2 its springs and dampers diverged under explicit Euler at 5 ms with a
      # 10 mm peg (168 of 200 C MuJoCo episodes; tests/test_peg_blowup.py)
      grasp_armature_translation=0.1,   # kg, on grasp_x/y/z
      grasp_armature_rotation=1e-3,     # kg m^2, on grasp_rx/ry/rz
      handle_half_height=0.012,  # m
      start_height=0.010,        # m, peg tip above the hole surface at the home pose
      peg_taper=1.0,             # tip width / top width of the shaft (< 1: a tapering pen)
      shaft_density=7800.0,      # kg/m^3 of the shaft
      shaft_solref_timeconst=0.005,  # s, the shaft's contact stiffness (larger: softer walls)
      timestep=0.002,            # s
      solver_iterations=4,
      solver_ls_iterations=8,
  )


def validate(cfg: config_dict.ConfigDict) -> None:
  """Raise ValueError naming the field and its allowed range for any bad scene field."""
  if cfg.peg_shape not in PEG_SHAPES:
    raise ValueError(f"peg_shape must be one of {PEG_SHAPES}, got {cfg.peg_shape!r}")
  if not 0.005 <= cfg.peg_size <= 0.040:
    raise ValueError(f"peg_size must be in [0.005, 0.040] m, got {cfg.peg_size}")
  if cfg.clearance < 0:
    raise ValueError(f"clearance must be >= 0 (allowed [0.0005, 0.002] m), got {cfg.clearance}")
  if not 5e-4 <= cfg.clearance <= 2e-3:
    raise ValueError(f"clearance must be in [0.0005, 0.002] m, got {cfg.clearance}")
  hole_peg = hole_peg_size(cfg)
  if cfg.peg_size > hole_peg + cfg.clearance:
    raise ValueError(
        f"peg_size {cfg.peg_size} m is wider than its hole ({hole_peg + cfg.clearance:.4f} m "
        f"= hole_peg_size + clearance); peg_size must be <= {hole_peg + cfg.clearance:.4f} m")
  if not 0.005 <= cfg.hole_depth < cfg.peg_length:
    raise ValueError(f"hole_depth must be in [0.005, peg_length={cfg.peg_length}) m, "
                     f"got {cfg.hole_depth}")
  if not 0.3 <= cfg.peg_taper <= 1.0:
    raise ValueError(f"peg_taper must be in [0.3, 1.0] (tip width / top width), got "
                     f"{cfg.peg_taper}")
  if not 100.0 <= cfg.shaft_density <= 1e5:
    raise ValueError(f"shaft_density must be in [100, 1e5] kg/m^3, got {cfg.shaft_density}")
  # MuJoCo raises a time constant below 2 timesteps to that itself (refsafe)
  if not 0 < cfg.shaft_solref_timeconst <= 0.1:
    raise ValueError(f"shaft_solref_timeconst must be in (0, 0.1] s, got "
                     f"{cfg.shaft_solref_timeconst}")
  if not 6 <= cfg.round_segments <= 16:
    raise ValueError(f"round_segments must be in [6, 16] (meshes of <= 32 vertices), "
                     f"got {cfg.round_segments}")
  if not 0 < cfg.grasp_squeeze <= 1.5e-3:
    raise ValueError(f"grasp_squeeze must be in (0, 0.0015] m, got {cfg.grasp_squeeze}")
  for part in ("grasp", "wrist"):
    translation, rotation = cfg[f"{part}_armature_translation"], cfg[f"{part}_armature_rotation"]
    if not 0 < translation <= 1.0:
      raise ValueError(f"{part}_armature_translation must be in (0, 1] kg, got {translation}")
    if not 0 < rotation <= 0.01:
      raise ValueError(f"{part}_armature_rotation must be in (0, 0.01] kg m^2, got {rotation}")
  if not 0.1 <= cfg.pad_friction <= 2.0:
    raise ValueError(f"pad_friction must be in [0.1, 2.0], got {cfg.pad_friction}")
  if cfg.timestep <= 0 or cfg.timestep > 0.005:
    raise ValueError(f"timestep must be in (0, 0.005] s, got {cfg.timestep}")
  layout = layouts.get_layout(cfg.tactile_layout)
  half_w, half_h = layout.half_extent
  if half_w > cfg.pad_half_width + 1e-12 or half_h > cfg.pad_half_height + 1e-12:
    raise ValueError(
        f"tactile_layout {layout.name!r} spans {2 * half_w * 1e3:.1f} x {2 * half_h * 1e3:.1f} mm "
        f"but the pad face is {2 * cfg.pad_half_width * 1e3:.1f} x "
        f"{2 * cfg.pad_half_height * 1e3:.1f} mm (pad_half_width, pad_half_height)")


def hole_peg_size(cfg) -> float:
  return cfg.peg_size if cfg.hole_peg_size < 0 else cfg.hole_peg_size


def cross_section(shape: str, size: float, segments: int) -> np.ndarray:
  """[P, 2] convex counter-clockwise outline of a peg of `shape` and width `size`."""
  if shape == "cube":
    h = size / 2
    return np.array([[h, -h], [h, h], [-h, h], [-h, -h]])
  if shape == "hexagonal":
    # across-flats = size, flats facing +-y (the pads)
    r = size / 2 / math.cos(math.pi / 6)
    ang = np.arange(6) * math.pi / 3
    return np.stack([r * np.cos(ang), r * np.sin(ang)], 1)
  # Polygons circumscribed about the circle / ellipse, so the inscribed width is `size`.
  ang = (np.arange(segments) + 0.5) * 2 * math.pi / segments
  r = size / 2 / math.cos(math.pi / segments)
  ry = ELLIPSE_AXIS_RATIO if shape == "elliptic" else 1.0
  return np.stack([r * np.cos(ang), ry * r * np.sin(ang)], 1)


def _offset_polygon(poly: np.ndarray, dist: float) -> np.ndarray:
  """Each edge of a convex CCW polygon moved outward by `dist`; [P, 2] new vertices."""
  edges = np.roll(poly, -1, 0) - poly
  normals = np.stack([edges[:, 1], -edges[:, 0]], 1)
  normals /= np.linalg.norm(normals, axis=1, keepdims=True)
  offsets = np.einsum("pi,pi->p", normals, poly) + dist
  out = []
  for i in range(len(poly)):
    j = i - 1  # vertex i joins edge j = i-1 and edge i
    a = np.stack([normals[j], normals[i]])
    out.append(np.linalg.solve(a, np.array([offsets[j], offsets[i]])))
  return np.array(out)


def _fmt(v) -> str:
  return " ".join(f"{x:.6g}" for x in np.ravel(v))


def _wall_geoms(hole: np.ndarray, cfg) -> str:
  t, depth = cfg.wall_thickness, cfg.hole_depth
  geoms = []
  for i in range(len(hole)):
    p0, p1 = hole[i], hole[(i + 1) % len(hole)]
    edge = p1 - p0
    length = np.linalg.norm(edge)
    direction = edge / length
    normal = np.array([direction[1], -direction[0]])
    centre = 0.5 * (p0 + p1) + normal * t / 2
    yaw = math.atan2(direction[1], direction[0])
    # Walls run a wall-thickness past each vertex, which closes the gaps at convex corners.
    geoms.append(
        f'<geom name="wall{i}" type="box" size="{_fmt([length / 2 + t, t / 2, depth / 2])}" '
        f'pos="{_fmt([centre[0], centre[1], -depth / 2])}" euler="0 0 {yaw:.8g}" class="hole"/>')
  reach = np.max(np.linalg.norm(hole, axis=1)) + 2 * t
  geoms.append(f'<geom name="hole_base" type="box" size="{_fmt([reach, reach, 0.005])}" '
               f'pos="0 0 {-depth - 0.005:.6g}" class="hole"/>')
  return "\n      ".join(geoms)


def _prism_vertices(outline: np.ndarray, z_top: float, z_bottom: float,
                    taper: float = 1.0) -> str:
  """Vertices of a prism (a frustum when `taper` < 1: the bottom outline scaled by it)."""
  top = np.concatenate([outline, np.full((len(outline), 1), z_top)], 1)
  bottom = np.concatenate([taper * outline, np.full((len(outline), 1), z_bottom)], 1)
  return _fmt(np.concatenate([top, bottom]))


def _joint_block(prefix: str, stiffness, damping, armature) -> str:
  names = [("x", "slide", "1 0 0"), ("y", "slide", "0 1 0"), ("z", "slide", "0 0 1"),
           ("rx", "hinge", "1 0 0"), ("ry", "hinge", "0 1 0"), ("rz", "hinge", "0 0 1")]
  lines = []
  for k, (suffix, jtype, axis) in enumerate(names):
    stiff = f' stiffness="{stiffness[k]:.6g}"' if stiffness is not None else ""
    lines.append(f'<joint name="{prefix}_{suffix}" type="{jtype}" axis="{axis}"{stiff} '
                 f'damping="{damping[k]:.6g}" armature="{armature[k]:.6g}"/>')
  return "\n        ".join(lines)


def peg_tip_offset(cfg) -> float:
  """Distance from the peg body origin (handle centre) down to the peg tip, m."""
  return cfg.handle_half_height + cfg.peg_length


def home_height(cfg) -> float:
  """World z of the gripper pad centre (and peg origin) at the home pose, m."""
  return cfg.start_height + peg_tip_offset(cfg)


GRIPPER_BELOW_HAND = 0.05   # m, flange to pad centre
HAND_JOINTS = ("hand_x", "hand_y", "hand_z", "hand_rx", "hand_ry", "hand_rz")
GRASP_JOINTS = ("grasp_x", "grasp_y", "grasp_z", "grasp_rx", "grasp_ry", "grasp_rz")


HAND_GAINS = (3000.0,) * 3 + (30.0,) * 3      # N/m, N m/rad: the hand's impedance
GRASP_GAINS = (5000.0,) * 3 + (5.0,) * 3      # the compliant grasp, gel-pad-like


def _actuators() -> str:
  """Position actuators: hand joints (actions move their targets), then grasp joints
  (springs whose targets are the grasp offset)."""
  lines = [f'<position name="act_{j}" joint="{j}" kp="{kp:g}"/>'
           for j, kp in zip(HAND_JOINTS + GRASP_JOINTS, HAND_GAINS + GRASP_GAINS)]
  return "\n    ".join(lines)


def build_xml(cfg: config_dict.ConfigDict) -> str:
  """The MJCF of the scene described by `cfg` (validated first)."""
  validate(cfg)
  layout = layouts.get_layout(cfg.tactile_layout)
  peg = cross_section(cfg.peg_shape, cfg.peg_size, cfg.round_segments)
  hole_outline = cross_section(cfg.peg_shape, hole_peg_size(cfg), cfg.round_segments)
  hole = _offset_polygon(hole_outline, cfg.clearance / 2)
  extent = peg.max(0) - peg.min(0)
  handle = [max(extent[0] / 2, 0.004), extent[1] / 2, cfg.handle_half_height]
  pad_y = handle[1] - cfg.grasp_squeeze + cfg.pad_half_thickness
  hz = cfg.handle_half_height

  if cfg.peg_shape == "cube" and cfg.peg_taper == 1.0:
    shaft_asset = ""
    shaft = ('<geom name="peg_shaft" type="box" '
             f'size="{_fmt([peg[0, 0], peg[0, 0], cfg.peg_length / 2])}" '
             f'pos="0 0 {-hz - cfg.peg_length / 2:.6g}" class="shaft"/>')
  else:
    shaft_asset = ('<mesh name="peg_shaft" '
                   f'vertex="{_prism_vertices(peg, -hz, -hz - cfg.peg_length, cfg.peg_taper)}"/>')
    shaft = '<geom name="peg_shaft" type="mesh" mesh="peg_shaft" class="shaft"/>'

  half_w, half_h = layout.half_extent
  plate = (f'builtin="plate" params="{layout.cols} {layout.rows}" '
           f'scale="{_fmt([half_w, half_h, cfg.pad_half_thickness])}"')
  pad_box = _fmt([cfg.pad_half_width, cfg.pad_half_height, cfg.pad_half_thickness])

  if cfg.soft_wrist:
    k, r = SOFT_WRIST_SPRING, cfg.wrist_spring_radius
    # Three parallel coil springs: 3k along the axis and (assumed) 3k laterally; tilt
    # 1.5 k r^2 (three axial springs on a circle of radius r); twist 3 k r^2.
    stiff = [3 * k, 3 * k, 3 * k, 1.5 * k * r * r, 1.5 * k * r * r, 3 * k * r * r]
    wrist = _joint_block("wrist", stiff, [20, 20, 20, 0.05, 0.05, 0.05],
                         [cfg.wrist_armature_translation] * 3
                         + [cfg.wrist_armature_rotation] * 3)
  else:
    wrist = ""

  hand_joints = _joint_block("hand", None, [80, 80, 80, 2, 2, 2],
                             [0.0, 0.0, 0.0, 0.02, 0.02, 0.02])
  grasp_joints = _joint_block("grasp", None, [30, 30, 30, 0.05, 0.05, 0.05],
                              [cfg.grasp_armature_translation] * 3
                              + [cfg.grasp_armature_rotation] * 3)
  hand_z = home_height(cfg) + GRIPPER_BELOW_HAND

  hole_default = (f'<geom conaffinity="{_HOLE_BIT}" solref="0.005 1" solimp="0.95 0.99 0.001" '
                  'rgba="0.55 0.55 0.6 1"/>')
  shaft_default = (f'<geom contype="{_HOLE_BIT}" solref="{cfg.shaft_solref_timeconst:.6g} 1" '
                   f'solimp="0.95 0.99 0.001" density="{cfg.shaft_density:.6g}" '
                   'rgba="0.8 0.7 0.3 1"/>')
  pad_default = (f'<geom contype="{_PAD_BIT}" friction="{cfg.pad_friction:.6g} 0.005 0.0001" '
                 'solref="0.005 1" rgba="0.2 0.2 0.25 1"/>')
  palm = (f'<geom name="palm" type="box" size="0.02 {pad_y + cfg.pad_half_thickness:.6g} 0.005" '
          f'pos="0 0 {cfg.pad_half_height + 0.01:.6g}" mass="0.2" rgba="0.3 0.3 0.35 1"/>')
  pad_left = (f'<geom name="pad_left" class="pad" type="box" size="{pad_box}" '
              f'pos="0 {pad_y:.6g} 0" quat="0.70710678 -0.70710678 0 0" mass="0.01"/>')
  taxels_left = ('<geom name="taxels_left" class="taxels" mesh="plate_left" '
                 f'pos="0 {pad_y:.6g} 0" quat="0.70710678 -0.70710678 0 0"/>')
  pad_right = (f'<geom name="pad_right" class="pad" type="box" size="{pad_box}" '
               f'pos="0 {-pad_y:.6g} 0" quat="0.70710678 0.70710678 0 0" mass="0.01"/>')
  taxels_right = ('<geom name="taxels_right" class="taxels" mesh="plate_right" '
                  f'pos="0 {-pad_y:.6g} 0" quat="0.70710678 0.70710678 0 0"/>')
  peg_handle = (f'<geom name="peg_handle" type="box" size="{_fmt(handle)}" '
                f'conaffinity="{_PAD_BIT}" density="2700" rgba="0.7 0.7 0.75 1"/>')

  return f"""<mujoco model="peg_insertion_{cfg.peg_shape}_{cfg.peg_size * 1e3:g}mm">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{cfg.timestep:.6g}" integrator="Euler" cone="pyramidal" solver="Newton"
          iterations="{cfg.solver_iterations}" ls_iterations="{cfg.solver_ls_iterations}">
    <flag filterparent="disable" eulerdamp="disable"/>
  </option>
  <default>
    <geom contype="0" conaffinity="0" friction="0.6 0.005 0.0001"/>
    <default class="hole">{hole_default}</default>
    <default class="shaft">{shaft_default}</default>
    <default class="pad">{pad_default}</default>
    <default class="taxels"><geom type="mesh" mass="0" group="3" rgba="0.9 0.2 0.2 0.6"/></default>
  </default>
  <asset>
    <mesh name="plate_left" {plate}/>
    <mesh name="plate_right" {plate}/>
    {shaft_asset}
  </asset>
  <worldbody>
    <light pos="0 0 0.5" dir="0 0 -1"/>
    <body name="hole" mocap="true" pos="0 0 0">
      {_wall_geoms(hole, cfg)}
      <site name="hole_top" pos="0 0 0" size="0.002"/>
    </body>
    <body name="hand" pos="0 0 {hand_z:.6g}" gravcomp="1">
      {hand_joints}
      <geom name="flange" type="cylinder" size="0.03 0.005" mass="0.3" rgba="0.4 0.4 0.45 1"/>
      <body name="gripper" pos="0 0 {-GRIPPER_BELOW_HAND:.6g}" gravcomp="1">
        {wrist}
        <site name="ft_site" pos="0 0 {GRIPPER_BELOW_HAND:.6g}" size="0.003"/>
        {palm}
        {pad_left}
        {taxels_left}
        {pad_right}
        {taxels_right}
        <body name="peg" gravcomp="1">
          {grasp_joints}
          {peg_handle}
          {shaft}
          <site name="peg_tip" pos="0 0 {-peg_tip_offset(cfg):.6g}" size="0.002"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    {_actuators()}
  </actuator>
  <sensor>
    <tactile name="tactile_left" geom="taxels_left" mesh="plate_left"/>
    <tactile name="tactile_right" geom="taxels_right" mesh="plate_right"/>
    <force name="wrist_force" site="ft_site"/>
    <torque name="wrist_torque" site="ft_site"/>
  </sensor>
</mujoco>
"""


def load(cfg: config_dict.ConfigDict) -> mujoco.MjModel:
  return mujoco.MjModel.from_xml_string(build_xml(cfg))
