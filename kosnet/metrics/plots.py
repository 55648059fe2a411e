"""PNG plots of the metrics (matplotlib, Agg canvas; imported only when used).

Nothing here touches pyplot or the global backend: each function builds a ``Figure`` on an Agg
canvas and writes the PNG atomically.
"""

from __future__ import annotations

import io
import math
import os
from collections.abc import Mapping
from typing import Any

import numpy as np

from kosnet.metrics.auc import accuracy_curve, auc
from kosnet.metrics.calibration import ReliabilityDiagram
from kosnet.schema.jsonio import write_bytes_atomic

__all__ = ["plot_accuracy_curves", "plot_reliability", "plot_histogram"]


def _figure(width_in: float = 5.0, height_in: float = 4.0) -> Any:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width_in, height_in), dpi=100)
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Any, path: str | os.PathLike[str]) -> None:
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    write_bytes_atomic(path, buf.getvalue())


def plot_accuracy_curves(
    errors_by_name: Mapping[str, Any],
    path: str | os.PathLike[str],
    *,
    max_threshold: float = 0.1,
    metric: str = "ADD",
) -> None:
    """Accuracy versus error threshold, one curve per object (paper Fig. 4), AUC in the legend.

    Args:
        errors_by_name: object name -> (N,) errors in metres (inf for failures).
        path: the PNG file to write.
        max_threshold: the x range, metres.
        metric: the axis label (``"ADD"``, ``"ADI"``).
    """
    fig = _figure()
    ax = fig.add_subplot(1, 1, 1)
    grid = np.linspace(0.0, max_threshold, 201)
    for name, errors in errors_by_name.items():
        score = auc(errors, max_threshold)
        ax.plot(grid * 100.0, accuracy_curve(errors, grid), label=f"{name} (AUC {score:.3f})")
    ax.set_xlabel(f"{metric} threshold (cm)")
    ax.set_ylabel("accuracy")
    ax.set_xlim(0.0, max_threshold * 100.0)
    ax.set_ylim(0.0, 1.0)
    ax.grid(True, alpha=0.3)
    if errors_by_name:
        ax.legend(loc="lower right")
    fig.tight_layout()
    _save(fig, path)


def plot_reliability(diagram: ReliabilityDiagram, path: str | os.PathLike[str], *, title: str = "") -> None:
    """A reliability diagram: accuracy per confidence bin against the diagonal, ECE in the title."""
    fig = _figure()
    ax = fig.add_subplot(1, 1, 1)
    centers = 0.5 * (diagram.edges[:-1] + diagram.edges[1:])
    width = float(diagram.edges[1] - diagram.edges[0])
    used = diagram.counts > 0
    ax.bar(centers[used], diagram.accuracy[used], width=width * 0.9, alpha=0.7, label="accuracy")
    ax.plot([0.0, 1.0], [0.0, 1.0], "k--", linewidth=1.0, label="calibrated")
    ax.set_xlabel("confidence")
    ax.set_ylabel("accuracy")
    ax.set_xlim(0.0, 1.0)
    ax.set_ylim(0.0, 1.0)
    ax.set_title(f"{title} ECE {diagram.ece:.3f}".strip())
    ax.legend(loc="upper left")
    fig.tight_layout()
    _save(fig, path)


def plot_histogram(
    hist: Any,
    path: str | os.PathLike[str],
    *,
    circular: bool = True,
    lo: float | None = None,
    hi: float | None = None,
    true_angle: float | None = None,
    title: str = "",
) -> None:
    """An angle histogram (normalised to probabilities), degrees on the x axis, the truth as a line."""
    h = np.asarray(hist, dtype=np.float64).reshape(-1)
    lo = (0.0 if circular else -math.pi / 2.0) if lo is None else lo
    hi = (2.0 * math.pi if circular else math.pi / 2.0) if hi is None else hi
    p = h / h.sum() if h.sum() > 0 else h
    width = (hi - lo) / h.size
    centers = lo + (np.arange(h.size) + 0.5) * width
    fig = _figure(6.0, 3.0)
    ax = fig.add_subplot(1, 1, 1)
    ax.bar(np.degrees(centers), p, width=math.degrees(width) * 0.95)
    if true_angle is not None:
        ax.axvline(math.degrees(true_angle), color="r", linewidth=1.5, label="truth")
        ax.legend(loc="upper right")
    ax.set_xlabel("angle (deg)")
    ax.set_ylabel("probability")
    ax.set_xlim(math.degrees(lo), math.degrees(hi))
    if title:
        ax.set_title(title)
    fig.tight_layout()
    _save(fig, path)
