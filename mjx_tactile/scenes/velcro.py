"""The Velcro scene (seed 003, Fig. 8): a strip fixed hook side up on a block, and a second
strip standing on edge beside it, around the bimanual rig (scenes/bimanual.py).

`strip_a` is welded to the world, lying flat, its hook face up (+z). `strip_b` (free
joint, gravity-compensated: the seed's two supports) stands along +x with its faces +-y:
its hook face is its own +y face, its loop face its own -y face. Hook and loop are
tactile-only textures (mjx_tactile.texture): bumps of `hook_pitch` x `hook_height` against
a finer, lower pattern; the cameras see two identical plain faces.

Collisions: strip_b touches both hands' pads and strip_a; nothing else collides.
"""

import mujoco
from ml_collections import config_dict

from mjx_tactile import texture
from mjx_tactile.scenes import bimanual
from mjx_tactile.scenes.bimanual import fmt

_STRIP_BIT = bimanual.FREE_BITS


def default_config() -> config_dict.ConfigDict:
  rig = bimanual.default_config()
  rig.left_home = [-0.048, 0.0, 0.14]
  rig.right_home = [0.10, 0.10, 0.18]
  return config_dict.create(
      rig=rig,
      strip_width=0.020,         # m (Fig. 6: 2 cm)
      strip_thickness=0.002,     # m
      strip_b_length=0.080,      # m
      strip_a_length=0.120,      # m
      strip_a_pos=[0.04, 0.0, 0.05],    # m, centre of strip_a's top face... its centre
      strip_b_start=[-0.02, 0.0, 0.10],  # m, centre of strip_b at reset (before noise)
      grasp_offset=-0.028,       # m, grasp point along strip_b from its centre
      hook_pitch=0.002,          # m
      hook_height=0.0004,        # m
      loop_pitch=0.0015,         # m
      loop_height=0.00008,       # m
      strip_density=10000.0,     # kg/m^3, heavy on purpose: see zip_tie.root_density
  )


def validate(cfg: config_dict.ConfigDict) -> None:
  bimanual.validate(cfg.rig)
  if not 0.01 <= cfg.strip_width <= 0.04:
    raise ValueError(f"strip_width must be in [0.01, 0.04] m, got {cfg.strip_width}")
  if not 0.001 <= cfg.strip_thickness <= 0.004:
    raise ValueError(f"strip_thickness must be in [0.001, 0.004] m, got {cfg.strip_thickness}")
  if not cfg.strip_b_length <= cfg.strip_a_length <= 0.3:
    raise ValueError(f"strip lengths must satisfy strip_b_length <= strip_a_length <= 0.3 m, "
                     f"got {cfg.strip_b_length}, {cfg.strip_a_length}")
  if not 0 < cfg.loop_height < cfg.hook_height <= 0.001:
    raise ValueError(f"need 0 < loop_height < hook_height <= 0.001 m, got {cfg.loop_height}, "
                     f"{cfg.hook_height}")
  for field in ("hook_pitch", "loop_pitch"):
    if not 0.0005 <= cfg[field] <= 0.005:
      raise ValueError(f"{field} must be in [0.0005, 0.005] m, got {cfg[field]}")
  if abs(cfg.grasp_offset) + cfg.rig.pad_half_width > cfg.strip_b_length / 2:
    raise ValueError(f"grasp_offset ({cfg.grasp_offset} m) puts the pads past the end of strip_b")


def hook(cfg, face_axis: int, face_sign: int) -> texture.Texture:
  return texture.Texture("bumps", cfg.hook_pitch, cfg.hook_height, face_axis, face_sign,
                         along_axis=0)


def loop(cfg, face_axis: int, face_sign: int) -> texture.Texture:
  return texture.Texture("bumps", cfg.loop_pitch, cfg.loop_height, face_axis, face_sign,
                         along_axis=0)


def distance_offsets(cfg) -> dict:
  """For tactile.TactileSensors: hook on strip_b's +y face, loop on its -y face, hook on
  strip_a's top."""
  return {"strip_b": texture.combine(hook(cfg, 1, 1), loop(cfg, 1, -1)),
          "strip_a": hook(cfg, 2, 1).height_at}


def strip_a_top(cfg) -> float:
  return cfg.strip_a_pos[2] + cfg.strip_thickness / 2


def build_xml(cfg: config_dict.ConfigDict) -> str:
  validate(cfg)
  ht, hw = cfg.strip_thickness / 2, cfg.strip_width / 2
  pads = bimanual.LEFT_PAD | bimanual.RIGHT_PAD
  a_pos = cfg.strip_a_pos
  block = ('<geom name="block" type="box" '
           f'size="{fmt([cfg.strip_a_length / 2, hw + 0.005, (a_pos[2] - ht) / 2])}" '
           f'pos="{fmt([a_pos[0], a_pos[1], (a_pos[2] - ht) / 2])}" rgba="0.5 0.5 0.55 1"/>')
  strip_a = (f'<geom name="strip_a" type="box" size="{fmt([cfg.strip_a_length / 2, hw, ht])}" '
             f'pos="{fmt(a_pos)}" conaffinity="{_STRIP_BIT}"\n'
             '          solref="0.005 1" rgba="0.15 0.15 0.15 1"/>')
  strip_b = (f'<geom name="strip_b" type="box" size="{fmt([cfg.strip_b_length / 2, ht, hw])}" '
             f'contype="{_STRIP_BIT}" conaffinity="{pads}"\n'
             f'            solref="0.005 1" density="{cfg.strip_density:.6g}" '
             'rgba="0.15 0.15 0.15 1"/>')
  world = f"""
    {block}
    {strip_a}
    <body name="strip_b" pos="{fmt(cfg.strip_b_start)}" gravcomp="1">
      <joint name="strip_b_root" type="free" armature="1e-5"/>
      {strip_b}
      <site name="strip_b_grasp" pos="{cfg.grasp_offset:.6g} 0 0" size="0.001"/>
    </body>"""
  return bimanual.assemble(cfg.rig, "velcro_fastening", "", "", world)


def load(cfg: config_dict.ConfigDict) -> mujoco.MjModel:
  return mujoco.MjModel.from_xml_string(build_xml(cfg))
