"""Batched ray-cast cameras: depth and segmentation images of MJCF cameras, in JAX.

Every pixel casts one ray through its centre with `mjx.ray`, as C MuJoCo's `mj_ray` would
(tests/test_cameras.py checks both images against `mj_ray` per pixel and the depth against
`mujoco.Renderer`). MuJoCo's camera convention holds: the camera looks along -z of its
frame with +y up, `fovy` is the vertical field of view in degrees, pixels are square, and
pixel (0, 0) is the top-left one, as in `mujoco.Renderer` images.

- depth is z-depth: the distance along the optical axis, as a depth camera or
  `mujoco.Renderer`'s depth rendering reports it, not the length of the ray;
- segmentation is the id of the geom hit, -1 for none;
- nothing beyond `max_depth` is seen: there the depth reads `max_depth` and the
  segmentation -1, as for a ray that hits nothing.

Which geoms a ray sees follows `mj_ray`: geoms whose rgba (or material) alpha is 0 are
invisible, `geomgroup` keeps only the enabled groups, `flg_static=False` hides geoms welded
to the world, and `bodyexclude` hides the geoms of the named bodies (the camera's own tool).

`mjx.ray` (mujoco-mjx 3.17.0) has no cylinder; this module intersects cylinders itself, as
mj_ray's ray_cylinder does. Height fields and SDF geoms stay invisible, with a warning at
construction.
"""

import math
import numbers
import warnings
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco import mjx

_UNSUPPORTED_TYPES = {mujoco.mjtGeom.mjGEOM_HFIELD: "hfield", mujoco.mjtGeom.mjGEOM_SDF: "sdf"}


@struct.dataclass
class RayCamera:
  """One MJCF camera at a fixed resolution, its pixel rays built once.

  `ray_dirs` holds the direction of each pixel's ray in the camera frame, scaled so that
  its z component is -1: the ray parameter of a hit is then its z-depth.
  """
  ray_dirs: jax.Array                                          # [H * W, 3]
  cam_id: int = struct.field(pytree_node=False)
  width: int = struct.field(pytree_node=False)                 # W, pixels
  height: int = struct.field(pytree_node=False)                # H, pixels
  max_depth: float = struct.field(pytree_node=False)           # far clip, m
  geomgroup: tuple[bool, ...] = struct.field(pytree_node=False)  # () or mjNGROUP flags
  flg_static: bool = struct.field(pytree_node=False)
  bodyexclude: tuple[int, ...] = struct.field(pytree_node=False)
  cylinder_ids: tuple[int, ...] = struct.field(pytree_node=False)  # cylinders it may see


@struct.dataclass
class CameraImage:
  depth: jax.Array         # [..., H, W] z-depth, m; max_depth where nothing is seen
  segmentation: jax.Array  # [..., H, W] int32 geom id; -1 where nothing is seen


def pixel_ray_directions(fovy: float, width: int, height: int) -> np.ndarray:
  """Camera-frame directions through the pixel centres, z = -1, rows top to bottom.

  Returns [H, W, 3]; fovy is the vertical field of view in degrees.
  """
  focal = 0.5 * height / math.tan(math.radians(fovy) / 2)  # pixels
  x = (np.arange(width) + 0.5 - 0.5 * width) / focal
  y = (0.5 * height - (np.arange(height) + 0.5)) / focal
  xx, yy = np.meshgrid(x, y)
  return np.stack([xx, yy, -np.ones_like(xx)], axis=-1)


def make_camera(model: mujoco.MjModel, camera: str | int, width: int, height: int, *,
                max_depth: float = 10.0, geomgroup: Sequence[bool] | None = None,
                flg_static: bool = True,
                bodyexclude: str | int | Sequence[str | int] = ()) -> RayCamera:
  """A ray-cast camera of `model`'s camera `camera` (name or id) with W x H pixels.

  geomgroup: None for every group, else mjNGROUP (6) flags as in mj_ray.
  bodyexclude: body names or ids whose geoms the camera does not see.
  """
  cam_id = _camera_id(model, camera)
  for name, value in (("width", width), ("height", height)):
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value <= 0:
      raise ValueError(f"camera {camera!r}: {name} must be a positive integer number of "
                       f"pixels, got {value!r}")
  if isinstance(max_depth, bool) or not isinstance(max_depth, numbers.Real) \
      or not math.isfinite(max_depth) or max_depth <= 0:
    raise ValueError(f"camera {camera!r}: max_depth must be a finite distance > 0 m, "
                     f"got {max_depth!r}")
  if model.cam_projection[cam_id] != mujoco.mjtProjection.mjPROJ_PERSPECTIVE:
    raise ValueError(f"camera {camera!r} is orthographic; only perspective cameras are "
                     "supported")
  if np.any(model.cam_sensorsize[cam_id] > 0):
    raise ValueError(f"camera {camera!r} sets sensorsize (focal/principal intrinsics); only "
                     "cameras defined by fovy are supported")
  groups = () if geomgroup is None else tuple(bool(g) for g in geomgroup)
  if geomgroup is not None and len(groups) != mujoco.mjNGROUP:
    raise ValueError(f"camera {camera!r}: geomgroup must have {mujoco.mjNGROUP} flags "
                     f"(one per geom group), got {len(groups)}")
  excluded = tuple(_body_id(model, b) for b in
                   ((bodyexclude,) if isinstance(bodyexclude, (str, int, np.integer))
                    else bodyexclude))

  seen = np.ones(model.ngeom, bool)
  if groups:
    in_range = (model.geom_group >= 0) & (model.geom_group < mujoco.mjNGROUP)
    seen &= in_range & np.array(groups)[np.clip(model.geom_group, 0, mujoco.mjNGROUP - 1)]
  if not flg_static:
    seen &= model.body_weldid[model.geom_bodyid] != 0
  seen &= ~np.isin(model.geom_bodyid, excluded)
  for geom_type, type_name in _UNSUPPORTED_TYPES.items():
    ids = np.flatnonzero(seen & (model.geom_type == geom_type))
    if ids.size:
      names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, i) or f"#{i}" for i in ids]
      warnings.warn(f"camera {camera!r}: {type_name} geoms {names} are invisible to "
                    "mjx.ray and will not appear in its images", stacklevel=2)
  cylinders = np.flatnonzero(seen & (model.geom_type == mujoco.mjtGeom.mjGEOM_CYLINDER))

  dirs = pixel_ray_directions(float(model.cam_fovy[cam_id]), int(width), int(height))
  return RayCamera(ray_dirs=jnp.asarray(dirs.reshape(-1, 3), jnp.float32), cam_id=cam_id,
                   width=int(width), height=int(height), max_depth=float(max_depth),
                   geomgroup=groups, flg_static=bool(flg_static), bodyexclude=excluded,
                   cylinder_ids=tuple(int(i) for i in cylinders))


def render(cam: RayCamera, m: mjx.Model, d: mjx.Data) -> CameraImage:
  """Depth [H, W] and segmentation [H, W] of one scene, posed by `d` (after mjx.forward
  or mjx.step, which fill cam_xpos, cam_xmat and the geom poses).

  `m` is mjx.put_model of the MjModel the camera was made from; its traced fields (geom
  sizes, rgba) may be randomised. Each ray tests every geom and every mesh triangle, so a
  call costs H * W * (ngeom + mesh faces) intersections.
  """
  m = _with_material_row(m)
  origin = d.cam_xpos[cam.cam_id]
  dirs = cam.ray_dirs @ d.cam_xmat[cam.cam_id].T                    # [H * W, 3] world

  def cast(vec):
    dist, geom = mjx.ray(m, d, origin, vec, cam.geomgroup, cam.flg_static, cam.bodyexclude)
    dist = jnp.where(dist < 0, jnp.inf, dist)
    if cam.cylinder_ids:
      cyl_dist, cyl_geom = _ray_cylinders(m, d, jnp.array(cam.cylinder_ids), origin, vec)
      geom = jnp.where(cyl_dist < dist, cyl_geom, geom)
      dist = jnp.minimum(cyl_dist, dist)
    return dist, geom

  dist, geom = jax.vmap(cast)(dirs)
  seen = dist <= cam.max_depth
  shape = (cam.height, cam.width)
  return CameraImage(depth=jnp.where(seen, dist, cam.max_depth).reshape(shape),
                     segmentation=jnp.where(seen, geom, -1).astype(jnp.int32).reshape(shape))


def render_batch(cam: RayCamera, m: mjx.Model, d: mjx.Data) -> CameraImage:
  """`render` over a batch of scenes: `d` batched [B] on every leaf; images [B, H, W]."""
  return jax.vmap(render, in_axes=(None, None, 0))(cam, m, d)


def normalized_depth(depth: jax.Array, max_depth: float) -> jax.Array:
  """Depth [..., H, W] scaled to [0, 1] (0 at the camera, 1 at max_depth and beyond)."""
  return jnp.clip(depth / max_depth, 0.0, 1.0)


def depth_to_uint8(depth: jax.Array, max_depth: float) -> jax.Array:
  """Depth [..., H, W] as uint8 for policies and video: 0 at the camera, 255 at max_depth."""
  return jnp.round(255.0 * normalized_depth(depth, max_depth)).astype(jnp.uint8)


def _camera_id(model: mujoco.MjModel, camera: str | int) -> int:
  names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_CAMERA, i) for i in range(model.ncam)]
  if isinstance(camera, str):
    if camera not in names:
      raise ValueError(f"unknown camera {camera!r}; the model's cameras are "
                       f"{[n for n in names if n]} ({model.ncam} in all, unnamed ones by id)")
    return names.index(camera)
  if isinstance(camera, bool) or not isinstance(camera, (int, np.integer)):
    raise TypeError(f"camera must be a name or an id, got {camera!r}")
  if not 0 <= camera < model.ncam:
    raise ValueError(f"camera id {camera} out of range: the model has {model.ncam} cameras "
                     f"{names}")
  return int(camera)


def _body_id(model: mujoco.MjModel, body: str | int) -> int:
  if isinstance(body, str):
    body_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body)
    if body_id < 0:
      names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, i) for i in range(model.nbody)]
      raise ValueError(f"bodyexclude: unknown body {body!r}; the model's bodies are {names}")
    return body_id
  if isinstance(body, bool) or not isinstance(body, (int, np.integer)) \
      or not 0 <= body < model.nbody:
    raise ValueError(f"bodyexclude: body id must be in [0, {model.nbody}), got {body!r}")
  return int(body)


def _with_material_row(m: mjx.Model) -> mjx.Model:
  # mjx.ray (3.17.0) gathers mat_rgba[geom_matid] for every geom and fails on a model with
  # no materials. Every geom_matid is then -1, which mjx.ray masks out, so a dummy row is
  # never read for its value.
  if m.mat_rgba.shape[0]:
    return m
  return m.replace(mat_rgba=jnp.ones((1, 4), m.geom_rgba.dtype))


def _ray_cylinders(m: mjx.Model, d: mjx.Data, ids: jax.Array, pnt: jax.Array,
                   vec: jax.Array) -> tuple[jax.Array, jax.Array]:
  """Nearest hit (inf if none) and its geom id among the cylinders `ids` [C]: mj_ray's
  ray_cylinder (engine_ray.c), which mjx.ray lacks."""
  xmat, size = d.geom_xmat[ids], m.geom_size[ids]
  lpnt = jnp.einsum("cji,cj->ci", xmat, pnt - d.geom_xpos[ids])      # [C, 3] geom frames
  lvec = jnp.einsum("cji,j->ci", xmat, vec)
  radius, half = size[:, 0], size[:, 1]

  def first_hit(x, valid):
    return jnp.where(valid & (x >= 0), x, jnp.inf)

  hits = []
  for side in (-1.0, 1.0):
    safe_z = jnp.where(jnp.abs(lvec[:, 2]) > mujoco.mjMINVAL, lvec[:, 2], 1.0)
    x = (side * half - lpnt[:, 2]) / safe_z
    p = lpnt[:, :2] + x[:, None] * lvec[:, :2]
    hits.append(first_hit(x, (jnp.abs(lvec[:, 2]) > mujoco.mjMINVAL)
                          & (jnp.sum(p * p, -1) <= radius * radius)))
  a = jnp.sum(lvec[:, :2] ** 2, -1)
  b = jnp.sum(lvec[:, :2] * lpnt[:, :2], -1)
  c = jnp.sum(lpnt[:, :2] ** 2, -1) - radius * radius
  det = b * b - a * c
  root = jnp.sqrt(jnp.maximum(det, 0.0))
  safe_a = jnp.where(a > mujoco.mjMINVAL, a, 1.0)
  near, far = (-b - root) / safe_a, (-b + root) / safe_a
  x = jnp.where(near >= 0, near, far)
  hits.append(first_hit(x, (a > mujoco.mjMINVAL) & (det >= mujoco.mjMINVAL)
                        & (jnp.abs(lpnt[:, 2] + x * lvec[:, 2]) <= half)))
  dist = jnp.min(jnp.stack(hits), axis=0)

  matid = m.geom_matid[ids]
  alpha = jnp.where(matid >= 0, m.mat_rgba[jnp.maximum(matid, 0), 3], m.geom_rgba[ids, 3])
  dist = jnp.where(alpha != 0, dist, jnp.inf)
  best = jnp.argmin(dist)
  return dist[best], ids[best]
