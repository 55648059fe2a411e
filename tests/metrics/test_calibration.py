"""Histogram NLL, HPD credible sets, coverage and reliability diagrams."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kosnet.errors import KosnetError
from kosnet.geometry import AZIMUTH_BINS, gaussian_histogram
from kosnet.metrics import (
    angle_to_bin,
    coverage,
    coverage_curve,
    credible_set,
    credible_set_contains,
    histogram_nll,
    reliability_diagram,
)


def test_nll_of_a_flat_histogram_is_log_range():
    assert histogram_nll(np.ones(72), 72, 1.0) == pytest.approx(math.log(2 * math.pi), abs=1e-12)
    assert histogram_nll(np.full(36, 3.0), None, 0.2, circular=False) == pytest.approx(
        math.log(math.pi), abs=1e-12
    )


def test_nll_of_a_one_hot_histogram():
    h = np.zeros(72)
    h[10] = 5.0
    width = 2 * math.pi / 72
    inside = (10 + 0.5) * width
    assert histogram_nll(h, 72, inside, floor=0.0) == pytest.approx(-math.log(1.0 / width), abs=1e-12)
    # Default floor: p = (1 - 1e-6) * 1 + 1e-6 / 72 inside, 1e-6 / 72 outside.
    p_in = (1 - 1e-6) + 1e-6 / 72
    assert histogram_nll(h, 72, inside) == pytest.approx(-math.log(p_in / width), abs=1e-12)
    assert histogram_nll(h, 72, inside + math.pi) == pytest.approx(-math.log(1e-6 / 72 / width), abs=1e-9)
    assert histogram_nll(h, 72, inside + math.pi, floor=0.0) == math.inf
    # Wrap-around: the same angle plus 2 pi.
    assert histogram_nll(h, 72, inside + 2 * math.pi) == pytest.approx(
        histogram_nll(h, 72, inside), abs=1e-12
    )


def test_nll_batch_and_errors():
    h = np.stack([np.ones(8), np.arange(8.0) + 1.0])
    out = histogram_nll(h, 8, np.array([0.1, 6.0]))
    assert out.shape == (2,)
    expected_second = -math.log(((1 - 1e-6) * 8 / 36 + 1e-6 / 8) / (2 * math.pi / 8))
    assert out[1] == pytest.approx(expected_second, abs=1e-12)
    with pytest.raises(KosnetError, match=r"^hist: expected 72 bins"):
        histogram_nll(np.ones(36), 72, 0.0)
    with pytest.raises(KosnetError, match=r"^true_angle: expected angles in"):
        histogram_nll(np.ones(36), 36, 2.0, circular=False)
    with pytest.raises(KosnetError, match=r"^hist: expected a histogram that is not all zero"):
        histogram_nll(np.zeros(8), 8, 0.0)
    with pytest.raises(KosnetError, match=r"^hist: expected finite, non-negative"):
        histogram_nll([1.0, -1.0, 1.0], 3, 0.0)


def test_angle_to_bin():
    assert angle_to_bin(0.0, 72) == 0
    assert angle_to_bin(2 * math.pi - 1e-12, 72) == 71
    assert angle_to_bin(-1e-9, 72) == 71
    assert angle_to_bin(math.pi / 2, 36, circular=False) == 35
    assert angle_to_bin(-math.pi / 2, 36, circular=False) == 0
    assert angle_to_bin(math.radians(2.5), 72) == 0 and angle_to_bin(math.radians(7.5), 72) == 1


def test_credible_set_by_hand():
    h = np.array([0.05, 0.5, 0.15, 0.3])
    np.testing.assert_array_equal(credible_set(h, 0.9), [False, True, True, True])  # 0.5 + 0.3 + 0.15 = 0.95
    np.testing.assert_array_equal(credible_set(h, 0.8), [False, True, False, True])  # exactly 0.8
    np.testing.assert_array_equal(credible_set(h, 1.0), [True, True, True, True])
    assert credible_set_contains(h, 2, 0.9) and not credible_set_contains(h, 0, 0.9)
    assert not credible_set_contains(h * 7.0, 2, 0.8)  # scale does not matter
    # Ties at the cut are all included: the set does not depend on bin order.
    assert credible_set(np.ones(72), 0.9).all()
    np.testing.assert_array_equal(credible_set([1.0, 2.0, 2.0, 1.0], 0.6), [False, True, True, False])


def test_coverage_of_calibrated_histograms_matches_their_set_mass():
    rng = np.random.default_rng(0)
    m = 3000
    means = rng.uniform(0, 2 * math.pi, size=m)
    hists = np.stack([gaussian_histogram(AZIMUTH_BINS, mu, math.radians(12.0)) for mu in means])
    probs = hists / hists.sum(axis=1, keepdims=True)
    truth = np.array([rng.choice(72, p=p) for p in probs])  # truths drawn from the histograms themselves
    masks = credible_set(hists, 0.9)
    mean_mass = float(np.mean(np.sum(probs * masks, axis=1)))
    assert 0.9 <= mean_mass < 0.95
    assert coverage(hists, truth, 0.9) == pytest.approx(mean_mass, abs=0.02)
    # Overconfident histograms (truth drawn from a 3x wider spread) under-cover.
    wide = np.stack([gaussian_histogram(AZIMUTH_BINS, mu, math.radians(36.0)) for mu in means])
    wide_p = wide / wide.sum(axis=1, keepdims=True)
    truth_wide = np.array([rng.choice(72, p=p) for p in wide_p])
    assert coverage(hists, truth_wide, 0.9) < 0.6
    curve = coverage_curve(hists, truth, [0.5, 0.9])
    assert curve.shape == (2,) and curve[0] < curve[1]
    with pytest.raises(KosnetError, match=r"^true_bin_index: expected"):
        coverage(hists, truth[:-1], 0.9)
    with pytest.raises(KosnetError, match=r"^level: expected"):
        coverage(hists, truth, 0.0)


def test_reliability_diagram_by_hand():
    conf = [0.05, 0.15, 0.15, 0.95, 1.0]
    hits = [False, True, False, True, True]
    d = reliability_diagram(conf, hits, n_bins=10)
    np.testing.assert_array_equal(d.counts, [1, 2, 0, 0, 0, 0, 0, 0, 0, 2])
    assert d.confidence[1] == pytest.approx(0.15) and d.accuracy[1] == pytest.approx(0.5)
    assert d.confidence[9] == pytest.approx(0.975) and d.accuracy[9] == 1.0
    assert np.isnan(d.accuracy[2])
    # ECE = (1 * 0.05 + 2 * 0.35 + 2 * 0.025) / 5
    assert d.ece == pytest.approx((0.05 + 0.7 + 0.05) / 5)
    edges, confidence, accuracy, counts = d  # unpacks as arrays
    assert edges.shape == (11,)
    with pytest.raises(KosnetError):
        reliability_diagram([1.5], [True])
