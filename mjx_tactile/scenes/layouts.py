"""Taxel layouts of the finger pads: which `plate` mesh each tactile sensor uses."""

import dataclasses


@dataclasses.dataclass(frozen=True)
class TaxelLayout:
  """A rectangular taxel grid on a pad face; taxels sit at the centres of `cols x rows` cells."""
  name: str
  cols: int       # taxels along the pad's width (world x in the gripper frame)
  rows: int       # taxels along the pad's height (world z in the gripper frame)
  pitch: float    # centre-to-centre spacing, m

  @property
  def num_taxels(self) -> int:
    return self.cols * self.rows

  @property
  def half_extent(self) -> tuple[float, float]:
    return 0.5 * self.cols * self.pitch, 0.5 * self.rows * self.pitch


LAYOUTS = {
    # Contactile PapillArray (TaMeSo-bot, seed 001): 9 pillars on a 3x3 grid.
    "papillarray": TaxelLayout("papillarray", cols=3, rows=3, pitch=3.5e-3),
    # uSkin 4x6 taxels per finger.
    "uskin": TaxelLayout("uskin", cols=6, rows=4, pitch=4.5e-3),
    # A GelSight-style dense pad: 32x24 depth pixels over 16 x 12 mm.
    "gelsight": TaxelLayout("gelsight", cols=32, rows=24, pitch=0.5e-3),
}


def get_layout(name: str) -> TaxelLayout:
  if name not in LAYOUTS:
    raise ValueError(f"tactile_layout must be one of {sorted(LAYOUTS)}, got {name!r}")
  return LAYOUTS[name]
