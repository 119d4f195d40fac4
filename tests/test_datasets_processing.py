"""MimicTouch post-processing against hand-computed values and SciPy."""

import math

import numpy as np
import pytest
from scipy import signal

from mjx_tactile.datasets import processing


def test_align_60hz_and_30hz_streams_to_5hz():
  t60 = np.arange(0, 2.0 + 1e-9, 1 / 60)
  t30 = np.arange(0, 2.0 + 1e-9, 1 / 30)
  grid, pose = processing.align_to_rate(t60, np.stack([t60, 2 * t60], 1), 5.0)
  _, tac = processing.align_to_rate(t30, 3 * t30, 5.0)
  np.testing.assert_allclose(grid, np.arange(11) * 0.2)
  np.testing.assert_allclose(pose, np.stack([grid, 2 * grid], 1), atol=1e-12)  # linear: exact
  np.testing.assert_allclose(tac, 3 * grid, atol=1e-12)
  with pytest.raises(ValueError, match="strictly increasing"):
    processing.align_to_rate(np.array([0.0, 0.0]), np.zeros(2), 5.0)


def test_iqr_rule_and_median_replacement_hand_computed():
  x = np.array([[1.0], [2.0], [3.0], [100.0], [4.0], [5.0], [6.0], [7.0]])
  # Q1 = 2.75, Q3 = 6.25 (linear percentiles), IQR = 3.5: bounds [-2.5, 11.5]
  mask = processing.iqr_outliers(x)
  assert mask[:, 0].tolist() == [False, False, False, True, False, False, False, False]
  out = processing.replace_outliers(x)
  assert out[3, 0] == 4.0   # median(3, 100, 4)
  np.testing.assert_array_equal(np.delete(out, 3), np.delete(x, 3))
  np.testing.assert_array_equal(processing.median_filter3(np.array([5.0, 1.0, 9.0])),
                                [5.0, 5.0, 9.0])


def test_first_order_butterworth_hand_computed_coefficients():
  b, a = processing.butterworth(2.0, 5.0, order=1)
  k = math.tan(math.pi * 2.0 / 5.0)
  np.testing.assert_allclose(b, [k / (1 + k), k / (1 + k)], rtol=1e-12)
  np.testing.assert_allclose(a, [1.0, (k - 1) / (k + 1)], rtol=1e-12)
  # the seed's response: |H|^2 = 1 / (1 + (f / fc)^2) after pre-warping, so -3 dB at 2 Hz
  w, h = signal.freqz(b, a, worN=[2.0], fs=5.0)
  assert abs(np.abs(h[0]) ** 2 - 0.5) < 1e-9


@pytest.mark.parametrize("order", [1, 2, 4])
def test_butterworth_and_filter_match_scipy(order):
  b, a = processing.butterworth(2.0, 5.0, order)
  b_ref, a_ref = signal.butter(order, 2.0, fs=5.0)
  np.testing.assert_allclose(b, b_ref, rtol=1e-9, atol=1e-12)
  np.testing.assert_allclose(a, a_ref, rtol=1e-9, atol=1e-12)
  x = np.random.default_rng(order).normal(size=(40, 3))
  zi = signal.lfilter_zi(b_ref, a_ref)
  ref = np.stack([signal.lfilter(b_ref, a_ref, x[:, k], zi=zi * x[0, k])[0] for k in range(3)], 1)
  np.testing.assert_allclose(processing.lowpass(x, 2.0, 5.0, order), ref, atol=1e-10)


def test_process_poses_removes_a_tracking_outlier():
  t = np.arange(30) / 5.0
  poses = np.stack([0.01 * t, np.zeros_like(t)], 1)
  noisy = poses.copy()
  noisy[12, 0] += 0.05          # an ArUco jump of 5 cm for one frame
  out = processing.process_poses(noisy)
  assert np.abs(out - poses).max() < 0.01
  assert np.abs(noisy - poses).max() == pytest.approx(0.05)
  with pytest.raises(ValueError, match="cutoff"):
    processing.lowpass(poses, cutoff=3.0, fs=5.0)
