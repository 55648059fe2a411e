"""Pose-estimation metrics as pure numpy functions (bop_toolkit style, no I/O).

ADD / ADI errors, the YCB-Video / PoseCNN AUC (and DOPE's variant), symmetry-aware rotation error,
and calibration of angle histograms. PNG plots live in :mod:`kosnet.metrics.plots`, which needs
matplotlib and is imported only when used.

Example:
    >>> import numpy as np
    >>> from kosnet.metrics import add, auc
    >>> T = np.eye(4); T[:3, 3] = [0.0, 0.0, 0.02]
    >>> add(T, np.eye(4), np.zeros((1, 3)))
    0.02
    >>> auc([0.0, np.inf])
    0.5
"""

from kosnet.metrics.auc import accuracy_curve, auc, vocap
from kosnet.metrics.calibration import (
    NLL_FLOOR,
    ReliabilityDiagram,
    angle_to_bin,
    coverage,
    coverage_curve,
    credible_set,
    credible_set_contains,
    histogram_nll,
    reliability_diagram,
)
from kosnet.metrics.pose_error import (
    SymmetryLike,
    add,
    adi,
    geodesic_angle,
    rotation_error,
    translation_error,
)

__all__ = [
    "add",
    "adi",
    "auc",
    "vocap",
    "accuracy_curve",
    "rotation_error",
    "translation_error",
    "geodesic_angle",
    "SymmetryLike",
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
