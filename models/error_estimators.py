"""Seed 002's insertion-error estimators by name: the Conv3D-TS transformer, its Table II
ablations and the Table I baselines (models/conv3d_ts.py, models/cnn_lstm.py).

Every module built here maps a tactile clip x [B, T, H, W, C] in [-1, 1] to
(prediction [B, 2], aux_loss []): the (dY, dZ) error in mm, and an auxiliary loss already
weighted (CNN-LSTM-AE's reconstruction; 0 for the others), called as
`module.apply(variables, x, deterministic)` with a "dropout" rng when deterministic=False.
"""

import jax
import jax.numpy as jnp
from flax import linen as nn
from ml_collections import config_dict

from models import cnn_lstm, conv3d_ts

MODELS = ("conv3d_ts", "conv3d", "conv3d_temporal", "conv3d_spatial", "cnn_lstm", "cnn_lstm_ae")

# Table II: which Conv3D-TS encoders each ablation keeps.
CONV3D_ENCODERS = {
    "conv3d_ts": {"temporal": True, "spatial": True},
    "conv3d": {"temporal": False, "spatial": False},
    "conv3d_temporal": {"temporal": True, "spatial": False},
    "conv3d_spatial": {"temporal": False, "spatial": True},
}


def _check_name(name: str) -> None:
  if name not in MODELS:
    raise ValueError(f"unknown error estimator {name!r}; valid models: {', '.join(MODELS)}")


def default_config(name: str) -> config_dict.ConfigDict:
  """The default config of model `name` (one of MODELS)."""
  _check_name(name)
  if name in CONV3D_ENCODERS:
    config = conv3d_ts.default_config()
    config.update(CONV3D_ENCODERS[name])
    return config
  return cnn_lstm.default_ae_config() if name == "cnn_lstm_ae" else cnn_lstm.default_config()


def validate(name: str, config: config_dict.ConfigDict,
             input_shape: tuple[int, ...] | None = None) -> None:
  """Raise ValueError naming the first bad field of model `name`'s config; with
  `input_shape` (T, H, W, C) of one clip, also the fields that depend on it."""
  _check_name(name)
  if name in CONV3D_ENCODERS:
    conv3d_ts.validate(config, input_shape)
    for field, on in CONV3D_ENCODERS[name].items():
      if config[field] != on:
        raise ValueError(f"{name} needs {field}={on}, got {field}={config[field]}; "
                         f"default_config({name!r}) sets it")
    return
  if ("reconstruction_weight" in config) != (name == "cnn_lstm_ae"):
    raise ValueError(f"{name}'s config {'lacks' if name == 'cnn_lstm_ae' else 'has'} "
                     f"reconstruction_weight; start from default_config({name!r})")
  cnn_lstm.validate(config, input_shape)


def build(name: str, config: config_dict.ConfigDict,
          input_shape: tuple[int, ...] | None = None) -> nn.Module:
  """The module of model `name`, its config validated first (against `input_shape`
  (T, H, W, C) where given; a job should give it)."""
  validate(name, config, input_shape)
  if name in CONV3D_ENCODERS:
    return conv3d_ts.from_config(config)
  return cnn_lstm.from_config(config)


def loss(prediction: jax.Array, aux: jax.Array,
         target: jax.Array) -> tuple[jax.Array, jax.Array]:
  """(total [], mse []) of prediction and target [B, 2] in mm and aux_loss []: mse is the
  mean over the batch and both axes of the squared error, in mm^2 (seed 002's validation
  loss of Tables I and II), and total = mse + aux (aux is already weighted)."""
  mse = jnp.mean((prediction - target) ** 2)
  return mse + aux, mse
