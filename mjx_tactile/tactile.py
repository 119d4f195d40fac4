"""MJCF `<tactile>` sensors computed in JAX, as C MuJoCo 4.0.1 computes them.

`mjx.put_model` accepts tactile sensors but MJX leaves their sensordata at zero. This
module reproduces C MuJoCo's sensor (engine_sensor.c, mjSENS_TACTILE), validated against
the installed C MuJoCo in tests/test_tactile.py:

- the sensor's `objid` is a mesh and its `refid` a geom; the mesh vertices, placed by the
  geom pose, are the taxels;
- the geoms that count are those in an active contact with the sensor geom's weld body;
- per taxel and per such geom, depth = -min(sdf_geom(taxel), 0) with MuJoCo's own
  primitive distances (`mjx_tactile.sdf`); the sensor keeps the maximum over geoms;
- where a geom penetrates, the relative velocity of the two bodies at the taxel point is
  projected on the mesh's per-vertex frame vectors 2 and 3 (carried by the geom pose), and
  the absolute values are summed over geoms;
- sensordata is [depth (N), |v.t1| (N), |v.t2| (N)] per sensor.

Mesh geoms need an octree (`needsdf`) in C MuJoCo and are skipped without one, as here;
meshes with an octree are refused, since this proxy has no octree distance.

Optionally, `distance_offsets` maps geom names to functions [N, 3] -> [N] (taxels in that
geom's frame) subtracted from its signed distance: a surface texture that only this proxy
sees (`mjx_tactile.texture`). With none given, the proxy is C MuJoCo's sensor exactly.

On top of the raw layer sit TacSL-style penalty forces and tactile images.
"""

import dataclasses
from typing import Callable, Mapping, Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco import mjx

from mjx_tactile import mjx_internals, sdf


@struct.dataclass
class TaxelReading:
  depth: jax.Array  # [S, N] penetration depth, m (MuJoCo's tactile convention, >= 0)
  slip: jax.Array   # [S, N, 2] signed relative speed along the pad's two in-plane axes, m/s


@dataclasses.dataclass(frozen=True)
class _Candidate:
  geom_id: int
  geom_type: int
  body_id: int


@dataclasses.dataclass(frozen=True)
class _SensorLayout:
  name: str
  adr: int
  geom_id: int
  weld_id: int
  taxel_local: np.ndarray     # [N, 3] taxel positions in the sensor geom frame
  frame_t1: np.ndarray        # [N, 3] MuJoCo's frame vector 2, geom frame (zeros if absent)
  frame_t2: np.ndarray        # [N, 3] MuJoCo's frame vector 3, geom frame
  shear_axes: np.ndarray      # [N, 2, 3] the pad's in-plane axes, geom frame
  grid_index: np.ndarray      # [H, W] taxel id of each image pixel, or [0, 0] if not a grid
  candidates: tuple[_Candidate, ...]


def _collidable(m: mujoco.MjModel, g1: int, g2: int) -> bool:
  return bool((m.geom_contype[g1] & m.geom_conaffinity[g2]) or
              (m.geom_contype[g2] & m.geom_conaffinity[g1]))


def _candidate_geoms(m: mujoco.MjModel, weld_id: int) -> tuple[_Candidate, ...]:
  """Geoms that can ever be in contact with the weld body (its contact partners)."""
  own = [g for g in range(m.ngeom) if m.body_weldid[m.geom_bodyid[g]] == weld_id]
  excluded = {tuple(sorted((int(b1), int(b2)))) for b1, b2 in
              zip(m.exclude_signature >> 16, m.exclude_signature & 0xFFFF)}
  partners = set()
  for g in range(m.ngeom):
    if g in own:
      continue
    for h in own:
      pair = tuple(sorted((int(m.geom_bodyid[g]), int(m.geom_bodyid[h]))))
      if _collidable(m, g, h) and pair not in excluded:
        partners.add(g)
  for g1, g2 in zip(m.pair_geom1, m.pair_geom2):
    if g1 in own and g2 not in own:
      partners.add(int(g2))
    if g2 in own and g1 not in own:
      partners.add(int(g1))
  out = []
  for g in sorted(partners):
    gtype = int(m.geom_type[g])
    if gtype == mujoco.mjtGeom.mjGEOM_MESH:
      if m.mesh_octadr[m.geom_dataid[g]] != -1:
        raise ValueError(
            f"geom {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g)!r} is a mesh with an "
            "octree (needsdf); the JAX tactile proxy has no octree distance. Touch tactile "
            "pads with primitive geoms (plane, sphere, capsule, ellipsoid, cylinder, box).")
      continue  # C MuJoCo skips meshes without an octree too
    if gtype not in sdf.DISTANCE_BY_GEOM_TYPE:
      raise ValueError(f"geom {g} of type {gtype} touches a tactile pad; unsupported type")
    out.append(_Candidate(g, gtype, int(m.geom_bodyid[g])))
  return tuple(out)


def _plate_axes(taxel_local: np.ndarray, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
  """In-plane shear axes [N, 2, 3] and image grid [H, W] of a (planar) taxel mesh."""
  n = len(taxel_local)
  centred = taxel_local - taxel_local.mean(0)
  _, sing, vt = np.linalg.svd(centred, full_matrices=True)
  normal = vt[2]
  planar = n >= 3 and sing[-1] <= 1e-9 * max(sing[0], 1e-30)
  if frames is not None:
    # Of MuJoCo's three frame vectors, the one along the plate normal is not a shear axis.
    align = np.abs(np.einsum("nkj,j->nk", frames, normal))
    normal_k = np.argmax(align, axis=1)
    keep = np.array([[k for k in range(3) if k != nk] for nk in normal_k])
    shear = np.take_along_axis(frames, keep[:, :, None], axis=1)
  else:
    shear = np.broadcast_to(vt[:2], (n, 2, 3)).copy()
  if not planar:
    return shear, np.zeros((0, 0), np.int32)
  u = centred @ shear[0, 0]
  v = centred @ shear[0, 1]
  grid = np.zeros((0, 0), np.int32)
  us, vs = np.unique(np.round(u, 9)), np.unique(np.round(v, 9))
  if len(us) * len(vs) == n:
    col = np.searchsorted(us, np.round(u, 9))
    row = np.searchsorted(vs, np.round(v, 9))
    grid = np.full((len(vs), len(us)), -1, np.int32)
    grid[row, col] = np.arange(n)
    if (grid < 0).any():
      grid = np.zeros((0, 0), np.int32)
  return shear, grid


class TactileSensors:
  """All `<tactile>` sensors of a model, computed from `mjx.Data` under jit.

  Usage:
    sensors = TactileSensors(mj_model)
    flat = sensors.sensordata(mjx_data)      # [sum of sensor dims], as C MuJoCo
    reading = sensors.read(mjx_data)          # TaxelReading [S, N], [S, N, 2]
  """

  def __init__(self, mj_model: mujoco.MjModel, names: Sequence[str] | None = None,
               distance_offsets: Mapping[str, Callable[[jax.Array], jax.Array]] | None = None):
    m = mj_model
    self._offsets = {}
    for geom_name, offset in (distance_offsets or {}).items():
      geom_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, geom_name)
      if geom_id < 0:
        raise ValueError(f"distance_offsets: unknown geom {geom_name!r}")
      self._offsets[geom_id] = offset
    ids = [i for i in range(m.nsensor) if m.sensor_type[i] == mujoco.mjtSensor.mjSENS_TACTILE]
    all_names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_SENSOR, i) or f"tactile{i}"
                 for i in ids]
    if names is not None:
      unknown = sorted(set(names) - set(all_names))
      if unknown:
        raise ValueError(f"unknown tactile sensor(s) {unknown}; the model has {all_names}")
      ids = [ids[all_names.index(n)] for n in names]
      all_names = list(names)
    if not ids:
      raise ValueError("the model declares no <tactile> sensor")
    self._weld_of_geom = np.asarray(m.body_weldid[m.geom_bodyid], np.int32)
    self._body_rootid = np.asarray(m.body_rootid, np.int32)
    layouts = []
    for name, i in zip(all_names, ids):
      mesh_id, geom_id = int(m.sensor_objid[i]), int(m.sensor_refid[i])
      nvert = int(m.mesh_vertnum[mesh_id])
      verts = m.mesh_vert[m.mesh_vertadr[mesh_id]:m.mesh_vertadr[mesh_id] + nvert]
      frames = None
      if m.mesh_normalnum[mesh_id] == 3 * nvert:
        adr = m.mesh_normaladr[mesh_id]
        frames = np.asarray(m.mesh_normal[adr:adr + 3 * nvert], np.float64).reshape(nvert, 3, 3)
      shear, grid = _plate_axes(np.asarray(verts, np.float64), frames)
      zeros = np.zeros((nvert, 3))
      weld = int(m.body_weldid[m.geom_bodyid[geom_id]])
      layouts.append(_SensorLayout(
          name=name, adr=int(m.sensor_adr[i]), geom_id=geom_id, weld_id=weld,
          taxel_local=np.asarray(verts, np.float64),
          frame_t1=frames[:, 1] if frames is not None else zeros,
          frame_t2=frames[:, 2] if frames is not None else zeros,
          shear_axes=shear, grid_index=grid,
          candidates=_candidate_geoms(m, weld)))
    self._layouts = tuple(layouts)
    self._geom_size = np.asarray(m.geom_size)

  @property
  def names(self) -> tuple[str, ...]:
    return tuple(layout.name for layout in self._layouts)

  @property
  def num_taxels(self) -> tuple[int, ...]:
    return tuple(len(layout.taxel_local) for layout in self._layouts)

  @property
  def grid_shapes(self) -> tuple[tuple[int, int], ...]:
    """(H, W) of each sensor's taxel grid; (0, 0) if the mesh is not a regular grid."""
    return tuple(layout.grid_index.shape for layout in self._layouts)

  def grid_index(self, sensor: int) -> np.ndarray:
    return self._layouts[sensor].grid_index

  def _active_partners(self, data: mjx.Data, layout: _SensorLayout) -> jax.Array:
    """[G] whether each candidate geom is in an active contact with the weld body."""
    contact = mjx_internals.contacts(data)
    if not layout.candidates or contact.dist.shape[0] == 0:
      return jnp.zeros((len(layout.candidates),), bool)
    geom = contact.geom
    weld = jnp.asarray(self._weld_of_geom)
    active = contact.dist < contact.includemargin
    w1, w2 = weld[geom[:, 0]], weld[geom[:, 1]]
    ids = jnp.asarray([c.geom_id for c in layout.candidates])[:, None]
    touching = ((w1 == layout.weld_id) & (geom[:, 1] == ids)) | (
        (w2 == layout.weld_id) & (geom[:, 0] == ids))
    return jnp.any(touching & active[None], axis=1)

  def _point_velocity(self, data: mjx.Data, body: int, points: jax.Array) -> jax.Array:
    """[N, 3] linear velocity of `body` at world `points` [N, 3]."""
    cvel = data.cvel[body]
    com = data.subtree_com[self._body_rootid[body]]
    return cvel[3:] + jnp.cross(cvel[:3], points - com)

  def _sensor(self, data: mjx.Data, layout: _SensorLayout, geom_size: jax.Array | None = None):
    """Depth [N], |v.t1| [N], |v.t2| [N] as C MuJoCo, and signed slip [N, 2]; the
    candidate geoms' sizes from `geom_size` [ngeom, 3] (the model's) where given."""
    sizes = self._geom_size if geom_size is None else geom_size
    rot = data.geom_xmat[layout.geom_id]
    taxels = data.geom_xpos[layout.geom_id] + jnp.asarray(layout.taxel_local) @ rot.T
    t1 = jnp.asarray(layout.frame_t1) @ rot.T
    t2 = jnp.asarray(layout.frame_t2) @ rot.T
    shear = jnp.einsum("nkj,ij->nki", jnp.asarray(layout.shear_axes), rot)
    n = taxels.shape[0]
    depth = jnp.zeros((n,))
    abs_t1, abs_t2, slip = jnp.zeros((n,)), jnp.zeros((n,)), jnp.zeros((n, 2))
    active = self._active_partners(data, layout)
    v_sensor = self._point_velocity(data, layout.weld_id, taxels)
    for k, cand in enumerate(layout.candidates):
      local = (taxels - data.geom_xpos[cand.geom_id]) @ data.geom_xmat[cand.geom_id]
      dist = sdf.DISTANCE_BY_GEOM_TYPE[cand.geom_type](local,
                                                       jnp.asarray(sizes[cand.geom_id]))
      if cand.geom_id in self._offsets:
        dist = dist - self._offsets[cand.geom_id](local)
      pen = jnp.where(active[k], -jnp.minimum(dist, 0.0), 0.0)
      touching = pen > 0
      v_rel = v_sensor - self._point_velocity(data, cand.body_id, taxels)
      depth = jnp.maximum(depth, pen)
      abs_t1 += jnp.where(touching, jnp.abs(jnp.sum(v_rel * t1, -1)), 0.0)
      abs_t2 += jnp.where(touching, jnp.abs(jnp.sum(v_rel * t2, -1)), 0.0)
      slip += jnp.where(touching[:, None], jnp.einsum("nj,nkj->nk", v_rel, shear), 0.0)
    return depth, abs_t1, abs_t2, slip

  def _blocks(self, data: mjx.Data) -> list[jax.Array]:
    """Per sensor, its [3 N] sensordata block: depths, |v.t1|, |v.t2|."""
    blocks = []
    for layout in self._layouts:
      depth, abs_t1, abs_t2, _ = self._sensor(data, layout)
      blocks.append(jnp.concatenate([depth, abs_t1, abs_t2]))
    return blocks

  def sensordata(self, data: mjx.Data) -> jax.Array:
    """[sum_s 3 N_s] what C MuJoCo writes into sensordata for these sensors, in order."""
    return jnp.concatenate(self._blocks(data))

  def write(self, data: mjx.Data) -> mjx.Data:
    """`data` with the tactile entries of `sensordata` filled in, as C MuJoCo fills them."""
    sensordata = data.sensordata
    for layout, block in zip(self._layouts, self._blocks(data)):
      sensordata = sensordata.at[layout.adr:layout.adr + block.shape[0]].set(block)
    return data.replace(sensordata=sensordata)

  def read(self, data: mjx.Data, geom_size: jax.Array | None = None) -> TaxelReading:
    """Depth [S, N] and signed in-plane slip [S, N, 2] of all sensors (equal N required).
    `geom_size` [ngeom, 3]: the geoms' sizes to use, e.g. a traced mjx.Model's (default:
    those of the model the sensors were built from)."""
    if len(set(self.num_taxels)) != 1:
      raise ValueError(f"read() stacks sensors and needs equal taxel counts, got {self.num_taxels}")
    out = [self._sensor(data, layout, geom_size) for layout in self._layouts]
    return TaxelReading(depth=jnp.stack([o[0] for o in out]),
                        slip=jnp.stack([o[3] for o in out]))


def penalty_forces(reading: TaxelReading, normal_stiffness: float, shear_stiffness: float,
                   friction: float) -> jax.Array:
  """[S, N, 3] per-taxel (F_n, F_t1, F_t2), N: the TacSL penalty model.

  F_n = k_n d and F_t = clip(k_t v_t, -mu F_n, mu F_n) (TacSL, Akinola et al. 2025).
  """
  normal = normal_stiffness * reading.depth
  limit = friction * normal[..., None]
  shear = jnp.clip(shear_stiffness * reading.slip, -limit, limit)
  return jnp.concatenate([normal[..., None], shear], axis=-1)


def depth_image(depth: jax.Array, grid_index: np.ndarray, max_depth: float) -> jax.Array:
  """[..., H, W] uint8 tactile image of taxel depths [..., N]; 255 at `max_depth` metres."""
  if grid_index.size == 0:
    raise ValueError("this sensor's taxels do not form a grid; use a `plate` mesh")
  pixels = depth[..., jnp.asarray(grid_index)]
  return jnp.round(jnp.clip(pixels / max_depth, 0.0, 1.0) * 255.0).astype(jnp.uint8)


def marker_displacement(shear: jax.Array, contact: jax.Array, iterations: int) -> jax.Array:
  """[H, W, 2] marker displacement of a gel pad from the shear inside the contact patch.

  Inside the contact (`contact` [H, W] bool) markers move with the surface (`shear`
  [H, W, 2]); outside, the gel relaxes to the discrete harmonic field that solves
  Laplace's equation with the contact patch as boundary (zero displacement at the rim).
  Solved by `iterations` Jacobi sweeps.
  """
  fixed = contact[..., None]
  field = jnp.where(fixed, shear, 0.0)

  def sweep(field, _):
    padded = jnp.pad(field, ((1, 1), (1, 1), (0, 0)))
    mean = 0.25 * (padded[:-2, 1:-1] + padded[2:, 1:-1] + padded[1:-1, :-2] + padded[1:-1, 2:])
    return jnp.where(fixed, shear, mean), None

  field, _ = jax.lax.scan(sweep, field, None, length=iterations)
  return field


def elastic_shear(shear: jax.Array, reading: TaxelReading, dt: float, normal_stiffness: float,
                  shear_stiffness: float, friction: float) -> jax.Array:
  """[S, N, 2] per-taxel elastic shear force after `dt` s of the slip in `reading`, N.

  A brush model of a skin that sticks to the object (uSkin's magnets measure the skin's
  deformation, seed 002): while a taxel touches, its shear grows by k_s v_t dt and is
  capped at the friction limit mu F_n (then it slides); out of contact it relaxes to 0.
  Unlike `penalty_forces`' viscous F_t = k_t v_t, it keeps a steady press's shear.
  """
  normal = normal_stiffness * reading.depth
  limit = friction * normal[..., None]
  grown = jnp.clip(shear + shear_stiffness * dt * reading.slip, -limit, limit)
  return jnp.where(reading.depth[..., None] > 0, grown, 0.0)
