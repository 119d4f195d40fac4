"""mjx-tactile: batched MuJoCo-MJX insertion scenes with MuJoCo-compatible tactile sensing."""

from core.mjx_import import import_mjx_quietly

import_mjx_quietly()   # before any module below imports mujoco.mjx

from mjx_tactile.envs import get_default_config, make, registered  # noqa: E402
from mjx_tactile.rollout import rollout  # noqa: E402
from mjx_tactile.tactile import TactileSensors, TaxelReading  # noqa: E402

__all__ = ["make", "get_default_config", "registered", "rollout", "TactileSensors",
           "TaxelReading"]
