"""Tactile-only surface textures: a periodic height field on one face of a box geom.

The zip tie's teeth and the Velcro's hooks and loops are sub-millimetre (seed 003, Figs. 5
and 6): the cameras cannot resolve them, only a dense tactile pad can. Modelling them as
collision geometry would multiply MJX's contact pairs, so they exist only for the tactile
proxy: `TactileSensors(..., distance_offsets={geom_name: texture.height})` subtracts the
texture's height from the geom's signed distance at each taxel, so the face reads as
raised by h(x) >= 0. Physics, cameras and C MuJoCo's own sensor see the plain face.

Where a taxel already penetrates the plain face (d < 0), the textured depth is exactly
d_plain + h; where it does not, the texture may add a shallow contact of depth h - d.
Only taxels on the textured face's side of the geom (sign * x[axis] > 0, geom frame) feel
the texture, so the opposite face stays smooth.
"""

import dataclasses

import jax
import jax.numpy as jnp

KINDS = ("ridges", "bumps")


@dataclasses.dataclass(frozen=True)
class Texture:
  """A raised-cosine height field on the face `sign * x[face_axis] = max` of a geom.

  ridges: h = height * r(u), one ridge per pitch along `along_axis` (zip-tie teeth);
  bumps:  h = height * r(u) * r(v) over the two in-face axes (Velcro hooks and loops);
  with r(s) = (1 - cos(2 pi s / pitch)) / 2 in [0, 1], so h is in [0, height].
  """
  kind: str
  pitch: float        # m, period of the pattern
  height: float       # m, peak height above the plain face
  face_axis: int      # 0, 1, 2: the geom-frame axis the textured face is normal to
  face_sign: int      # +1 or -1: which of the two faces along face_axis
  along_axis: int     # ridges: the in-face axis the ridges repeat along

  def __post_init__(self):
    if self.kind not in KINDS:
      raise ValueError(f"texture kind must be one of {KINDS}, got {self.kind!r}")
    if not self.pitch > 0:
      raise ValueError(f"texture pitch must be > 0 m, got {self.pitch}")
    if not self.height >= 0:
      raise ValueError(f"texture height must be >= 0 m, got {self.height}")
    if self.face_axis not in (0, 1, 2) or self.along_axis not in (0, 1, 2) \
        or self.face_axis == self.along_axis:
      raise ValueError(f"texture axes must be distinct in (0, 1, 2), got face_axis="
                       f"{self.face_axis}, along_axis={self.along_axis}")
    if self.face_sign not in (-1, 1):
      raise ValueError(f"texture face_sign must be +1 or -1, got {self.face_sign}")

  def height_at(self, local: jax.Array) -> jax.Array:
    """[N] texture height (m) at points `local` [N, 3] in the geom frame."""
    raised = lambda s: 0.5 * (1.0 - jnp.cos(2.0 * jnp.pi * s / self.pitch))
    u = raised(local[..., self.along_axis])
    if self.kind == "bumps":
      other = 3 - self.face_axis - self.along_axis
      u = u * raised(local[..., other])
    on_face = self.face_sign * local[..., self.face_axis] > 0
    return jnp.where(on_face, self.height * u, 0.0)


def combine(*textures: Texture):
  """One offset function of several textures (on different faces of one geom): [N, 3] -> [N]."""
  def height(local: jax.Array) -> jax.Array:
    return sum(t.height_at(local) for t in textures)
  return height
