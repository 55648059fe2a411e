"""Area under the accuracy-threshold curve (YCB-Video / PoseCNN ``VOCap``, and DOPE's trapezoid).

An error list holds one entry per ground-truth instance: the ADD or ADI error in metres, or
``np.inf`` for a failure (a missed detection), which counts as above every threshold.
"""

from __future__ import annotations

import math
from typing import Any, Literal

import numpy as np

from kosnet.errors import KosnetError, field_error

__all__ = ["accuracy_curve", "auc", "vocap"]


def _errors(errors: Any) -> np.ndarray:
    try:
        e = np.asarray(errors, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise field_error(
            KosnetError, "errors", "a list of errors in metres (inf for failures)", errors
        ) from None
    bad = np.flatnonzero(np.isnan(e) | (e < 0.0))
    if bad.size:
        k = int(bad[0])
        raise field_error(
            KosnetError, f"errors[{k}]", "a non-negative error (inf for a failure)", float(e[k])
        )
    return e


def _threshold(value: Any, name: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise field_error(KosnetError, name, "a finite positive threshold", value) from None
    if not math.isfinite(v) or v <= 0.0:
        raise field_error(KosnetError, name, "a finite positive threshold", value)
    return v


def accuracy_curve(errors: Any, thresholds: Any) -> np.ndarray:
    """The share of errors <= each threshold.

    Args:
        errors: (N,) errors (inf for failures).
        thresholds: (M,) thresholds, same unit.

    Returns:
        (M,) float64 in [0, 1]; zeros when there are no errors.
    """
    e = _errors(errors)
    th = np.asarray(thresholds, dtype=np.float64).reshape(-1)
    if e.size == 0:
        return np.zeros(th.shape)
    return np.searchsorted(np.sort(e), th, side="right") / e.size


def vocap(rec: np.ndarray, prec: np.ndarray, max_threshold: float = 0.1) -> float:
    """PoseCNN's ``VOCap`` (YCB_Video_toolbox), normalised by ``max_threshold`` instead of ``* 10``.

    Args:
        rec: sorted errors (the x axis), inf where above the threshold.
        prec: the accuracy at each sorted error (the y axis), i / n for the i-th.

    Returns:
        sum_i (mrec[i] - mrec[i-1]) * mpre[i] / max_threshold over the points where mrec changes,
        with mrec = [0, rec (finite), max_threshold] and mpre = [0, prec, prec[-1]] made
        non-decreasing; 0.0 when no error is finite.
    """
    finite = np.isfinite(rec)
    rec, prec = np.asarray(rec)[finite], np.asarray(prec)[finite]
    if rec.size == 0:
        return 0.0
    mrec = np.concatenate([[0.0], rec, [max_threshold]])
    mpre = np.maximum.accumulate(np.concatenate([[0.0], prec, [prec[-1]]]))
    i = np.flatnonzero(mrec[1:] != mrec[:-1]) + 1
    return float(np.sum((mrec[i] - mrec[i - 1]) * mpre[i]) / max_threshold)


def auc(
    errors: Any,
    max_threshold: float = 0.1,
    *,
    method: Literal["ycb", "dope"] = "ycb",
    delta_threshold: float = 1e-5,
) -> float:
    """Area under the accuracy-threshold curve over [0, max_threshold], as a fraction in [0, 1].

    ``method="ycb"`` (default) is the YCB-Video / PoseCNN metric: errors above the threshold become
    failures, the rest are sorted, the accuracy after the i-th is i / n, and :func:`vocap` takes the
    area with the VOC rule (each step's accuracy is held over the interval that ends at it, so it
    reads up to 1 / n above the exact area under the step curve; all-zero errors give exactly 1.0).
    ``method="dope"`` is DOPE's variant: the trapezoid rule over the grid
    ``np.arange(0, max_threshold, delta_threshold)`` of the share of errors <= each threshold,
    divided by ``max_threshold`` (all-zero errors give 1 - delta / max = 0.9999).

    Args:
        errors: (N,) errors in metres, ``np.inf`` for failures (missed detections).
        max_threshold: the curve's end, metres (0.1 m in YCB-Video and the paper).
        method: ``"ycb"`` or ``"dope"``.
        delta_threshold: DOPE's grid step, metres.

    Returns:
        The normalised area; 0.0 for an empty list or when nothing is under the threshold.

    Example:
        >>> auc([0.0, 0.0]), auc([np.inf]), auc([])
        (1.0, 0.0, 0.0)
    """
    e = _errors(errors)
    max_threshold = _threshold(max_threshold, "max_threshold")
    if e.size == 0:
        return 0.0
    if method == "ycb":
        d = np.sort(np.where(e > max_threshold, np.inf, e))
        accuracy = np.arange(1, d.size + 1, dtype=np.float64) / d.size
        return min(1.0, vocap(d, accuracy, max_threshold))
    if method == "dope":
        step = _threshold(delta_threshold, "delta_threshold")
        grid = np.arange(0.0, max_threshold, step)
        counts = accuracy_curve(e, grid)
        return float(np.trapezoid(counts, dx=step) / max_threshold)
    raise field_error(KosnetError, "method", "'ycb' or 'dope'", method)
