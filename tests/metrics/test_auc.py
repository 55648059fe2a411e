"""The YCB-Video / PoseCNN AUC (VOC rule) and DOPE's trapezoid, by hand and against an exact area."""

from __future__ import annotations

import numpy as np
import pytest

from kosnet.errors import KosnetError
from kosnet.metrics import accuracy_curve, auc, vocap


def exact_area(errors, max_threshold=0.1):
    """Exact normalised area under the step curve acc(x) = share of errors <= x on [0, max]."""
    e = np.asarray(errors, dtype=float)
    return float(np.mean(np.clip(1.0 - e / max_threshold, 0.0, None)))


@pytest.mark.parametrize("method", ["ycb", "dope"])
def test_empty_and_all_failures_give_zero(method):
    assert auc([], method=method) == 0.0
    assert auc([np.inf] * 5, method=method) == 0.0
    assert auc([0.2, 0.5, np.inf], method=method) == 0.0


def test_all_zero_errors():
    # VOC rule: mrec = [0, 0, ..., 0, 0.1], mpre = [0, 1/n, ..., 1, 1]: one rectangle 0.1 x 1 -> 1.0.
    assert auc(np.zeros(7)) == 1.0
    # DOPE: the trapezoid of ones over arange(0, 0.1, 1e-5) (10000 points) is 9999e-5 -> 0.9999.
    assert auc(np.zeros(7), method="dope") == pytest.approx(0.9999, abs=1e-12)


def test_small_list_by_hand():
    # errors 0.02, 0.04, 0.2 (above 0.1: a failure), inf (missed); n = 4.
    # sorted finite: d = [0.02, 0.04], accuracy [0.25, 0.5]
    # mrec = [0, 0.02, 0.04, 0.1], mpre = [0, 0.25, 0.5, 0.5]
    # area = 0.02 * 0.25 + 0.02 * 0.5 + 0.06 * 0.5 = 0.045; / 0.1 -> 0.45
    assert auc([0.04, np.inf, 0.02, 0.2]) == pytest.approx(0.45, abs=1e-12)
    # The exact area under the step curve is 0.035 / 0.1 = 0.35: the VOC rule reads each step early.
    assert exact_area([0.04, np.inf, 0.02, 0.2]) == pytest.approx(0.35)
    # Ties: [0.05, 0.05] -> mrec = [0, .05, .05, .1], mpre = [0, .5, 1, 1]; changes at i = 1, 3:
    # 0.05 * 0.5 + 0.05 * 1 = 0.075 -> 0.75
    assert auc([0.05, 0.05]) == pytest.approx(0.75, abs=1e-12)
    # An error exactly at the threshold is kept (only > max becomes a failure): d = [0, 0.1],
    # mrec = [0, 0, 0.1, 0.1], mpre = [0, 0.5, 1, 1]; the only change is at i = 2: 0.1 * 1 -> 1.0,
    # where the exact area is 0.5 (the VOC rule's bias is at most 1 / n).
    assert auc([0.0, 0.1]) == 1.0
    assert auc([0.0, 0.1 + 1e-12]) == pytest.approx(0.5, abs=1e-12)


def test_dope_by_hand():
    # One error just above 0.05 of two: counts are 0.5 up to grid index 5000, 1.0 from 5001 on (10000 points).
    # trapezoid: 5000 intervals * 0.5 + one interval (0.5 + 1) / 2 + 4998 intervals * 1 = 7498.75 steps.
    value = auc([0.0, 0.05 + 1e-6], method="dope")
    assert value == pytest.approx(7498.75e-5 / 0.1, abs=1e-12)
    assert auc([0.0, np.inf], method="dope") == pytest.approx(0.5 * 9999e-5 / 0.1, abs=1e-12)


@pytest.mark.parametrize("seed", range(4))
def test_both_methods_agree_with_the_exact_area(seed):
    rng = np.random.default_rng(seed)
    n = 500
    errors = np.concatenate([rng.exponential(0.03, size=n - 50), np.full(50, np.inf)])
    exact = exact_area(errors)
    ycb = auc(errors)
    # The VOC rule is at most 1 / n above the exact area, never below.
    assert exact - 1e-12 <= ycb <= exact + 1.0 / n + 1e-12
    assert auc(errors, method="dope") == pytest.approx(exact, abs=2e-4)


def test_vocap_direct_and_threshold_scaling():
    assert vocap(np.array([np.inf]), np.array([1.0])) == 0.0
    # Scaling errors and threshold together leaves the AUC unchanged.
    e = np.array([0.01, 0.03, 0.07, 0.2])
    assert auc(e * 2, max_threshold=0.2) == pytest.approx(auc(e, max_threshold=0.1), abs=1e-12)


def test_accuracy_curve():
    np.testing.assert_array_equal(
        accuracy_curve([0.01, 0.02, np.inf, 0.05], [0.0, 0.01, 0.03, 0.1, np.inf]),
        [0.0, 0.25, 0.5, 0.75, 1.0],
    )
    np.testing.assert_array_equal(accuracy_curve([], [0.0, 1.0]), [0.0, 0.0])


def test_bad_inputs():
    with pytest.raises(KosnetError, match=r"^errors\[1\]: expected a non-negative error"):
        auc([0.1, np.nan])
    with pytest.raises(KosnetError, match=r"^errors\[0\]: expected a non-negative error"):
        auc([-0.1])
    with pytest.raises(KosnetError, match=r"^max_threshold: expected a finite positive threshold"):
        auc([0.1], max_threshold=0.0)
    with pytest.raises(KosnetError, match=r"^method: expected 'ycb' or 'dope'"):
        auc([0.1], method="bop")
