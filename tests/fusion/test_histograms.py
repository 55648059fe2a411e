"""Angle terms: the LogDensity interpolant, the reflected elevation, the sign-trick residual."""

import math

import numpy as np
import pytest

from fusion.histograms import AngleTerm
from kosnet.errors import SchemaError
from kosnet.geometry.bins import AZIMUTH_BINS, ELEVATION_BINS, LogDensity, gaussian_histogram


def _histograms(bins, rng, n=12):
    out = []
    for i in range(n):
        if i % 3 == 0:
            out.append(rng.random(bins.count) ** 4)
        elif i % 3 == 1:
            out.append(
                gaussian_histogram(bins, rng.uniform(bins.lo_rad, bins.hi_rad), rng.uniform(0.03, 0.6))
            )
        else:  # bimodal
            a = gaussian_histogram(bins, rng.uniform(bins.lo_rad, bins.hi_rad), 0.07)
            out.append(
                np.maximum(a, 0.7 * gaussian_histogram(bins, rng.uniform(bins.lo_rad, bins.hi_rad), 0.1))
            )
    return out


def test_circular_term_equals_log_density(rng):
    for h in _histograms(AZIMUTH_BINS, rng):
        ld, at = LogDensity(h, AZIMUTH_BINS), AngleTerm.from_histogram(h, AZIMUTH_BINS)
        x = np.concatenate([rng.uniform(-1.0, 7.5, 500), [0.0, 2 * math.pi, 2 * math.pi - 1e-12]])
        np.testing.assert_allclose(at.log_density(x), ld.value(x), atol=1e-9)
        np.testing.assert_allclose(at.derivative(x), ld.derivative(x), atol=1e-8)
        assert at.peak_log_density == pytest.approx(ld.peak[1], abs=1e-9)
        np.testing.assert_allclose(at.modes(4), ld.modes(4), atol=1e-7)


def test_elevation_term_reflects_at_the_poles(rng):
    for h in _histograms(ELEVATION_BINS, rng):
        at = AngleTerm.from_histogram(h, ELEVATION_BINS)
        # Zero slope at +-90 deg: the density is smooth on the sphere (no cone at the pole).
        np.testing.assert_allclose(at.derivative(np.array([-math.pi / 2, math.pi / 2])), 0.0, atol=1e-9)
        x = np.linspace(-math.pi / 2, math.pi / 2, 20001)
        assert np.trapezoid(np.exp(at.log_density(x)), x) == pytest.approx(1.0, abs=1e-4)
        assert at.log_density(x).max() <= at.peak_log_density + 1e-12
    # Away from the end bins it is LogDensity's interpolant, up to the spline's decaying end effect.
    h = gaussian_histogram(ELEVATION_BINS, 0.3, 0.07)
    x = np.linspace(-1.0, 1.0, 101)
    np.testing.assert_allclose(
        AngleTerm.from_histogram(h, ELEVATION_BINS).log_density(x),
        LogDensity(h, ELEVATION_BINS).value(x),
        atol=1e-6,
    )


@pytest.mark.parametrize("bins", [AZIMUTH_BINS, ELEVATION_BINS])
def test_residual_is_square_root_of_excess_nll_and_its_derivative_is_right(bins, rng):
    for h in _histograms(bins, rng, 9):
        at = AngleTerm.from_histogram(h, bins)
        lo, hi = (bins.lo_rad, bins.hi_rad) if bins.circular else (bins.lo_rad + 1e-4, bins.hi_rad - 1e-4)
        x = rng.uniform(lo, hi, 400)
        r, dr = at.residual(x)
        np.testing.assert_allclose(0.5 * r**2, at.peak_log_density - at.log_density(x), atol=1e-12)
        eps = 1e-6
        num = (at.residual(x + eps)[0] - at.residual(x - eps)[0]) / (2 * eps)
        # Skip the one sign flip at the density's minimum (where r jumps by design).
        far = np.abs(bins.delta(x, at.low_rad)) > 1e-4 if bins.circular else np.ones(x.shape, bool)
        np.testing.assert_allclose(dr[far], num[far], rtol=1e-4, atol=1e-4)


def test_residual_at_and_near_the_peak_has_the_finite_limit(rng):
    at = AngleTerm.from_histogram(gaussian_histogram(AZIMUTH_BINS, 1.0, math.radians(4)), AZIMUTH_BINS)
    x = at.peak_rad + np.array([0.0, 1e-12, -1e-9, 1e-7, -1e-5, 1e-3])
    r, dr = at.residual(x)
    assert np.all(np.isfinite(dr))
    np.testing.assert_allclose(dr, math.sqrt(at.curvature), rtol=2e-3)
    assert r[0] == 0.0
    # The curvature is that of a 4-degree Gaussian.
    assert math.sqrt(at.curvature) == pytest.approx(1.0 / math.radians(4), rel=0.05)


def test_flat_histogram_is_an_inactive_term():
    at = AngleTerm.from_histogram(np.ones(72), AZIMUTH_BINS)
    assert at.flat
    r, dr = at.residual(np.linspace(0, 7, 50))
    assert np.all(r == 0.0) and np.all(dr == 0.0)
    assert at.g_min == pytest.approx(math.log(2 * math.pi))
    assert len(at.modes(4)) == 4


@pytest.mark.parametrize(
    "hist, message",
    [
        (np.ones(71), "72 values"),
        (np.zeros(72), "not all zero"),
        (-np.ones(72), "non-negative"),
        (np.full(72, np.nan), "finite"),
    ],
)
def test_invalid_histograms_raise_a_schema_error(hist, message):
    with pytest.raises(SchemaError, match=message):
        AngleTerm.from_histogram(hist, AZIMUTH_BINS, field="azimuth_hist")


def test_a_histogram_of_subnormal_or_huge_values_is_normalised_like_any_other():
    # Dividing by sum * width underflowed to 0 for a subnormal sum (inf densities, then an IndexError).
    spike = np.zeros(72)
    spike[10] = 1.0
    reference = AngleTerm.from_histogram(spike, AZIMUTH_BINS)
    for scale in (5e-324, 1e-310, 1e300):
        term = AngleTerm.from_histogram(spike * scale, AZIMUTH_BINS)
        np.testing.assert_allclose(term.coef, reference.coef, rtol=0, atol=1e-9)
        assert term.peak_rad == pytest.approx(reference.peak_rad)


@pytest.mark.parametrize("bins", [AZIMUTH_BINS, ELEVATION_BINS], ids=["circular", "elevation"])
def test_batched_build_equals_one_at_a_time(rng, bins):
    hists = _histograms(bins, rng) + [np.ones(bins.count)]  # a flat one among them
    batch = AngleTerm.from_histograms(np.stack(hists), bins)
    for h, b in zip(hists, batch, strict=True):
        one = AngleTerm.from_histogram(h, bins)
        np.testing.assert_allclose(b.coef, one.coef, rtol=0, atol=1e-10)
        for name in ("peak_rad", "peak_log_density", "low_rad", "curvature"):
            assert getattr(b, name) == pytest.approx(getattr(one, name), abs=1e-10), name
        assert b.flat == one.flat
        # Where the density sits at its floor, the spline has near-double roots whose number and place
        # follow the last bits of the coefficients; the modes (the best maxima) do not.
        np.testing.assert_allclose(b.modes(4), one.modes(4), atol=1e-6)
    assert batch[-1].flat and not any(t.flat for t in batch[:-1])


def test_batched_build_names_the_bad_row():
    hists = np.ones((3, 72))
    hists[1, 4] = -1.0
    with pytest.raises(SchemaError, match="views\\[1\\].azimuth_hist"):
        AngleTerm.from_histograms(hists, AZIMUTH_BINS, fields=["a", "views[1].azimuth_hist", "c"])
    with pytest.raises(SchemaError, match="hists"):
        AngleTerm.from_histograms(np.ones((2, 71)), AZIMUTH_BINS)
