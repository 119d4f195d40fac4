"""Jobs: `python -m train.<job>`, each thin: config -> library calls -> run directory."""

from core.mjx_import import import_mjx_quietly

import_mjx_quietly()   # every `python -m train.<job>` starts here, before mujoco.mjx
