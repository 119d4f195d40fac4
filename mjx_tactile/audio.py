"""Contact-microphone proxy (MimicTouch, seed 000): log-mel spectrograms of the contact
force at the hole base, in JAX.

The physics rate (500 Hz at dt = 2 ms) is far below audio rates, so the force signal is
resampled to `sample_rate` first; mel bins above half the physics rate then hold only
the broadband content of contact onsets.
"""

import jax
import jax.numpy as jnp
import numpy as np


def hz_to_mel(f):
  """HTK mel scale: 2595 log10(1 + f / 700)."""
  return 2595.0 * np.log10(1.0 + np.asarray(f, np.float64) / 700.0)


def mel_to_hz(mel):
  return 700.0 * (10.0 ** (np.asarray(mel, np.float64) / 2595.0) - 1.0)


def mel_filterbank(n_fft: int, sample_rate: float, n_mels: int, fmin: float,
                   fmax: float) -> np.ndarray:
  """[n_fft // 2 + 1, n_mels] triangular HTK mel filters, peak 1, edges on the mel scale."""
  if not 0 <= fmin < fmax <= sample_rate / 2:
    raise ValueError(f"mel band must satisfy 0 <= fmin < fmax <= sample_rate/2, got "
                     f"fmin={fmin}, fmax={fmax}, sample_rate={sample_rate}")
  freqs = np.linspace(0.0, sample_rate / 2, n_fft // 2 + 1)
  edges = mel_to_hz(np.linspace(hz_to_mel(fmin), hz_to_mel(fmax), n_mels + 2))
  lower, centre, upper = edges[:-2], edges[1:-1], edges[2:]
  rising = (freqs[:, None] - lower) / (centre - lower)
  falling = (upper - freqs[:, None]) / (upper - centre)
  return np.maximum(0.0, np.minimum(rising, falling)).astype(np.float32)


def resample(signal: jax.Array, rate_in: float, rate_out: float) -> jax.Array:
  """[..., T_in] -> [..., T_out] linear-interpolation resampling along the last axis."""
  t_in = signal.shape[-1]
  t_out = int(round(t_in * rate_out / rate_in))
  positions = jnp.arange(t_out) * (rate_in / rate_out)
  lo = jnp.clip(jnp.floor(positions).astype(jnp.int32), 0, t_in - 1)
  hi = jnp.clip(lo + 1, 0, t_in - 1)
  frac = positions - lo
  return signal[..., lo] * (1.0 - frac) + signal[..., hi] * frac


def log_mel_spectrogram(wave: jax.Array, sample_rate: float, n_fft: int = 1024,
                        hop: int = 160, n_mels: int = 64, fmin: float = 60.0,
                        fmax: float = 7800.0, eps: float = 1e-6) -> jax.Array:
  """[..., T] waveform -> [..., frames, n_mels] log(mel power + eps), Hann-windowed STFT."""
  if wave.shape[-1] < n_fft:
    raise ValueError(f"waveform of {wave.shape[-1]} samples is shorter than n_fft={n_fft}")
  frames = 1 + (wave.shape[-1] - n_fft) // hop
  index = np.arange(n_fft)[None, :] + hop * np.arange(frames)[:, None]
  window = np.hanning(n_fft + 1)[:-1].astype(np.float32)  # periodic Hann
  spectrum = jnp.fft.rfft(wave[..., index] * window, axis=-1)
  power = jnp.real(spectrum) ** 2 + jnp.imag(spectrum) ** 2
  mel = power @ jnp.asarray(mel_filterbank(n_fft, sample_rate, n_mels, fmin, fmax))
  return jnp.log(mel + eps)


def windows(signal: jax.Array, rate: float, window_s: float, hop_s: float) -> jax.Array:
  """[..., T] -> [..., W, window_s * rate] windows of `window_s` seconds every `hop_s` s."""
  size, step = int(round(window_s * rate)), int(round(hop_s * rate))
  if signal.shape[-1] < size:
    raise ValueError(f"signal of {signal.shape[-1]} samples is shorter than one "
                     f"{window_s} s window ({size} samples at {rate} Hz)")
  count = 1 + (signal.shape[-1] - size) // step
  index = np.arange(size)[None, :] + step * np.arange(count)[:, None]
  return signal[..., index]


def contact_mic_frames(sample_rate: float = 16000.0, window_s: float = 0.5, n_fft: int = 1024,
                      hop: int = 160) -> int:
  """Spectrogram frames of one `contact_mic` window."""
  return 1 + (int(round(window_s * sample_rate)) - n_fft) // hop


def contact_mic(force: jax.Array, physics_rate: float, sample_rate: float = 16000.0,
                window_s: float = 0.5) -> jax.Array:
  """[..., T] hole-base force at the physics rate -> [..., frames, 64] log-mel of its last
  `window_s` seconds (MimicTouch: 64 mel bins, 60-7800 Hz)."""
  size = int(round(window_s * physics_rate))
  if force.shape[-1] < size:
    raise ValueError(f"contact_mic needs {size} physics samples ({window_s} s), "
                     f"got {force.shape[-1]}")
  wave = resample(force[..., -size:], physics_rate, sample_rate)
  wave = wave - jnp.mean(wave, axis=-1, keepdims=True)  # a microphone hears no DC
  return log_mel_spectrogram(wave, sample_rate)
