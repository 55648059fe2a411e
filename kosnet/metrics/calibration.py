"""Calibration of angle histograms: negative log-likelihood of the true angle, highest-posterior-density
credible sets and their coverage, and reliability diagrams.

A histogram over ``count`` bins of [lo, hi) is read as a piecewise-constant density: normalised to
probabilities p_k, the density in bin k is p_k / width with width = (hi - lo) / count (1/rad).
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from kosnet.errors import KosnetError, field_error
from kosnet.geometry.bins import AngleBins

__all__ = [
    "NLL_FLOOR",
    "angle_to_bin",
    "histogram_nll",
    "credible_set",
    "credible_set_contains",
    "coverage",
    "coverage_curve",
    "ReliabilityDiagram",
    "reliability_diagram",
]

NLL_FLOOR = 1e-6
"""Default weight of the uniform component mixed into a histogram before taking its NLL:
p = (1 - floor) h / sum(h) + floor / count. It keeps the NLL of an angle in an empty bin finite
(at most -log(floor / (hi - lo)), 15.7 nats over 2 pi) so that a mean over a dataset stays finite."""


def _range(count: int, circular: bool, lo: float | None, hi: float | None) -> AngleBins:
    if lo is None:
        lo = 0.0 if circular else -math.pi / 2.0
    if hi is None:
        hi = 2.0 * math.pi if circular else math.pi / 2.0
    return AngleBins(int(count), float(lo), float(hi), bool(circular))


def _histograms(hist: Any, bins_count: int | None = None) -> tuple[np.ndarray, bool]:
    """(M, n) probabilities from one (n,) histogram or a stack (M, n); and whether the input was 1-D."""
    try:
        h = np.asarray(hist, dtype=np.float64)
    except (TypeError, ValueError):
        raise field_error(KosnetError, "hist", "an array of non-negative numbers", hist) from None
    single = h.ndim == 1
    if h.ndim not in (1, 2) or h.shape[-1] < 2:
        raise field_error(KosnetError, "hist", "an (n,) or (M, n) histogram with n >= 2", f"shape {h.shape}")
    h = h.reshape(-1, h.shape[-1])
    if bins_count is not None and h.shape[1] != bins_count:
        raise field_error(KosnetError, "hist", f"{bins_count} bins", f"{h.shape[1]} bins")
    if not np.all(np.isfinite(h)) or np.any(h < 0.0):
        raise field_error(KosnetError, "hist", "finite, non-negative values", "negative or non-finite values")
    total = h.sum(axis=1, keepdims=True)
    if np.any(total <= 0.0) or not np.all(np.isfinite(total)):
        raise field_error(KosnetError, "hist", "a histogram that is not all zero", "an all-zero histogram")
    return h / total, single


def angle_to_bin(
    angle: Any, bins_count: int, *, circular: bool = True, lo: float | None = None, hi: float | None = None
) -> Any:
    """The bin index of each angle (radians); circular angles wrap, others must lie in [lo, hi].

    Defaults: [0, 2 pi) when circular (azimuth, in-plane), [-pi/2, pi/2] otherwise (elevation).
    """
    bins = _range(bins_count, circular, lo, hi)
    a = np.asarray(angle, dtype=np.float64)
    if not np.all(np.isfinite(a)):
        raise field_error(KosnetError, "true_angle", "finite angles in radians", angle)
    if not circular:
        tol = 1e-9 * bins.span
        if np.any(a < bins.lo_rad - tol) or np.any(a > bins.hi_rad + tol):
            raise field_error(
                KosnetError, "true_angle", f"angles in [{bins.lo_rad:g}, {bins.hi_rad:g}] rad", angle
            )
    return bins.index(a)


def histogram_nll(
    hist: Any,
    bins_count: int | None,
    true_angle: Any,
    circular: bool = True,
    lo: float | None = None,
    hi: float | None = None,
    *,
    floor: float = NLL_FLOOR,
) -> Any:
    """Negative log density (density in 1/rad) of the true angle under a histogram.

    nll = -log(p_k / width), k the true angle's bin, p = (1 - floor) h / sum(h) + floor / count.

    Args:
        hist: (n,) histogram, or (M, n) for M samples (non-negative, any scale).
        bins_count: n, checked against the histogram; None takes it from the histogram.
        true_angle: the true angle in radians, or (M,) of them.
        circular: wrap the angle (azimuth, in-plane) or not (elevation).
        lo, hi: the bins' range in radians; default [0, 2 pi) circular, [-pi/2, pi/2] otherwise.
        floor: the uniform mixture weight (:data:`NLL_FLOOR`); 0 gives inf for an empty bin.

    Returns:
        A float for one histogram, an (M,) array for a stack. A flat histogram over 2 pi gives
        log(2 pi) = 1.8379.
    """
    p, single = _histograms(hist, bins_count)
    n = p.shape[1]
    if not (0.0 <= floor < 1.0):
        raise field_error(KosnetError, "floor", "a weight in [0, 1)", floor)
    bins = _range(n, circular, lo, hi)
    k = np.atleast_1d(angle_to_bin(true_angle, n, circular=circular, lo=bins.lo_rad, hi=bins.hi_rad))
    if k.shape[0] != p.shape[0]:
        raise field_error(KosnetError, "true_angle", f"{p.shape[0]} angles", f"{k.shape[0]}")
    pk = (1.0 - floor) * p[np.arange(p.shape[0]), k] + floor / n
    with np.errstate(divide="ignore"):
        nll = -np.log(pk) + math.log(bins.width)
    return float(nll[0]) if single else nll


def _hpd_masks(p: np.ndarray, level: float) -> np.ndarray:
    """(M, n) masks of the highest-density sets: bins in decreasing mass until the mass >= level;
    bins tied with the last one are included too, so the set does not depend on bin order."""
    order = np.argsort(-p, axis=1, kind="stable")
    sorted_p = np.take_along_axis(p, order, axis=1)
    cum = np.cumsum(sorted_p, axis=1)
    # The tolerance keeps level = 1.0 (or a level hit exactly) from failing on round-off.
    last = np.argmax(cum >= level - 1e-12, axis=1)
    cutoff = sorted_p[np.arange(p.shape[0]), last]
    return p >= cutoff[:, None]


def _level(level: Any) -> float:
    v = float(level)
    if not (0.0 < v <= 1.0):
        raise field_error(KosnetError, "level", "a credible level in (0, 1]", level)
    return v


def credible_set(hist: Any, level: float = 0.9) -> np.ndarray:
    """The highest-posterior-density set of a histogram as a boolean mask over its bins ((n,) or (M, n))."""
    p, single = _histograms(hist)
    mask = _hpd_masks(p, _level(level))
    return mask[0] if single else mask


def _bin_indices(true_bin_index: Any, m: int, n: int) -> np.ndarray:
    k = np.atleast_1d(np.asarray(true_bin_index))
    if k.dtype.kind not in "iu" or k.shape != (m,) or np.any(k < 0) or np.any(k >= n):
        raise field_error(KosnetError, "true_bin_index", f"{m} bin indices in [0, {n})", true_bin_index)
    return k.astype(np.int64)


def credible_set_contains(hist: Any, true_bin_index: Any, level: float = 0.9) -> Any:
    """Whether the true bin lies in the histogram's ``level`` highest-posterior-density set.

    Args:
        hist: (n,) histogram, or (M, n).
        true_bin_index: the true angle's bin (see :func:`angle_to_bin`), or (M,) of them.
        level: the credible level.

    Returns:
        A bool for one histogram, an (M,) bool array for a stack.
    """
    p, single = _histograms(hist)
    mask = _hpd_masks(p, _level(level))
    k = _bin_indices(true_bin_index, p.shape[0], p.shape[1])
    hits = mask[np.arange(p.shape[0]), k]
    return bool(hits[0]) if single else hits


def coverage(hists: Any, true_bin_indices: Any, level: float = 0.9) -> float:
    """Share of samples whose true bin lies in the ``level`` credible set (calibrated: ~ level).

    Args:
        hists: (M, n) histograms (or one (n,)).
        true_bin_indices: (M,) true bins.
    """
    hits = np.atleast_1d(credible_set_contains(hists, true_bin_indices, level))
    return float(np.mean(hits)) if hits.size else 0.0


def coverage_curve(hists: Any, true_bin_indices: Any, levels: Any) -> np.ndarray:
    """Empirical coverage at each nominal level ((L,) levels -> (L,) shares): the credible-set
    reliability curve, which lies on the diagonal for a calibrated histogram (up to bin rounding)."""
    return np.array([coverage(hists, true_bin_indices, float(lv)) for lv in np.atleast_1d(levels)])


class ReliabilityDiagram(NamedTuple):
    """Confidence-binned accuracy.

    Attributes:
        edges: (n_bins + 1,) bin edges over [0, 1].
        confidence: (n_bins,) mean confidence per bin (NaN where the bin is empty).
        accuracy: (n_bins,) share of hits per bin (NaN where empty).
        counts: (n_bins,) samples per bin.
    """

    edges: np.ndarray
    confidence: np.ndarray
    accuracy: np.ndarray
    counts: np.ndarray

    @property
    def ece(self) -> float:
        """Expected calibration error: sum_b (counts_b / N) |accuracy_b - confidence_b|."""
        total = int(self.counts.sum())
        if total == 0:
            return 0.0
        used = self.counts > 0
        gap = np.abs(self.accuracy[used] - self.confidence[used])
        return float(np.sum(self.counts[used] * gap) / total)


def reliability_diagram(confidences: Any, hits: Any, n_bins: int = 10) -> ReliabilityDiagram:
    """Bin predictions by confidence and compare each bin's mean confidence with its hit rate.

    Args:
        confidences: (N,) predicted probabilities in [0, 1] (for example the mass of the argmax bin).
        hits: (N,) booleans: whether each prediction was right.
        n_bins: equal-width bins over [0, 1]; a confidence of exactly 1 falls in the last.
    """
    c = np.asarray(confidences, dtype=np.float64).reshape(-1)
    h = np.asarray(hits).reshape(-1)
    if h.dtype.kind not in "biu" or h.shape != c.shape:
        raise field_error(KosnetError, "hits", f"{c.size} booleans", hits)
    if not np.all(np.isfinite(c)) or np.any(c < 0.0) or np.any(c > 1.0):
        raise field_error(KosnetError, "confidences", "probabilities in [0, 1]", confidences)
    if int(n_bins) != n_bins or n_bins < 1:
        raise field_error(KosnetError, "n_bins", "a positive integer", n_bins)
    n_bins = int(n_bins)
    edges = np.linspace(0.0, 1.0, n_bins + 1)
    idx = np.minimum((c * n_bins).astype(np.int64), n_bins - 1)
    counts = np.bincount(idx, minlength=n_bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        conf = np.bincount(idx, weights=c, minlength=n_bins) / counts
        acc = np.bincount(idx, weights=h.astype(np.float64), minlength=n_bins) / counts
    return ReliabilityDiagram(edges, conf, acc, counts)
