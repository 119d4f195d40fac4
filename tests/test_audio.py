"""The contact-microphone proxy against hand-computed values and NumPy."""

import jax.numpy as jnp
import numpy as np
import pytest

from mjx_tactile import audio


def test_mel_scale_round_trip_and_known_value():
  # HTK: 1000 Hz is 1000 mel to within 0.1 mel.
  assert abs(audio.hz_to_mel(1000.0) - 1000.0) < 0.1
  f = np.array([60.0, 440.0, 7800.0])
  np.testing.assert_allclose(audio.mel_to_hz(audio.hz_to_mel(f)), f, rtol=1e-12)


def test_filterbank_triangles_peak_at_mel_spaced_centres():
  sr, n_fft = 16000.0, 1024
  fb = audio.mel_filterbank(n_fft, sr, 64, 60.0, 7800.0)
  assert fb.shape == (513, 64)
  freqs = np.linspace(0, sr / 2, 513)
  centres = audio.mel_to_hz(np.linspace(audio.hz_to_mel(60), audio.hz_to_mel(7800), 66))[1:-1]
  peak_bin = np.argmax(fb, axis=0)
  # each filter peaks at the FFT bin nearest its centre frequency (or its neighbour)
  nearest = np.round(centres / (sr / n_fft)).astype(int)
  assert np.all(np.abs(peak_bin - nearest) <= 1)
  assert np.all(fb[freqs < 60.0] == 0) and np.all(fb[freqs > 7800.0] == 0)
  assert fb.max() <= 1.0 + 1e-6


def test_log_mel_of_a_tone_peaks_in_its_band_and_matches_numpy():
  sr, n = 16000.0, 8000
  t = np.arange(n) / sr
  wave = np.sin(2 * np.pi * 1000.0 * t).astype(np.float32)
  out = np.asarray(audio.log_mel_spectrogram(jnp.asarray(wave), sr))
  assert out.shape == (1 + (n - 1024) // 160, 64)
  fb = audio.mel_filterbank(1024, sr, 64, 60.0, 7800.0)
  centres = audio.mel_to_hz(np.linspace(audio.hz_to_mel(60), audio.hz_to_mel(7800), 66))[1:-1]
  assert np.argmax(out[3]) == np.argmin(np.abs(centres - 1000.0))
  # frame 2 by NumPy
  frame = wave[320:320 + 1024] * np.hanning(1025)[:-1]
  ref = np.log(np.abs(np.fft.rfft(frame)) ** 2 @ fb + 1e-6)
  np.testing.assert_allclose(out[2], ref, rtol=2e-3, atol=2e-3)


def test_resample_linear_hand_values():
  x = jnp.array([0.0, 1.0, 0.0, -1.0])
  y = np.asarray(audio.resample(x, rate_in=1.0, rate_out=2.0))
  np.testing.assert_allclose(y, [0, 0.5, 1, 0.5, 0, -0.5, -1, -1])


def test_windows_half_second_every_0_2_s():
  rate = 10.0
  sig = jnp.arange(20.0)
  w = np.asarray(audio.windows(sig, rate, window_s=0.5, hop_s=0.2))
  assert w.shape == (8, 5)
  np.testing.assert_array_equal(w[0], [0, 1, 2, 3, 4])
  np.testing.assert_array_equal(w[1], [2, 3, 4, 5, 6])
  with pytest.raises(ValueError, match="shorter"):
    audio.windows(jnp.arange(3.0), rate, 0.5, 0.2)


def test_contact_mic_shape_and_silence_floor():
  force = jnp.zeros((250,))
  spec = np.asarray(audio.contact_mic(force, physics_rate=500.0))
  assert spec.shape == (1 + (8000 - 1024) // 160, 64)
  np.testing.assert_allclose(spec, np.log(1e-6), rtol=1e-6)
  impact = force.at[100].set(50.0)
  assert np.asarray(audio.contact_mic(impact, 500.0)).max() > np.log(1e-6) + 5
  with pytest.raises(ValueError, match="needs 250"):
    audio.contact_mic(jnp.zeros((10,)), 500.0)
