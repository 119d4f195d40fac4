"""MimicTouch's demonstration post-processing (seed 000, appendix D), as NumPy functions.

1. align the streams (60 Hz pose, 30 Hz tactile, audio) to 5 Hz;
2. detect outliers of the delta poses per dimension with the IQR rule and replace them by
   a median filter of window 3;
3. smooth with a Butterworth low-pass, cutoff 2 Hz at 5 Hz (the seed's
   |H(f)|^2 = 1 / (1 + (f / f_c)^2) is the first-order Butterworth response);
4. audio windows of 0.5 s every 0.2 s (`mjx_tactile.audio.windows`).

Offline and exact in float64, so plain NumPy rather than JAX.
"""

import math

import numpy as np


def align_to_rate(times: np.ndarray, values: np.ndarray, rate: float,
                  start: float | None = None, stop: float | None = None
                  ) -> tuple[np.ndarray, np.ndarray]:
  """Resample a stream sampled at `times` [T] (values [T, ...]) onto a `rate` Hz grid by
  linear interpolation. Returns (grid times [G], values [G, ...]); the grid covers
  [start, stop] (default: the stream's own span)."""
  times = np.asarray(times, np.float64)
  values = np.asarray(values, np.float64)
  if times.ndim != 1 or len(times) != len(values):
    raise ValueError(f"times {times.shape} and values {values.shape} must have the same length")
  if len(times) < 2 or np.any(np.diff(times) <= 0):
    raise ValueError("times must hold at least 2 strictly increasing samples")
  start = times[0] if start is None else start
  stop = times[-1] if stop is None else stop
  grid = start + np.arange(int(math.floor((stop - start) * rate + 1e-9)) + 1) / rate
  flat = values.reshape(len(times), -1)
  out = np.stack([np.interp(grid, times, flat[:, k]) for k in range(flat.shape[1])], axis=1)
  return grid, out.reshape((len(grid),) + values.shape[1:])


def iqr_outliers(x: np.ndarray, k: float = 1.5) -> np.ndarray:
  """[T, D] bool: x outside [Q1 - k IQR, Q3 + k IQR] of its own column."""
  q1, q3 = np.percentile(x, [25, 75], axis=0)
  iqr = q3 - q1
  return (x < q1 - k * iqr) | (x > q3 + k * iqr)


def median_filter3(x: np.ndarray) -> np.ndarray:
  """[T, ...] median over (t-1, t, t+1), edges replicated."""
  padded = np.concatenate([x[:1], x, x[-1:]], axis=0)
  return np.median(np.stack([padded[:-2], padded[1:-1], padded[2:]]), axis=0)


def replace_outliers(delta: np.ndarray, k: float = 1.5) -> np.ndarray:
  """Delta poses [T, D] with IQR outliers replaced by their window-3 median."""
  return np.where(iqr_outliers(delta, k), median_filter3(delta), delta)


def butterworth(cutoff: float, fs: float, order: int) -> tuple[np.ndarray, np.ndarray]:
  """Digital Butterworth low-pass (b, a), bilinear transform with pre-warping."""
  if not 0 < cutoff < fs / 2:
    raise ValueError(f"cutoff must be in (0, fs/2) = (0, {fs / 2}) Hz, got {cutoff}")
  if order < 1:
    raise ValueError(f"order must be >= 1, got {order}")
  warped = 2 * fs * math.tan(math.pi * cutoff / fs)
  poles = warped * np.exp(1j * math.pi * (2 * np.arange(1, order + 1) + order - 1) / (2 * order))
  z_poles = (2 * fs + poles) / (2 * fs - poles)
  a = np.real(np.poly(z_poles))
  b = np.real(np.poly(-np.ones(order)))
  b *= np.sum(a) / np.sum(b)  # unit gain at DC
  return b, a


def _lfilter(b: np.ndarray, a: np.ndarray, x: np.ndarray) -> np.ndarray:
  """Direct-form IIR along axis 0, initial state at rest on x[0] (no start transient)."""
  b, a = b / a[0], a / a[0]
  y = np.empty_like(x)
  order = len(a) - 1
  xs = [x[0]] * order
  ys = [x[0]] * order  # steady state of a unit-DC-gain filter fed x[0]
  for t in range(len(x)):
    acc = b[0] * x[t]
    for i in range(1, order + 1):
      acc = acc + b[i] * xs[i - 1] - a[i] * ys[i - 1]
    y[t] = acc
    xs = [x[t]] + xs[:-1]
    ys = [acc] + ys[:-1]
  return y


def lowpass(x: np.ndarray, cutoff: float = 2.0, fs: float = 5.0, order: int = 1,
            zero_phase: bool = False) -> np.ndarray:
  """Butterworth low-pass of [T, ...] along time; `zero_phase` runs it forward and back."""
  b, a = butterworth(cutoff, fs, order)
  x = np.asarray(x, np.float64)
  y = _lfilter(b, a, x)
  if zero_phase:
    y = _lfilter(b, a, y[::-1])[::-1]
  return y


def process_poses(poses: np.ndarray, fs: float = 5.0, cutoff: float = 2.0,
                  zero_phase: bool = True) -> np.ndarray:
  """Poses [T, D] at `fs` (already aligned): delta outliers replaced, then low-passed.
  Returns poses [T, D] rebuilt from the cleaned deltas. Offline, the filter runs forward
  and back by default (zero phase), so the cleaned trajectory does not lag the recording."""
  poses = np.asarray(poses, np.float64)
  delta = replace_outliers(np.diff(poses, axis=0))
  cleaned = np.concatenate([poses[:1], poses[:1] + np.cumsum(delta, axis=0)], axis=0)
  return lowpass(cleaned, cutoff, fs, zero_phase=zero_phase)
