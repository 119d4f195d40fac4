"""A frozen nearest-neighbour memory (keys per input, actions) that acts inside a jitted
env step: MimicTouch's VINN (k = 5, softmax of minus the aggregate distance) or
TaMeSo-bot's uniform choice among the top k = 3. With one input it is a plain kNN policy
over feature vectors.

Each input (hand pose relative to the believed hole, taxels, F/T, audio) is scaled so
that its largest pairwise distance in the memory is 1, and the scaled distances are
summed (MimicTouch, seed 000, appendix D).
"""

from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from models import retrieval

MODALITY_INPUTS = {"none": ("pose",), "T": ("pose", "tactile", "ft"), "A": ("pose", "audio"),
                   "T+A": ("pose", "tactile", "ft", "audio")}


def inputs_for(modality: str, encoder: bool = False) -> tuple[str, ...]:
  """The memory's inputs; with `encoder`, the masked-trajectory-encoder features of the
  window (taxels, F/T and poses) stand in for the raw taxels and F/T."""
  if modality not in MODALITY_INPUTS:
    raise ValueError(f"modality must be one of {sorted(MODALITY_INPUTS)}, got {modality!r}")
  names = MODALITY_INPUTS[modality]
  if encoder and "tactile" in names:
    names = tuple("encoder" if n == "tactile" else n for n in names if n != "ft")
  return names


@struct.dataclass
class RetrievalPrior:
  keys: tuple             # per input [M, D_j]
  scales: jax.Array       # [J]
  actions: jax.Array      # [M, 6]
  names: tuple = struct.field(pytree_node=False, default=())
  k: int = struct.field(pytree_node=False, default=5)
  mode: str = struct.field(pytree_node=False, default="vinn")

  @classmethod
  def create(cls, steps: dict, names: Sequence[str], k: int = 5, mode: str = "vinn"):
    """`steps`: flattened memory [M, ...] per input name (see `query_inputs`) + action."""
    missing = [n for n in names if n not in steps]
    if missing:
      raise ValueError(f"the demonstrations hold no {missing} (inputs {list(names)}); record "
                       "audio with `--set audio=true` when a modality needs it")
    if mode not in ("vinn", "random_of_k"):
      raise ValueError(f"prior mode must be 'vinn' or 'random_of_k', got {mode!r}")
    keys = tuple(jnp.asarray(np.reshape(steps[n], (len(steps[n]), -1)), jnp.float32) for n in names)
    for n, key in zip(names, keys):
      if not np.isfinite(np.asarray(key)).all():
        raise ValueError(f"prior memory input {n!r} holds NaN or inf")
    actions = np.asarray(steps["action"])
    if actions.ndim != 2 or actions.shape[0] != keys[0].shape[0]:
      raise ValueError(f"actions must be [M={keys[0].shape[0]}, A], got {actions.shape}")
    if not np.isfinite(actions).all():
      raise ValueError("the memory's actions hold NaN or inf")
    if not 1 <= k <= keys[0].shape[0]:
      raise ValueError(f"prior k must be in [1, {keys[0].shape[0]}] (the memory size), got {k}")
    return cls(keys=keys, scales=retrieval.input_scales(keys),
               actions=jnp.asarray(steps["action"], jnp.float32), names=tuple(names), k=k,
               mode=mode)

  @property
  def size(self) -> int:
    return int(self.actions.shape[0])

  def act(self, queries: dict, rng: jax.Array) -> tuple[jax.Array, jax.Array]:
    """One query (a dict of unbatched inputs, as `query_inputs` makes) -> action [A] and
    the nearest aggregate distance []. A query holding NaN retrieves nothing: under jit
    it gets a zero action and an infinite distance (eager calls raise)."""
    q = [jnp.reshape(queries[n], (1, -1)) for n in self.names]
    d, i = retrieval.knn_aggregate(q, self.keys, self.scales, self.k)
    found = i[0, 0] >= 0
    if self.mode == "vinn":
      action = retrieval.vinn_action(jnp.where(found, d, 0.0), jnp.maximum(i, 0), self.actions)[0]
    else:
      action = self.actions[retrieval.random_of_k(rng, jnp.maximum(i, 0))][0]
    return jnp.where(found, action, 0.0), d[0, 0]


def query_inputs(hand_rel: jax.Array, tactile: jax.Array, ft: jax.Array,
                 audio: jax.Array | None = None) -> dict:
  """The prior's inputs from one robot step: hand position minus the believed hole [3],
  taxels [pads, N, 3], tared F/T [6], audio log-mel [frames, 64] (averaged over frames)."""
  out = {"pose": hand_rel, "tactile": tactile, "ft": ft}
  if audio is not None:
    out["audio"] = jnp.mean(audio, axis=0) if audio.ndim == 2 else audio
  return out


def memory_steps(demos) -> dict:
  """`RobotRateDemos.steps()` renamed to the prior's input names."""
  steps = demos.steps()
  out = {"pose": steps["hand_rel"], "tactile": steps["tactile"], "ft": steps["ft"],
         "action": steps["action"]}
  if "audio" in steps:
    out["audio"] = steps["audio"]
  return out
