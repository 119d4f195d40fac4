"""TaMeSo-bot's masked trajectory encoder as the tactile input of a retrieval prior.

A `WindowEncoder` (trained params, with the normaliser they were trained with) embeds
H-step windows (stream -> [B, H, ...], raw units): the window ending at each memory step
and, inside the env step, the window ending now (the current action token masked, as at
query time). Shapes: B windows, H window, 9 taxels, D features.
"""

import dataclasses

import jax
from flax import struct

from models import masked_trajectory_encoder as mte

STREAMS = tuple(f.name for f in dataclasses.fields(mte.TrajectoryWindow))


@struct.dataclass
class WindowEncoder:
  params: dict
  mean: dict                 # stream -> [...] normaliser mean
  std: dict
  model: mte.MaskedTrajectoryEncoder = struct.field(pytree_node=False)
  pad: int = struct.field(pytree_node=False, default=0)
  window: int = struct.field(pytree_node=False, default=15)

  def encode(self, windows: dict) -> jax.Array:
    """[B, D] representations of windows (stream -> [B, H, ...], raw units)."""
    norm = {k: (windows[k] - self.mean[k]) / self.std[k] for k in STREAMS}
    batch = mte.TrajectoryWindow(taxels=norm["taxels"], action=norm["action"], ft=norm["ft"],
                                 arm=norm["arm"], gripper=norm["gripper"])
    return mte.represent(self.model, self.params, batch)
