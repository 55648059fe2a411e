"""Angle bins and the C1 log-density interpolant."""

import math

import numpy as np
import pytest

from kosnet.errors import KosnetError
from kosnet.geometry import AZIMUTH_BINS, ELEVATION_BINS, LogDensity, gaussian_histogram


def test_bin_centres_follow_design():
    np.testing.assert_allclose(np.degrees(ELEVATION_BINS.centers), -87.5 + 5 * np.arange(36))
    np.testing.assert_allclose(np.degrees(AZIMUTH_BINS.centers), 2.5 + 5 * np.arange(72))
    assert AZIMUTH_BINS.index(math.radians(359.9)) == 71
    assert AZIMUTH_BINS.index(math.radians(360.1)) == 0
    assert AZIMUTH_BINS.index(-1e-9) == 71
    assert ELEVATION_BINS.index(math.pi / 2) == 35
    assert ELEVATION_BINS.index(-math.pi / 2) == 0
    assert AZIMUTH_BINS.wrap(2 * math.pi) == 0.0
    assert float(AZIMUTH_BINS.delta(0.1, 2 * math.pi - 0.1)) == pytest.approx(0.2)
    # The documented half-open range [-pi, pi): a half turn either way comes out as -pi.
    assert float(AZIMUTH_BINS.delta(math.pi, 0.0)) == pytest.approx(-math.pi)
    assert float(AZIMUTH_BINS.delta(0.0, math.pi)) == pytest.approx(-math.pi)
    d = AZIMUTH_BINS.delta(np.linspace(-20, 20, 401), 0.3)
    assert np.all((d >= -math.pi) & (d < math.pi))


def test_gaussian_histogram_wraps_and_peaks_at_one():
    h = gaussian_histogram(AZIMUTH_BINS, math.radians(1.0), math.radians(10.0))
    assert h.max() == pytest.approx(1.0)
    assert h[71] > h[3]  # 358.5 deg is closer to 1 deg than 17.5 deg
    flat = gaussian_histogram(AZIMUTH_BINS, 0.0, 1e6)
    np.testing.assert_allclose(flat, 1.0, atol=1e-9)
    floored = gaussian_histogram(AZIMUTH_BINS, math.radians(2.5), 1e-6, min_std_rad=math.radians(2.5))
    assert floored[1] == pytest.approx(math.exp(-2.0))
    with pytest.raises(KosnetError):
        gaussian_histogram(AZIMUTH_BINS, 0.0, -1.0)


def test_log_density_is_normalised_smooth_and_periodic():
    rng = np.random.default_rng(0)
    h = rng.uniform(0, 1, 72) ** 4
    h[10] = 0.0
    ld = LogDensity(h, AZIMUTH_BINS)
    x = np.linspace(0, 2 * math.pi, 20001)
    p = np.exp(ld.value(x))
    assert np.trapezoid(p, x) == pytest.approx(1.0, abs=1e-4)
    # Periodic: value and derivative agree across the seam.
    assert float(ld.value(1e-12)) == pytest.approx(float(ld.value(2 * math.pi - 1e-12)), abs=1e-8)
    assert float(ld.derivative(1e-9)) == pytest.approx(float(ld.derivative(2 * math.pi - 1e-9)), abs=1e-5)
    # C1: the derivative matches finite differences everywhere, including at the bin centres.
    xs = np.concatenate([AZIMUTH_BINS.centers, rng.uniform(0, 2 * math.pi, 50)])
    eps = 1e-6
    fd = (ld.value(xs + eps) - ld.value(xs - eps)) / (2 * eps)
    np.testing.assert_allclose(ld.derivative(xs), fd, rtol=1e-4, atol=1e-4)
    # The exact peak is at least as high as every grid value.
    peak_x, peak_val = ld.peak
    assert peak_val >= float(ld.value(x).max()) - 1e-9
    assert float(ld.derivative(peak_x)) == pytest.approx(0.0, abs=1e-6)


def test_log_density_floor_and_validation():
    h = np.zeros(72)
    h[5] = 1.0
    ld = LogDensity(h, AZIMUTH_BINS)
    assert np.all(np.isfinite(ld.value(np.linspace(0, 7, 100))))
    assert ld.modes()[0] == pytest.approx(AZIMUTH_BINS.centers[5], abs=math.radians(1))
    for bad in (np.zeros(72), -np.ones(72), np.full(72, np.nan), np.ones(70)):
        with pytest.raises(KosnetError):
            LogDensity(bad, AZIMUTH_BINS)


def test_elevation_density_is_not_circular():
    h = gaussian_histogram(ELEVATION_BINS, math.radians(80), math.radians(5))
    ld = LogDensity(h, ELEVATION_BINS)
    assert float(ld.value(math.radians(80))) > float(ld.value(math.radians(-80))) + 8  # down to the floor
    assert ld.peak[0] == pytest.approx(math.radians(80), abs=math.radians(1))


def test_modes_of_a_bimodal_histogram():
    h = gaussian_histogram(AZIMUTH_BINS, 1.0, 0.1) + 0.5 * gaussian_histogram(AZIMUTH_BINS, 4.0, 0.1)
    modes = LogDensity(h, AZIMUTH_BINS).modes(max_modes=3)
    assert modes[0] == pytest.approx(1.0, abs=0.02)
    assert modes[1] == pytest.approx(4.0, abs=0.02)


def test_elevation_density_has_zero_slope_at_the_poles_and_no_spurious_peak():
    rng = np.random.default_rng(3)
    h = 1.0 + 0.05 * rng.random(36)  # nearly flat
    h[18] = 1.3  # a weak interior mode
    ld = LogDensity(h, ELEVATION_BINS)
    assert float(ld.derivative(-math.pi / 2)) == pytest.approx(0.0, abs=1e-9)
    assert float(ld.derivative(math.pi / 2)) == pytest.approx(0.0, abs=1e-9)
    assert ld.peak[0] == pytest.approx(ELEVATION_BINS.centers[18], abs=math.radians(3))
