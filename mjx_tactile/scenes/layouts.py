"""Taxel layouts of the finger pads: which `plate` mesh each tactile sensor uses."""

import dataclasses
import re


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


# "grid:COLSxROWS" fits its grid into the GelSight pad's 16 x 12 mm (bench.sim_scaling's
# taxel counts, 9 to 3072 per pad)
GRID_EXTENT = (16e-3, 12e-3)
_GRID = re.compile(r"grid:(\d+)x(\d+)")


def get_layout(name: str) -> TaxelLayout:
  """A named layout of LAYOUTS, or "grid:COLSxROWS": a COLS x ROWS grid of the largest
  pitch that fits GRID_EXTENT."""
  if name in LAYOUTS:
    return LAYOUTS[name]
  grid = _GRID.fullmatch(name)
  if grid is None or min(int(grid[1]), int(grid[2])) < 1:
    raise ValueError(f"tactile_layout must be one of {sorted(LAYOUTS)} or 'grid:COLSxROWS' "
                     f"(e.g. 'grid:64x48'), got {name!r}")
  cols, rows = int(grid[1]), int(grid[2])
  pitch = min(GRID_EXTENT[0] / cols, GRID_EXTENT[1] / rows)
  return TaxelLayout(name, cols=cols, rows=rows, pitch=pitch)
