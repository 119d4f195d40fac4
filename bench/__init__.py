"""Benchmarks: `python -m bench.<name>`, one script per figure in BENCHMARKS.md."""

from core.mjx_import import import_mjx_quietly

import_mjx_quietly()   # every `python -m bench.<job>` starts here, before mujoco.mjx
