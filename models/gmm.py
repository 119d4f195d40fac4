"""Diagonal Gaussian mixtures for the GMM-MLP action head of seed 004 (Section III-B.2,
after robomimic's GMM actor, Mandlekar et al. 2021): the mixture's log-density before and
after a tanh squash, sampling, the mode, a masked sequence NLL and the `GMMHead` module.

The head parameterises std = softplus(raw) + min_std, min_std = 1e-4 (seed 004, Section
III-C.4: "a standard deviation minimum clipping of 1e-4"; robomimic's default
std_activation="softplus", min_std=1e-4). Actions live in [-1, 1] (seed 004, Section
III-C.2: zero-centred and scaled over the dataset) and are y = tanh(x) of a mixture draw x.

The functions take one mixture, no batch dimensions; vmap them over B and T.

Shapes: B batch, T time, K modes, A action dim, D features.
"""

from typing import Any, NamedTuple, Sequence

import jax
import jax.numpy as jnp
from flax import linen as nn

MIN_STD = 1e-4
# y is clipped to (-1 + eps, 1 - eps) before atanh: a demonstration action at exactly +-1
# then has a finite log-density (log(1 - y^2) >= log(eps) ~ -13.8), as robomimic's
# TanhWrappedDistribution does with the same epsilon. 1 - 1e-6 is representable in fp32.
TANH_EPS = 1e-6
_LOG_2PI = 1.8378770664093453


class GMM(NamedTuple):
  """One mixture, or a batch of them (leading dims ...)."""
  logits: jax.Array   # [..., K] unnormalised log mode weights
  means: jax.Array    # [..., K, A] pre-tanh means
  stds: jax.Array     # [..., K, A] pre-tanh standard deviations, > 0


def std_from_raw(raw: jax.Array, min_std: float = MIN_STD) -> jax.Array:
  """softplus(raw) + min_std, elementwise: the head's std, never below min_std."""
  return jax.nn.softplus(raw) + min_std


def gmm_log_prob(logits: jax.Array, means: jax.Array, stds: jax.Array,
                 x: jax.Array) -> jax.Array:
  """[] log p(x) = logsumexp_k(log_softmax(logits)_k + sum_a log N(x_a; mu_ka, s_ka^2)) of
  x [A] under logits [K], means [K, A], stds [K, A], in fp32. A mode of near-zero weight
  only adds a very negative term inside the logsumexp, so it cannot turn the sum to NaN."""
  logits, means, stds, x = (jnp.asarray(v, jnp.float32) for v in (logits, means, stds, x))
  z = (x[None] - means) / stds
  component = -0.5 * jnp.sum(z * z + 2.0 * jnp.log(stds) + _LOG_2PI, axis=-1)    # [K]
  return jax.nn.logsumexp(jax.nn.log_softmax(logits) + component)


def tanh_gmm_log_prob(logits: jax.Array, means: jax.Array, stds: jax.Array,
                      y: jax.Array, eps: float = TANH_EPS) -> jax.Array:
  """[] log-density of y = tanh(x) [A], x ~ the mixture: log p(atanh y) - sum_a log(1 -
  y_a^2), with y clipped to (-1 + eps, 1 - eps) so that |y| = 1 stays finite."""
  y = jnp.clip(jnp.asarray(y, jnp.float32), -1.0 + eps, 1.0 - eps)
  log_det = jnp.sum(jnp.log1p(-y) + jnp.log1p(y))           # log prod(1 - y^2), stably
  return gmm_log_prob(logits, means, stds, jnp.arctanh(y)) - log_det


def gmm_sample(key: jax.Array, logits: jax.Array, means: jax.Array, stds: jax.Array,
               squash: bool = False) -> jax.Array:
  """[A] one draw: a mode k ~ Categorical(softmax(logits)), then x ~ N(means[k],
  diag stds[k]^2); tanh(x) with squash."""
  k_mode, k_noise = jax.random.split(key)
  k = jax.random.categorical(k_mode, jnp.asarray(logits, jnp.float32))
  x = means[k] + stds[k] * jax.random.normal(k_noise, means.shape[-1:], jnp.float32)
  return jnp.tanh(x) if squash else x


def gmm_mode(logits: jax.Array, means: jax.Array, stds: jax.Array,
             squash: bool = False) -> jax.Array:
  """[A] the mean of the most likely mode (robomimic's low-noise deterministic action);
  tanh of it with squash. `stds` is unused and kept so every function takes a GMM."""
  del stds
  x = means[jnp.argmax(logits)]
  return jnp.tanh(x) if squash else x


def step_mean(values: jax.Array, step_is_pad: jax.Array | None = None) -> jax.Array:
  """[] mean of values [B, T] over the valid steps of step_is_pad [B, T] (True = padded).
  The mean spans the batch, so each valid step weighs the same."""
  if step_is_pad is None:
    return jnp.mean(values)
  valid = 1.0 - step_is_pad.astype(jnp.float32)
  return jnp.sum(valid * values) / jnp.maximum(jnp.sum(valid), 1.0)


def sequence_nll(mixture: GMM, actions: jax.Array,
                 step_is_pad: jax.Array | None = None) -> jax.Array:
  """[] step_mean of -tanh_gmm_log_prob, from the mixture's [B, T, K(, A)] params, actions
  [B, T, A] in [-1, 1] and step_is_pad [B, T] (True = padded, left out). Seed 004, Section
  III-C.4: "the loss averaged across all T predictions"."""
  log_prob = jax.vmap(jax.vmap(tanh_gmm_log_prob))(mixture.logits, mixture.means,
                                                   mixture.stds, actions)
  return -step_mean(log_prob, step_is_pad)


class GMMHead(nn.Module):
  """[..., D] features -> GMM with logits [..., K], means and stds [..., K, A] (fp32):
  an MLP (ReLU; seed 004: 2 x 1024), then linear maps to logits, means and raw stds."""
  action_dim: int
  num_modes: int = 5
  hidden_sizes: Sequence[int] = (1024, 1024)
  min_std: float = MIN_STD
  dtype: Any = jnp.float32
  param_dtype: Any = jnp.float32

  @nn.compact
  def __call__(self, x: jax.Array) -> GMM:
    kw = dict(dtype=self.dtype, param_dtype=self.param_dtype)
    for i, width in enumerate(self.hidden_sizes):
      x = nn.relu(nn.Dense(width, name=f"hidden{i}", **kw)(x))
    k, a = self.num_modes, self.action_dim
    lead = x.shape[:-1]
    logits = nn.Dense(k, name="logits", **kw)(x).astype(jnp.float32)
    means = nn.Dense(k * a, name="means", **kw)(x).astype(jnp.float32).reshape(*lead, k, a)
    raw = nn.Dense(k * a, name="raw_stds", **kw)(x).astype(jnp.float32).reshape(*lead, k, a)
    return GMM(logits, means, std_from_raw(raw, self.min_std))
