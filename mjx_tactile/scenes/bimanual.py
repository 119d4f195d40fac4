"""The two-gripper rig of TactileAloha (seed 003, Sec. III) as MJCF pieces a task completes.

Each arm is a floating hand: six position-actuated joints (x, y, z slides, then an x-y-z
Euler chain of hinges) whose origin is the tool centre point between the pads, so a
rotation of the hand turns a held object about the grasp. The hand carries a welded
`gripper` body (wrist F/T site, wrist camera, palm) and two fingers on slide joints, each
with a box pad and a `<tactile>` plate on its inner face. One gripper command drives both
fingers (two mirrored position actuators): 7 commands an arm, 14 in all, as on ALOHA.

Frames (metres): the table top is z = 0, x points from the left arm's work area towards the
task fixture, +y is the side of finger `a` of each hand at the home pose. Cameras: `top`
(world, looking down) and `<arm>_wrist` (on each gripper, looking at its fingers), as the
seed's top and two arm cameras.

Collision bits: a pad of the left hand has contype LEFT_PAD, of the right hand RIGHT_PAD;
a task geom that a hand may grasp or press sets those bits in its conaffinity. Nothing of
the rig collides with anything else (the hands pass through the table and each other), so
the contact pairs are only those a task declares.
"""

import math

import numpy as np
from ml_collections import config_dict

from mjx_tactile.scenes import layouts

ARMS = ("left", "right")
FINGERS = ("a", "b")            # a: +y side of the hand at home, b: -y side
HAND_JOINTS = ("x", "y", "z", "rx", "ry", "rz")
LEFT_PAD, RIGHT_PAD = 2, 4      # contype bits of the pads
FREE_BITS = 8                   # the lowest bit a task may use for its own pairs
HAND_GAINS = (3000.0,) * 3 + (30.0,) * 3     # N/m, N m/rad
CAMERAS = ("top", "left_wrist", "right_wrist")
GRIPPER_ABOVE_TCP = 0.06        # m, tool centre point to the wrist (F/T site)


def default_config() -> config_dict.ConfigDict:
  return config_dict.create(
      tactile_layout="gelsight",
      pad_half_width=0.0085,     # m, pad face half extent along the hand's x
      pad_half_height=0.0065,    # m, along the hand's z
      pad_half_thickness=0.002,  # m
      pad_friction=1.0,
      finger_gain=2000.0,        # N/m, finger position actuator
      finger_open=0.008,         # m, half gap between the pads when open
      finger_close=-0.0012,      # m, half gap target when closed (past the object: squeeze)
      left_home=[-0.032, 0.0, 0.14],   # m, tool centre point of each hand at reset
      right_home=[0.10, 0.12, 0.20],
      top_camera_height=0.45,    # m
      camera_fovy=60.0,          # deg, every camera
      timestep=0.002,            # s
      solver_iterations=4,
      solver_ls_iterations=8,
  )


def validate(cfg: config_dict.ConfigDict) -> None:
  """Raise ValueError naming the field for any bad rig field."""
  layout = layouts.get_layout(cfg.tactile_layout)
  half_w, half_h = layout.half_extent
  if half_w > cfg.pad_half_width + 1e-12 or half_h > cfg.pad_half_height + 1e-12:
    raise ValueError(
        f"tactile_layout {layout.name!r} spans {2 * half_w * 1e3:.1f} x {2 * half_h * 1e3:.1f} mm "
        f"but the pad face is {2 * cfg.pad_half_width * 1e3:.1f} x "
        f"{2 * cfg.pad_half_height * 1e3:.1f} mm (pad_half_width, pad_half_height)")
  if not 0.1 <= cfg.pad_friction <= 2.0:
    raise ValueError(f"pad_friction must be in [0.1, 2.0], got {cfg.pad_friction}")
  if not cfg.finger_gain > 0:
    raise ValueError(f"finger_gain must be > 0 N/m, got {cfg.finger_gain}")
  if not -0.005 <= cfg.finger_close < cfg.finger_open <= 0.04:
    raise ValueError("finger_close and finger_open must satisfy -0.005 <= finger_close < "
                     f"finger_open <= 0.04 m, got {cfg.finger_close}, {cfg.finger_open}")
  for name in ("left_home", "right_home"):
    if len(cfg[name]) != 3:
      raise ValueError(f"{name} must be [x, y, z] m, got {cfg[name]}")
  if not 0 < cfg.timestep <= 0.005:
    raise ValueError(f"timestep must be in (0, 0.005] s, got {cfg.timestep}")
  if not 10 <= cfg.camera_fovy <= 120:
    raise ValueError(f"camera_fovy must be in [10, 120] deg, got {cfg.camera_fovy}")
  for field in ("solver_iterations", "solver_ls_iterations"):
    if cfg[field] < 1:
      raise ValueError(f"{field} must be an integer >= 1, got {cfg[field]}")


def fmt(v) -> str:
  return " ".join(f"{x:.6g}" for x in np.ravel(v))


def _look_at_xyaxes(direction) -> str:
  """MJCF xyaxes of a camera looking along `direction` with its image x along world x."""
  z = -np.asarray(direction, float)
  z /= np.linalg.norm(z)
  x = np.array([1.0, 0.0, 0.0])
  x -= z * (x @ z)
  x /= np.linalg.norm(x)
  return fmt(np.concatenate([x, np.cross(z, x)]))


def pad_bit(arm: str) -> int:
  return LEFT_PAD if arm == "left" else RIGHT_PAD


def sensor_names() -> tuple[str, ...]:
  """The four `<tactile>` sensors, in observation order: left a, left b, right a, right b."""
  return tuple(f"tactile_{arm}_{f}" for arm in ARMS for f in FINGERS)


def _hand(cfg, arm: str) -> str:
  home = cfg.left_home if arm == "left" else cfg.right_home
  damping, armature = (80, 80, 80, 2, 2, 2), (0.0, 0.0, 0.0, 0.02, 0.02, 0.02)
  joints = []
  for k, suffix in enumerate(HAND_JOINTS):
    jtype = "slide" if k < 3 else "hinge"
    axis = fmt(np.eye(3)[k % 3])
    joints.append(f'<joint name="{arm}_{suffix}" type="{jtype}" axis="{axis}" '
                  f'damping="{damping[k]}" armature="{armature[k]}"/>')
  pht = cfg.pad_half_thickness
  pad_box = fmt([cfg.pad_half_width, cfg.pad_half_height, pht])
  fingers = []
  for f, sign, quat in (("a", 1, "0.70710678 -0.70710678 0 0"),
                        ("b", -1, "0.70710678 0.70710678 0 0")):
    name = f"{arm}_{f}"
    slide = (f'<joint name="finger_{name}" type="slide" axis="0 {sign} 0" range="-0.005 0.04" '
             'damping="5" armature="0.01"/>')
    pad = (f'<geom name="pad_{name}" type="box" size="{pad_box}" pos="0 {sign * pht:.6g} 0" '
           f'quat="{quat}"\n'
           f'                contype="{pad_bit(arm)}" '
           f'friction="{cfg.pad_friction:.6g} 0.005 0.0001" solref="0.005 1" mass="0.05" '
           'rgba="0.2 0.2 0.25 1"/>')
    taxels = (f'<geom name="taxels_{name}" class="taxels" mesh="plate_{name}" '
              f'pos="0 {sign * pht:.6g} 0" quat="{quat}"/>')
    finger = (f'<geom name="finger_{name}" type="box" size="0.004 0.002 0.02" '
              f'pos="0 {sign * (2 * pht + 0.002):.6g} 0.022" mass="0.02" rgba="0.35 0.35 0.4 1"/>')
    fingers.append(f"""
        <body name="finger_{name}" gravcomp="1">
          {slide}
          {pad}
          {taxels}
          {finger}
        </body>""")
  up = GRIPPER_ABOVE_TCP
  flange = (f'<geom name="{arm}_flange" type="box" size="0.02 0.02 0.005" pos="0 0 {up:.6g}" '
            'mass="0.3" rgba="0.4 0.4 0.45 1"/>')
  wrist_camera = (f'<camera name="{arm}_wrist" pos="0 -0.045 {up:.6g}" '
                  f'xyaxes="{_look_at_xyaxes([0, 0.045, -up])}" fovy="{cfg.camera_fovy:.6g}"/>')
  palm = (f'<geom name="{arm}_palm" type="box" size="0.012 0.018 0.004" pos="0 0 0.046" '
          'mass="0.2" rgba="0.3 0.3 0.35 1"/>')
  return f"""
    <body name="{arm}_hand" pos="{fmt(home)}" gravcomp="1">
      {" ".join(joints)}
      {flange}
      <body name="{arm}_gripper" gravcomp="1">
        <site name="{arm}_ft" pos="0 0 {up:.6g}" size="0.003"/>
        {wrist_camera}
        {palm}
        {"".join(fingers)}
      </body>
    </body>"""


def _actuators(cfg) -> str:
  lines = []
  for arm in ARMS:
    for suffix, kp in zip(HAND_JOINTS, HAND_GAINS):
      lines.append(f'<position name="act_{arm}_{suffix}" joint="{arm}_{suffix}" kp="{kp:g}"/>')
    for f in FINGERS:
      lines.append(f'<position name="act_finger_{arm}_{f}" joint="finger_{arm}_{f}" '
                   f'kp="{cfg.finger_gain:g}"/>')
  return "\n    ".join(lines)


def _sensors() -> str:
  lines = [f'<tactile name="tactile_{arm}_{f}" geom="taxels_{arm}_{f}" mesh="plate_{arm}_{f}"/>'
           for arm in ARMS for f in FINGERS]
  for arm in ARMS:
    lines += [f'<force name="{arm}_wrist_force" site="{arm}_ft"/>',
              f'<torque name="{arm}_wrist_torque" site="{arm}_ft"/>']
  return "\n    ".join(lines)


def assemble(cfg: config_dict.ConfigDict, model_name: str, defaults: str, assets: str,
             world: str, sensors: str = "") -> str:
  """The whole MJCF: the rig of `cfg` (validated) around a task's own pieces."""
  validate(cfg)
  layout = layouts.get_layout(cfg.tactile_layout)
  half_w, half_h = layout.half_extent
  plate = (f'builtin="plate" params="{layout.cols} {layout.rows}" '
           f'scale="{fmt([half_w, half_h, cfg.pad_half_thickness])}"')
  plates = "\n    ".join(f'<mesh name="plate_{arm}_{f}" {plate}/>' for arm in ARMS for f in FINGERS)
  fovy = cfg.camera_fovy
  top_camera = (f'<camera name="top" pos="0.02 0 {cfg.top_camera_height:.6g}" xyaxes="1 0 0 0 1 0" '
                f'fovy="{fovy:.6g}"/>')
  return f"""<mujoco model="{model_name}">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{cfg.timestep:.6g}" integrator="Euler" cone="pyramidal" solver="Newton"
          iterations="{cfg.solver_iterations}" ls_iterations="{cfg.solver_ls_iterations}">
    <flag filterparent="disable" eulerdamp="disable"/>
  </option>
  <default>
    <geom contype="0" conaffinity="0" friction="0.6 0.005 0.0001"/>
    <default class="taxels"><geom type="mesh" mass="0" group="3" rgba="0.9 0.2 0.2 0.6"/></default>
    {defaults}
  </default>
  <asset>
    {plates}
    {assets}
  </asset>
  <worldbody>
    <light pos="0 0 0.8" dir="0 0 -1"/>
    <geom name="table" type="box" size="0.4 0.3 0.01" pos="0 0 -0.01" rgba="0.35 0.3 0.25 1"/>
    {top_camera}
    {world}
    {_hand(cfg, "left")}
    {_hand(cfg, "right")}
  </worldbody>
  <actuator>
    {_actuators(cfg)}
  </actuator>
  <sensor>
    {_sensors()}
    {sensors}
  </sensor>
</mujoco>
"""


def quat_about_x(angle: float) -> list[float]:
  return [math.cos(angle / 2), math.sin(angle / 2), 0.0, 0.0]
