"""Choose MuJoCo's GL backend before `mujoco` is imported.

`mujoco` imports its renderer at import time, and with MUJOCO_GL=egl on a machine
without libEGL (the GPU image has none) the import itself fails. So EGL is chosen only
where libEGL loads; elsewhere rendering is disabled and the report says why.
"""

import ctypes
import ctypes.util
import os


def egl_available() -> bool:
  name = ctypes.util.find_library("EGL") or "libEGL.so.1"
  try:
    ctypes.CDLL(name)
  except OSError:
    return False
  return True


def choose_mujoco_gl() -> str:
  """Sets MUJOCO_GL, unless the user set it, to "egl" or "disable"; returns it."""
  if not os.environ.get("MUJOCO_GL"):
    os.environ["MUJOCO_GL"] = "egl" if egl_available() else "disable"
  return os.environ["MUJOCO_GL"]


def rendering_disabled() -> bool:
  return os.environ.get("MUJOCO_GL", "").strip().lower() in ("disable", "disabled", "off",
                                                             "false", "0")
