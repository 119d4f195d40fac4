"""The zip-tie scene (seed 003, Fig. 7): a strap standing on edge and a fixed head with a
keyed slot, around the bimanual rig (scenes/bimanual.py).

The strap runs along +x, faces +-y, width along z. It is a chain (MJX has no flex): the
root segment `strap_0` (free joint) carries the tip, the grasp region and the key rib;
`strap_1..` hang behind it on hinges about their z axes (the strap's easy bending) and
collide with nothing. Gravity compensation on the strap stands in for the 3D-printed
supports that keep the real zip ties standing.

Teeth: the toothed face is the +y face of `strap_0` in its own frame. The teeth are a
tactile-only texture (mjx_tactile.texture: ridges across the strap, `tooth_pitch`,
`tooth_height`): the pads feel them, the physics and the cameras do not.

The pawl: a capsule rib runs along the front of the toothed face (`strap_rib`). The slot's
toothed-side wall (+y of the head) is two capsules with a groove between them that lets
the rib through; on the smooth side (-y) a `pawl` box, felt by the rib alone, spans the
slot. With the teeth on the +y side the rib runs in the groove; turned over, the rib meets
the pawl and the strap cannot shift aside (the +y capsules hold it), so it does not go in.
The rib stands `rib_height` proud of the face, under a millimetre: the cameras cannot tell it.

Head frame: the slot runs along +x from its entrance (x = 0) to its exit (x = slot_length),
centred on y = z = 0; it is a fixed body at `head_pos`.
"""

import mujoco
import numpy as np
from ml_collections import config_dict

from mjx_tactile import texture
from mjx_tactile.scenes import bimanual
from mjx_tactile.scenes.bimanual import fmt

_STRAP_BIT, _RIB_BIT = bimanual.FREE_BITS, 2 * bimanual.FREE_BITS
GRASP_ARM = "left"


def default_config() -> config_dict.ConfigDict:
  return config_dict.create(
      rig=bimanual.default_config(),
      strap_width=0.010,         # m (Fig. 5: 1 cm)
      strap_thickness=0.0015,    # m
      root_length=0.050,         # m, the rigid tip segment that is grasped and inserted
      segment_length=0.030,      # m, each trailing segment
      # MJX's kinematics cost grows steeply with the depth of the body tree: one mjx.step of
      # this scene takes 1.5 ms with 4 trailing segments and 34 ms with 9 (XLA CPU,
      # 2026-12-22, NOTES.md); 4 links of 30 mm keep a 17 cm strap
      trailing_segments=4,
      strap_start=[-0.02, 0.0, 0.10],   # m, centre of strap_0 at reset (before noise)
      grasp_offset=-0.012,       # m, grasp point along strap_0 from its centre
      # kg/m^3. Denser than nylon (1100) on purpose: MuJoCo's contact stiffness scales
      # with the effective mass, and at 1 g the squeezing pads sink 0.6 mm into the strap.
      root_density=10000.0,
      tooth_pitch=0.0015,        # m
      tooth_height=0.00025,      # m
      rib_radius=0.0005,         # m
      rib_height=0.0008,         # m, how far the rib stands proud of the toothed face
      slot_clearance=0.00025,    # m, per side between the strap and the slot walls
      slot_length=0.008,         # m
      head_pos=[0.06, 0.0, 0.13],  # m, slot entrance centre
  )


def validate(cfg: config_dict.ConfigDict) -> None:
  bimanual.validate(cfg.rig)
  if not 0.004 <= cfg.strap_width <= 0.02:
    raise ValueError(f"strap_width must be in [0.004, 0.02] m, got {cfg.strap_width}")
  if not 0.0008 <= cfg.strap_thickness <= 0.003:
    raise ValueError(f"strap_thickness must be in [0.0008, 0.003] m, got {cfg.strap_thickness}")
  if not 1 <= cfg.trailing_segments <= 20:
    raise ValueError(f"trailing_segments must be in [1, 20], got {cfg.trailing_segments}")
  if not 0.03 <= cfg.root_length <= 0.1:
    raise ValueError(f"root_length must be in [0.03, 0.1] m, got {cfg.root_length}")
  if not 0.0005 <= cfg.tooth_pitch <= 0.005:
    raise ValueError(f"tooth_pitch must be in [0.0005, 0.005] m, got {cfg.tooth_pitch}")
  if not 0 < cfg.tooth_height <= 0.0006:
    raise ValueError(f"tooth_height must be in (0, 0.0006] m, got {cfg.tooth_height}")
  if not 0.0001 <= cfg.slot_clearance <= 0.001:
    raise ValueError(f"slot_clearance must be in [0.0001, 0.001] m, got {cfg.slot_clearance}")
  if cfg.rib_height <= 2 * cfg.slot_clearance:
    raise ValueError(f"rib_height ({cfg.rib_height} m) must exceed twice slot_clearance "
                     f"({2 * cfg.slot_clearance} m), or a turned-over strap slips past the pawl")
  if not cfg.rib_radius < cfg.rib_height <= 2 * cfg.rib_radius:
    raise ValueError(f"rib_height must be in (rib_radius, 2 rib_radius] = ({cfg.rib_radius}, "
                     f"{2 * cfg.rib_radius}] m, got {cfg.rib_height}")
  pad_half_w = cfg.rig.pad_half_width
  if abs(cfg.grasp_offset) + pad_half_w > cfg.root_length / 2:
    raise ValueError(f"grasp_offset ({cfg.grasp_offset} m) puts the pads (half width "
                     f"{pad_half_w} m) past the end of strap_0 (half length "
                     f"{cfg.root_length / 2} m)")


def teeth(cfg) -> texture.Texture:
  """The toothed face: +y of strap_0, ridges across the strap (repeating along x)."""
  return texture.Texture("ridges", cfg.tooth_pitch, cfg.tooth_height, face_axis=1,
                         face_sign=1, along_axis=0)


def distance_offsets(cfg) -> dict:
  """For tactile.TactileSensors: the teeth, felt by the pads only."""
  return {"strap_0": teeth(cfg).height_at}


def tip_offset(cfg) -> float:
  """Distance from the strap_0 centre to its tip, m."""
  return cfg.root_length / 2


def _strap(cfg) -> str:
  hl, ht, hw = cfg.root_length / 2, cfg.strap_thickness / 2, cfg.strap_width / 2
  rib_y = ht + cfg.rib_height - cfg.rib_radius
  # The rib runs along the insertable front: from just ahead of the pads to near the tip.
  rib_x0 = cfg.grasp_offset + cfg.rig.pad_half_width + 0.001
  rib_x1 = hl - 0.002
  rib_half = (rib_x1 - rib_x0) / 2 - cfg.rib_radius
  seg = cfg.segment_length
  # nylon, with armature on the light links so that explicit Euler stays stable
  links = []
  for i in range(1, cfg.trailing_segments + 1):
    pos = -hl if i == 1 else -seg
    hinge = (f'<joint name="strap_hinge_{i}" type="hinge" axis="0 0 1" stiffness="0.002" '
             'damping="2e-4" armature="1e-5"/>')
    link = (f'<geom name="strap_{i}" type="box" size="{fmt([seg / 2, ht, hw])}" '
            f'pos="{-seg / 2:.6g} 0 0" density="1100" rgba="0.9 0.9 0.85 1"/>')
    links.append(f"""<body name="strap_{i}" pos="{pos:.6g} 0 0" gravcomp="1">
        {hinge}
        {link}""")
  chain = "\n        ".join(links) + "\n      " + "</body>" * cfg.trailing_segments
  root = (f'<geom name="strap_0" type="box" size="{fmt([hl, ht, hw])}" contype="{_STRAP_BIT}" '
          f'conaffinity="{bimanual.pad_bit(GRASP_ARM)}"\n'
          f'            solref="0.005 1" density="{cfg.root_density:.6g}" '
          'rgba="0.9 0.9 0.85 1"/>')
  rib = (f'<geom name="strap_rib" type="capsule" size="{cfg.rib_radius:.6g} {rib_half:.6g}" '
         f'pos="{(rib_x0 + rib_x1) / 2:.6g} {rib_y:.6g} 0"\n'
         f'            quat="0.70710678 0 0.70710678 0" contype="{_RIB_BIT}" density="1100" '
         'rgba="0.9 0.9 0.85 1"/>')
  return f"""
    <body name="strap_0" pos="{fmt(cfg.strap_start)}" gravcomp="1">
      <joint name="strap_root" type="free" armature="1e-5"/>
      {root}
      {rib}
      <site name="strap_tip" pos="{hl:.6g} 0 0" size="0.001"/>
      <site name="strap_grasp" pos="{cfg.grasp_offset:.6g} 0 0" size="0.001"/>
      {chain}
    </body>"""


def _head(cfg) -> str:
  ht, hw, c = cfg.strap_thickness / 2, cfg.strap_width / 2, cfg.slot_clearance
  length = cfg.slot_length
  wall_r = 0.0015
  wall_y = ht + c + wall_r
  wall_z = hw - 0.0015        # the capsules hold the strap near its edges
  # The pawl spans nearly the strap's width, so that a turned-over strap pushed hard
  # cannot shift along z in the grasp and slip its rib past it.
  pawl_half_z = hw - 0.0005
  caps = []
  for name, y, z, affinity in (("wall_teeth_upper", wall_y, wall_z, _STRAP_BIT | _RIB_BIT),
                               ("wall_teeth_lower", wall_y, -wall_z, _STRAP_BIT | _RIB_BIT),
                               ("wall_smooth_upper", -wall_y, wall_z, _STRAP_BIT),
                               ("wall_smooth_lower", -wall_y, -wall_z, _STRAP_BIT)):
    caps.append(f'<geom name="{name}" type="capsule" size="{wall_r:.6g} {length / 2:.6g}" '
                f'pos="{fmt([length / 2, y, z])}" quat="0.70710678 0 0.70710678 0" '
                f'conaffinity="{affinity}" condim="1" class="head"/>')
  pawl_half = [length / 2, 0.001, pawl_half_z]
  pawl = (f'<geom name="pawl" type="box" size="{fmt(pawl_half)}" '
          f'pos="{fmt([length / 2, -(ht + c + pawl_half[1]), 0])}" conaffinity="{_RIB_BIT}" '
          f'condim="1" class="head"/>')
  # visual housing, no collision: top, bottom and the two sides of the head
  shell_z = hw + 0.004
  shell = [f'<geom name="head_top" type="box" size="{fmt([length / 2, 0.006, 0.0015])}" '
           f'pos="{fmt([length / 2, 0, shell_z])}" class="head"/>',
           f'<geom name="head_bottom" type="box" size="{fmt([length / 2, 0.006, 0.0015])}" '
           f'pos="{fmt([length / 2, 0, -shell_z])}" class="head"/>',
           f'<geom name="head_side_teeth" type="box" size="{fmt([length / 2, 0.0015, shell_z])}" '
           f'pos="{fmt([length / 2, wall_y + 0.003, 0])}" class="head"/>',
           f'<geom name="head_side_smooth" type="box" size="{fmt([length / 2, 0.0015, shell_z])}" '
           f'pos="{fmt([length / 2, -wall_y - 0.003, 0])}" class="head"/>',
           '<geom name="head_post" type="box" '
           f'size="0.004 0.004 {cfg.head_pos[2] / 2 - shell_z / 2:.6g}" '
           f'pos="{fmt([length / 2, 0, -(cfg.head_pos[2] + shell_z) / 2])}" class="head"/>']
  return f"""
    <body name="head" pos="{fmt(cfg.head_pos)}">
      {" ".join(caps)}
      {pawl}
      {" ".join(shell)}
      <site name="slot_entrance" pos="0 0 0" size="0.001"/>
    </body>"""


def build_xml(cfg: config_dict.ConfigDict) -> str:
  validate(cfg)
  defaults = ('<default class="head"><geom solref="0.005 1" solimp="0.95 0.99 0.001" '
              'rgba="0.25 0.25 0.3 1"/></default>')
  return bimanual.assemble(cfg.rig, "zip_tie_insertion", defaults, "",
                           _strap(cfg) + _head(cfg))


def load(cfg: config_dict.ConfigDict) -> mujoco.MjModel:
  return mujoco.MjModel.from_xml_string(build_xml(cfg))


def contact_pair_count(m: mujoco.MjModel) -> int:
  """Geom pairs that may collide (the MJX cost driver), as contype/conaffinity allow."""
  n = 0
  for g1 in range(m.ngeom):
    for g2 in range(g1 + 1, m.ngeom):
      b1, b2 = m.geom_bodyid[g1], m.geom_bodyid[g2]
      if b1 == b2:
        continue
      if (m.geom_contype[g1] & m.geom_conaffinity[g2]) or (
          m.geom_contype[g2] & m.geom_conaffinity[g1]):
        n += 1
  return n


def strap_axes(xmat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
  """(long axis, teeth normal) of strap_0 from its rotation matrix [3, 3]."""
  return xmat[:, 0], xmat[:, 1]
