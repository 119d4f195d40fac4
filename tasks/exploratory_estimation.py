"""Seed 002's insertion-error estimators trained offline (Section IV.C-D) and used online
(IV.E): which runs each of its studies needs, the 85/15 split, the jitted Adam update, the
validation MSE, and the predictor that averages several checkpoints' outputs.

A run is one (model, motion, kernel): a model of models/error_estimators.py trained on one
motion's clips x [N, T, H, W, C] in [-1, 1] against the (dY, dZ) offsets [N, 2] in mm
(mjx_tactile.datasets.exploration.Samples), with the Conv3D models' kernel (d, h, w).

Shapes: N samples, B batch, T time, H taxel rows, W taxel columns, C channels, K checkpoints.
"""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct
from ml_collections import config_dict

from core import dotted
from mjx_tactile.experts import exploratory as exploratory_motion
from models import error_estimators

STUDIES = ("table1", "table2", "fig6")
MOTIONS = exploratory_motion.MOTIONS   # ("press_tilt", "press"): Table I's two motions
PROPOSAL = "conv3d_ts"
TABLE_I_MODELS = ("cnn_lstm", "cnn_lstm_ae", "conv3d_ts")
TABLE_II_MODELS = ("conv3d", "conv3d_temporal", "conv3d_spatial", "conv3d_ts")
CONV3D_MODELS = tuple(error_estimators.CONV3D_ENCODERS)


@dataclasses.dataclass(frozen=True)
class RunSpec:
  """One training run: `model` on `motion`'s clips; `kernel` (d, h, w) for a Conv3D model,
  None for the CNN-LSTMs."""
  model: str
  motion: str
  kernel: tuple[int, int, int] | None = None

  @property
  def name(self) -> str:
    """The run directory's name: conv3d_ts-press_tilt-k150x4x6, cnn_lstm-press."""
    kernel = "" if self.kernel is None else "-k" + "x".join(map(str, self.kernel))
    return f"{self.model}-{self.motion}{kernel}"


def split_names(text: str) -> list[str]:
  """'a, b,,c' -> ['a', 'b', 'c']."""
  return [s.strip() for s in text.split(",") if s.strip()]


def _check_among(kind: str, kinds: str, names: list[str], valid: tuple[str, ...]) -> None:
  for name in names:
    if name not in valid:
      raise ValueError(f"unknown {kind} {name!r}; valid {kinds}: {', '.join(valid)}")


def check_overrides(overrides: config_dict.ConfigDict) -> None:
  """Refuse a model_overrides key that is a field of no model, listing every model's."""
  fields = {m: dotted.flatten(error_estimators.default_config(m)) for m in
            error_estimators.MODELS}
  for key in dotted.flatten(overrides):
    if not any(key in f for f in fields.values()):
      known = sorted(set().union(*fields.values()))
      raise ValueError(f"model_overrides.{key} is a field of no model; the models' fields: "
                       f"{', '.join(known)}")


def model_config(name: str, overrides: config_dict.ConfigDict,
                 kernel: tuple[int, int, int] | None = None) -> config_dict.ConfigDict:
  """Model `name`'s default_config with each key of `overrides` it has, and `kernel`
  (a Conv3D model's) where given."""
  config = error_estimators.default_config(name)
  own = dotted.flatten(config)
  for key, value in dotted.flatten(overrides).items():
    if key in own:
      try:
        config.update_from_flattened_dict({key: value})
      except TypeError as e:   # ConfigDict keeps each field's type
        raise ValueError(f"model_overrides.{key} = {value!r} does not fit {name}'s "
                         f"{key} = {own[key]!r}: {e}") from None
  if kernel is not None:
    config.kernel = tuple(kernel)
  return config


def default_kernel(overrides: config_dict.ConfigDict) -> tuple[int, int, int]:
  """The (d, h, w) of the Conv3D runs outside the Fig. 6 sweep."""
  return tuple(int(k) for k in model_config(PROPOSAL, overrides).kernel)


def plan_runs(config: config_dict.ConfigDict) -> list[RunSpec]:
  """The runs of `config` (configs/exploratory.py says which), each once, in order;
  refuses an unknown study, model or motion, naming the valid ones."""
  studies, models = split_names(config.studies), split_names(config.models)
  motions = split_names(config.motions)
  _check_among("study", "studies", studies, STUDIES)
  _check_among("model", "models", models + [config.model], error_estimators.MODELS)
  _check_among("motion", "motions", motions + [config.motion], MOTIONS)
  check_overrides(config.model_overrides)
  kernel = default_kernel(config.model_overrides)
  spec = lambda model, motion, k=kernel: RunSpec(model, motion,
                                                 k if model in CONV3D_MODELS else None)
  runs = []
  if "table1" in studies:
    runs += [spec(m, motion) for motion in motions for m in TABLE_I_MODELS]
  if "table2" in studies:
    runs += [spec(m, config.motion) for m in TABLE_II_MODELS]
  if "fig6" in studies:
    d, h, w = kernel
    for field in ("heights", "widths", "depths"):
      values = tuple(config.fig6[field])
      if not values or not all(isinstance(v, int) and v >= 1 for v in values):
        raise ValueError(f"fig6.{field} must be positive integers, got {values!r}")
    runs += [spec(PROPOSAL, config.motion, (d, hi, wi))
             for hi in config.fig6.heights for wi in config.fig6.widths]
    runs += [spec(PROPOSAL, config.motion, (di, h, w)) for di in config.fig6.depths]
  if models:
    runs += [spec(m, motion) for m in models for motion in motions or [config.motion]]
  elif not studies:
    runs.append(spec(config.model, config.motion))
  return list(dict.fromkeys(runs))


def _divisors(n: int) -> str:
  return ", ".join(str(k) for k in range(1, n + 1) if n % k == 0)


def check_input(spec: RunSpec, config: config_dict.ConfigDict,
                input_shape: tuple[int, int, int, int]) -> None:
  """Refuse a model config that does not fit clips of `input_shape` (T, H, W, C): a Conv3D
  kernel must tile them exactly (non-overlapping patches that leave nothing out, seed 002
  III.C), and the model's own checks."""
  if spec.kernel is not None:
    for axis, k, n, field in zip("dhw", spec.kernel, input_shape,
                                 ("time steps T", "taxel rows H", "taxel columns W")):
      if n % k:
        raise ValueError(
            f"{spec.name}: kernel {axis} = {k} does not divide the {spec.motion} clips' "
            f"{field} = {n} (input {tuple(input_shape)}); choose {axis} among {_divisors(n)} "
            f"(--config.model_overrides.kernel, --config.fig6.*)")
  error_estimators.validate(spec.model, config, tuple(input_shape))


def check_samples(samples, motion: str, path: str) -> None:
  """Refuse a motion's Samples (x [N, T, H, W, C], label [N, 2], shape [N]) that its runs
  cannot train on, naming what is wrong."""
  x, label, shape = np.shape(samples.x), np.shape(samples.label), np.shape(samples.shape)
  if samples.motion != motion:
    raise ValueError(f"{path} holds {samples.motion!r} clips, not {motion!r}: each motion "
                     "has its own subdirectory of data_dir")
  if len(x) != 5:
    raise ValueError(f"{path}: clips must be [N, T, H, W, C], got shape {x}")
  if label != (x[0], 2) or shape != (x[0],):
    raise ValueError(f"{path}: {x[0]} clips need labels [{x[0]}, 2] and shapes [{x[0]}], got "
                     f"{list(label)} and {list(shape)}")
  if x[0] < 2:
    raise ValueError(f"{path}: {x[0]} clips; training and validation need at least 2")


def split(shape: np.ndarray, fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
  """(train, validation) sample indices, sorted: round(fraction * N) validation samples
  (seed 002: 85/15), drawn by `seed` within each object shape [N] so that every shape is
  held out in proportion (largest remainders give the rounding's extra ones)."""
  shape = np.asarray(shape)
  n = len(shape)
  n_val = int(round(fraction * n))
  if not 0.0 < fraction < 1.0 or not 0 < n_val < n:
    raise ValueError(f"validation_fraction {fraction} of {n} samples leaves "
                     f"{n_val} for validation and {n - n_val} for training; each needs one")
  rng = np.random.default_rng(seed)
  groups = [np.flatnonzero(shape == s) for s in sorted(set(shape.tolist()))]
  quota = np.array([fraction * len(g) for g in groups])
  take = np.floor(quota).astype(int)
  extra = np.argsort(-(quota - take), kind="stable")[:n_val - take.sum()]
  take[extra] += 1
  val = np.concatenate([rng.permutation(g)[:k] for g, k in zip(groups, take)])
  train = np.setdiff1d(np.arange(n), val)
  return train, np.sort(val)


def batch_source(x: np.ndarray, label: np.ndarray):
  """`batch_of(indices [B]) -> (x [B, T, H, W, C], label [B, 2])` of x [N, T, H, W, C] and
  label [N, 2], copied to the device once and gathered there (at the seed's sizes a batch
  is 220 MB: copying each from the host would cost more than its step)."""
  x, label = jnp.asarray(x), jnp.asarray(label)
  return lambda indices: (x[indices], label[indices])


@struct.dataclass
class TrainState:
  step: jax.Array
  params: dict
  opt_state: optax.OptState


def init_state(model, tx, x_sample: np.ndarray, seed: int) -> TrainState:
  """Step 0: params drawn by `seed` for clips like x_sample [B, T, H, W, C]."""
  params = model.init(jax.random.PRNGKey(seed), jnp.asarray(x_sample))
  return TrainState(jnp.zeros((), jnp.int32), params, tx.init(params))


def make_train_step(model, tx, seed: int):
  """The jitted `train_step(state, (x, label)) -> (state, total loss [])`: the estimator's
  MSE plus its aux loss (CNN-LSTM-AE's reconstruction), dropout keyed by (seed, step) so
  that a resumed run draws the same masks."""
  base = jax.random.PRNGKey(seed)

  @jax.jit
  def train_step(state: TrainState, batch: tuple[jax.Array, jax.Array]):
    x, label = batch

    def loss_fn(params):
      prediction, aux = model.apply(params, x, deterministic=False,
                                    rngs={"dropout": jax.random.fold_in(base, state.step)})
      return error_estimators.loss(prediction, aux, label)[0]

    loss, grads = jax.value_and_grad(loss_fn)(state.params)
    updates, opt_state = tx.update(grads, state.opt_state, state.params)
    return TrainState(state.step + 1, optax.apply_updates(state.params, updates),
                      opt_state), loss

  return train_step


def _in_batches(x: np.ndarray, batch_size: int) -> jax.Array:
  """x [N, ...] as [ceil(N / B), B, ...], the last batch padded with the first samples."""
  n = len(x)
  index = np.arange(math.ceil(n / batch_size) * batch_size) % n
  return jnp.asarray(x[index]).reshape(-1, batch_size, *x.shape[1:])


def make_validator(model, x: np.ndarray, label: np.ndarray, batch_size: int):
  """`validate(params) -> float`: the MSE in mm^2 over every sample of x [N, T, H, W, C]
  against label [N, 2], dropout off (deterministic), in one compiled program of batches
  of `batch_size`."""
  n = len(x)
  batches, label = _in_batches(x, min(batch_size, n)), jnp.asarray(label)

  @jax.jit
  def mse(params, batches, label):
    prediction = jax.lax.map(lambda xb: model.apply(params, xb)[0], batches)
    return error_estimators.loss(prediction.reshape(-1, 2)[:n], jnp.zeros(()), label)[1]

  return lambda params: float(mse(params, batches, label))


def mean_offset_mse(train_label: np.ndarray, val_label: np.ndarray) -> float:
  """The validation MSE (mm^2) of always predicting the training labels' mean [2]: what an
  estimator that learnt nothing from the clips scores."""
  return float(np.mean((val_label - train_label.mean(0)) ** 2))


def make_predictor(params_list: list, name: str, config: config_dict.ConfigDict):
  """`predict(x [B, T, H, W, C]) -> [B, 2]`, the (dY, dZ) error in mm that model `name`
  (of `config`) estimates, averaged over the K checkpoints' params of `params_list` (seed
  002 IV.E: "combine multiple checkpoints ... by averaging the output"). Jitted; one
  compile per batch shape."""
  if not params_list:
    raise ValueError("make_predictor needs at least one checkpoint's params")
  model = error_estimators.build(name, config)
  stacked = jax.tree.map(lambda *p: jnp.stack([jnp.asarray(a) for a in p]), *params_list)

  @jax.jit
  def average(stacked, x):
    predictions = jax.vmap(lambda p: model.apply(p, x)[0])(stacked)     # [K, B, 2]
    return predictions.mean(0)

  return lambda x: average(stacked, jnp.asarray(x, jnp.float32))
