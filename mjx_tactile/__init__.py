"""mjx-tactile: batched MuJoCo-MJX insertion scenes with MuJoCo-compatible tactile sensing."""

from mjx_tactile.envs import get_default_config, make, registered
from mjx_tactile.rollout import rollout
from mjx_tactile.tactile import TactileSensors, TaxelReading

__all__ = ["make", "get_default_config", "registered", "rollout", "TactileSensors",
           "TaxelReading"]
