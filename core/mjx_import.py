"""`mujoco.mjx` imported without the lines it prints when MJX-Warp is absent.

mujoco-mjx 3.17 probes for warp on import and prints "Failed to import warp: ..." and
"Failed to import mujoco_warp: ..." to stdout. This stack runs MJX-JAX only (warp-lang
cannot be carried to the lent GPUs), so those lines are noise in every CLI. The packages
whose modules are entry points (mjx_tactile, tasks, train, bench) call
`import_mjx_quietly` first. Any other line the import prints is passed on.

Importing mujoco also fixes its GL backend, so MUJOCO_GL is chosen first (core.headless_gl:
EGL where libEGL loads, else rendering off, unless the user set it).
"""

import contextlib
import importlib
import io
import sys

from core import headless_gl

WARP_PROBE = ("Failed to import warp:", "Failed to import mujoco_warp:")


def import_quietly(module: str, dropped: tuple[str, ...]) -> None:
  """Imports `module` unless it is loaded, dropping the stdout lines that start with one
  of `dropped` and printing the others."""
  if module in sys.modules:
    return
  captured = io.StringIO()
  with contextlib.redirect_stdout(captured):
    importlib.import_module(module)
  kept = [line for line in captured.getvalue().splitlines() if not line.startswith(dropped)]
  if kept:
    print("\n".join(kept))


def import_mjx_quietly() -> None:
  headless_gl.choose_mujoco_gl()
  import_quietly("mujoco.mjx", WARP_PROBE)
