"""VTTB, its ablations and baselines by name (seed 004, Fig. 5), behind one interface:
`make_policy_model(name, config)` -> (init, apply), `policy_loss` and `policy_action`.
Every model reads the batch of models/vttb.py and returns one mixture per step.

Names: "vttb" (modalities as config.modalities says, "depth+tactile" by default),
"no_tactile" and "no_depth" (VTTB with modalities "depth" or "tactile", whatever the
config says: the name tells what ran), "bc", "bc_rnn", "bc_vit", "bc_vtt"
(models/vttb_baselines.py, both modalities).

Shapes: B batch, T history, K modes, A action dim.
"""

from typing import Any, Callable, Mapping, NamedTuple

import jax
import jax.numpy as jnp
import optax
from flax import linen as nn
from ml_collections import config_dict

from models import gmm, vttb, vttb_baselines


def _vttb(modalities: str | None) -> Callable[[config_dict.ConfigDict], nn.Module]:
  def build(config):
    chosen = vttb.MODALITIES[modalities or config.modalities]
    return vttb.VTTB(vttb.model_sizes(config), chosen)
  return build


def _baseline(cls) -> Callable[[config_dict.ConfigDict], nn.Module]:
  return lambda config: cls(vttb.model_sizes(config))


MODELS: dict[str, Callable[[config_dict.ConfigDict], nn.Module]] = {
    "vttb": _vttb(None),
    "no_tactile": _vttb("depth"),
    "no_depth": _vttb("tactile"),
    "bc": _baseline(vttb_baselines.BC),
    "bc_rnn": _baseline(vttb_baselines.BCRNN),
    "bc_vit": _baseline(vttb_baselines.BCViT),
    "bc_vtt": _baseline(vttb_baselines.BCVTT),
}


class PolicyModel(NamedTuple):
  """init(key, batch) -> params (float32); apply(params, batch, key, deterministic) ->
  GMM with [B, T, ...] params (key: dropout's, unused where deterministic)."""
  init: Callable[[jax.Array, Mapping[str, Any]], Any]
  apply: Callable[..., gmm.GMM]


def make_module(name: str, config: config_dict.ConfigDict) -> nn.Module:
  """The Flax module of model `name`; ValueError for an unknown name or a bad config."""
  if name not in MODELS:
    raise ValueError(f"unknown model {name!r}; valid models: {', '.join(MODELS)}")
  vttb.validate_config(config)
  return MODELS[name](config)


def image_keys(module: nn.Module) -> tuple[str, ...]:
  """The image keys of the batch that `module` reads."""
  return module.modalities if isinstance(module, vttb.VTTB) else vttb_baselines.BOTH


def make_policy_model(name: str, config: config_dict.ConfigDict) -> PolicyModel:
  """(init, apply) of model `name` (see PolicyModel)."""
  module = make_module(name, config)

  # jitted: initialising op by op compiles every op of the model separately
  @jax.jit
  def init_jit(key, batch):
    k_params, k_dropout = jax.random.split(key)
    return module.init({"params": k_params, "dropout": k_dropout}, batch)["params"]

  def init(key, batch):
    vttb.check_batch(config, batch, image_keys(module))
    return init_jit(key, batch)

  def apply(params, batch, key=None, deterministic=True):
    rngs = None if deterministic else {"dropout": key}
    mixture, _ = module.apply({"params": params}, batch, deterministic, rngs=rngs)
    return mixture

  return PolicyModel(init, apply)


def _bce(logits: jax.Array, labels: jax.Array, step_is_pad: jax.Array | None) -> jax.Array:
  return gmm.step_mean(optax.sigmoid_binary_cross_entropy(logits, labels), step_is_pad)


def policy_loss(params, batch: Mapping[str, Any], key: jax.Array, name: str,
                config: config_dict.ConfigDict, deterministic: bool = False
                ) -> tuple[jax.Array, dict[str, jax.Array]]:
  """Loss [] and scalar metrics of one batch (dropout on unless deterministic):
  loss = gmm.sequence_nll over the valid steps, plus BC-VTT's weighted contact and
  alignment cross-entropies. metrics: "loss", "nll", "action_mse" (tanh of each step's
  mode against the action, valid steps), and BC-VTT's "contact_bce", "alignment_bce".

  batch: the layout of models/vttb.py with "actions" [B, T, A]; BC-VTT also reads
  "contact" [B, T] (1 = in contact) where present."""
  module = make_module(name, config)
  pad = batch.get("step_is_pad")
  k_dropout, k_negative = jax.random.split(key)
  run = lambda inputs, k: module.apply({"params": params}, inputs, deterministic,
                                       rngs=None if deterministic else {"dropout": k})
  mixture, aux = run(batch, k_dropout)
  nll = gmm.sequence_nll(mixture, batch["actions"], pad)
  mode = jax.vmap(jax.vmap(lambda *p: gmm.gmm_mode(*p, squash=True)))(*mixture)
  mse = gmm.step_mean(jnp.mean((mode - batch["actions"]) ** 2, axis=-1), pad)
  metrics = {"nll": nll, "action_mse": mse}
  loss = nll
  if "contact_logit" in aux and "contact" in batch:
    metrics["contact_bce"] = _bce(aux["contact_logit"],
                                  batch["contact"].astype(jnp.float32), pad)
    loss = loss + config.vtt.contact_weight * metrics["contact_bce"]
  if "alignment_logit" in aux and config.vtt.alignment_weight > 0.0:
    # seed 004 IV-D: VTT's alignment embedding "to align temporally latent states"
    t = batch["proprio"].shape[1]
    shifted = {**batch, "tactile": jnp.roll(batch["tactile"], t // 2, axis=1)}
    _, negative = run(shifted, k_negative)
    logits = jnp.concatenate([aux["alignment_logit"], negative["alignment_logit"]])
    labels = jnp.concatenate([jnp.ones_like(aux["alignment_logit"]),
                              jnp.zeros_like(negative["alignment_logit"])])
    both_pad = None if pad is None else jnp.concatenate([pad, pad])
    metrics["alignment_bce"] = _bce(logits, labels, both_pad)
    loss = loss + config.vtt.alignment_weight * metrics["alignment_bce"]
  metrics["loss"] = loss
  return loss, metrics


def policy_action(params, batch: Mapping[str, Any], key: jax.Array, name: str,
                  config: config_dict.ConfigDict, sample: bool = False) -> jax.Array:
  """[B, A] in [-1, 1]: the action of the history's last step, tanh of its most likely
  mode's mean (robomimic's deterministic rollout) or, with sample, of a mixture draw.
  The live policy keeps the last T frames, the ones before the episode padded."""
  mixture, _ = make_module(name, config).apply({"params": params}, batch, True)
  last = jax.tree.map(lambda p: p[:, -1], mixture)
  if sample:
    keys = jax.random.split(key, last.logits.shape[0])
    return jax.vmap(lambda k, *p: gmm.gmm_sample(k, *p, squash=True))(keys, *last)
  return jax.vmap(lambda *p: gmm.gmm_mode(*p, squash=True))(*last)
