"""Animated GIFs of recorded episodes, rendered with mujoco.Renderer (the reports' videos)."""

import os
from collections.abc import Callable, Sequence

import numpy as np

from core import headless_gl


def disabled() -> str | None:
  """Why this process cannot render (MUJOCO_GL chosen here if unset), or None."""
  headless_gl.choose_mujoco_gl()
  if headless_gl.rendering_disabled():
    return (f"no video: rendering is disabled here (MUJOCO_GL={os.environ['MUJOCO_GL']}; set "
            "MUJOCO_GL=egl where libEGL is installed)")
  return None


def render_gif(model, episodes_qpos: Sequence[np.ndarray], path: str, size: tuple[int, int],
               view: tuple[Sequence[float], float, float, float], every: int,
               frame_seconds: float,
               before_episode: Callable | None = None) -> str | None:
  """Renders every `every`-th state of each episode's qpos [T, nq] from a free camera
  `view` = (lookat, distance, azimuth, elevation) at `size` = (height, width) into the
  GIF at `path`; `before_episode(data, e)` sets what qpos does not (mocap poses). Returns
  None, or why there is no video here."""
  if disabled():
    return disabled()
  try:
    import mujoco
    from PIL import Image
    renderer = mujoco.Renderer(model, *size)
  except Exception as e:  # noqa: BLE001 -- any GL failure means "no video here"
    return f"no video: rendering is unavailable here ({type(e).__name__}: {e})"
  data = mujoco.MjData(model)
  camera = mujoco.MjvCamera()
  lookat, camera.distance, camera.azimuth, camera.elevation = view
  camera.lookat[:] = lookat
  frames = []
  for e, qpos in enumerate(episodes_qpos):
    if before_episode is not None:
      before_episode(data, e)
    for q in qpos[::every]:
      data.qpos[:] = q
      mujoco.mj_forward(model, data)
      renderer.update_scene(data, camera)
      frames.append(Image.fromarray(renderer.render()))
  renderer.close()
  frames[0].save(path, save_all=True, append_images=frames[1:],
                 duration=int(1000 * frame_seconds * every), loop=0)
  return None
