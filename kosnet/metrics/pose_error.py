"""Pose errors as small pure functions (bop_toolkit ``pose_error.py`` style): ADD, ADI, rotation and
translation errors. Poses are 4x4 ``cam_from_obj`` (or any a_from_obj, the same frame for both) in
metres; points are (N, 3) model points in the object frame, metres.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any, Protocol, runtime_checkable

import numpy as np
from scipy.spatial import cKDTree

from kosnet.errors import KosnetError, field_error

__all__ = ["SymmetryLike", "add", "adi", "rotation_error", "translation_error", "geodesic_angle"]


@runtime_checkable
class SymmetryLike(Protocol):
    """BOP-style symmetry metadata, as :class:`kosnet.objects.Symmetry` has it.

    Attributes:
        continuous_axes: ``{"axis": (3,), "offset": (3,)}`` entries (object frame): any rotation about
            ``axis`` leaves the object unchanged.
        discrete: (4, 4) object-frame transforms (identity excluded) that leave it unchanged; the full
            list, as in BOP's models_info (it is not closed into a group here).
    """

    continuous_axes: Sequence[Mapping[str, Any]]
    discrete: Sequence[Any]


def _matrix(value: Any, name: str, shapes: tuple[tuple[int, int], ...]) -> np.ndarray:
    try:
        M = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise field_error(KosnetError, name, "a numeric matrix", value) from None
    if M.shape not in shapes:
        wanted = " or ".join(f"{a}x{b}" for a, b in shapes)
        raise field_error(KosnetError, name, f"a {wanted} matrix", f"shape {M.shape}")
    if not np.all(np.isfinite(M)):
        raise field_error(KosnetError, name, "finite entries", M.tolist())
    return M


def _pose(value: Any, name: str) -> tuple[np.ndarray, np.ndarray]:
    T = _matrix(value, name, ((4, 4),))
    return T[:3, :3], T[:3, 3]


def _points(points: Any) -> np.ndarray:
    try:
        P = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError):
        raise field_error(KosnetError, "points", "an (N, 3) array", points) from None
    if P.ndim != 2 or P.shape[1] != 3 or P.shape[0] < 1:
        raise field_error(KosnetError, "points", "an (N, 3) array with N >= 1", f"shape {P.shape}")
    if not np.all(np.isfinite(P)):
        raise field_error(KosnetError, "points", "finite coordinates", "non-finite values")
    return P


def _transform(R: np.ndarray, t: np.ndarray, P: np.ndarray) -> np.ndarray:
    return P @ R.T + t


def add(pose_est: Any, pose_gt: Any, points: Any) -> float:
    """ADD: the mean distance between model points under the two poses (Hinterstoisser et al. 2012).

    e = mean_i || (R_est p_i + t_est) - (R_gt p_i + t_gt) ||

    Args:
        pose_est, pose_gt: (4, 4) poses, metres.
        points: (N, 3) model points, object frame, metres.

    Returns:
        The error in metres.

    Example:
        >>> import numpy as np
        >>> T = np.eye(4); T[:3, 3] = [0.03, 0.0, 0.04]
        >>> round(add(T, np.eye(4), np.random.default_rng(0).normal(size=(10, 3))), 12)
        0.05
    """
    Re, te = _pose(pose_est, "pose_est")
    Rg, tg = _pose(pose_gt, "pose_gt")
    P = _points(points)
    return float(np.mean(np.linalg.norm(_transform(Re, te, P) - _transform(Rg, tg, P), axis=1)))


def adi(pose_est: Any, pose_gt: Any, points: Any) -> float:
    """ADI (ADD-S): for each ground-truth-posed point, the distance to the nearest estimate-posed
    point, averaged (bop_toolkit's ``adi``; a KD-tree over the estimate-posed points).

    e = mean_i min_j || (R_gt p_i + t_gt) - (R_est p_j + t_est) ||

    Args:
        pose_est, pose_gt: (4, 4) poses, metres.
        points: (N, 3) model points, object frame, metres.

    Returns:
        The error in metres; 0 for any pose that maps the point set onto itself.
    """
    Re, te = _pose(pose_est, "pose_est")
    Rg, tg = _pose(pose_gt, "pose_gt")
    P = _points(points)
    tree = cKDTree(_transform(Re, te, P))
    dists, _ = tree.query(_transform(Rg, tg, P), k=1)
    return float(np.mean(dists))


def translation_error(t_est: Any, t_gt: Any) -> float:
    """|| t_est - t_gt || in metres; accepts (3,) translations or (4, 4) poses."""
    return float(np.linalg.norm(_translation(t_est, "t_est") - _translation(t_gt, "t_gt")))


def _translation(value: Any, name: str) -> np.ndarray:
    if np.shape(value) == (4, 4):
        return _matrix(value, name, ((4, 4),))[:3, 3]
    return _vector(value, name)


def _vector(value: Any, name: str) -> np.ndarray:
    try:
        v = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise field_error(KosnetError, name, "a 3-vector", value) from None
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise field_error(KosnetError, name, "a finite 3-vector", value)
    return v


def geodesic_angle(Ra: np.ndarray, Rb: np.ndarray) -> float:
    """The angle in [0, pi] of Ra^T Rb, accurate near 0 and near pi (atan2 of sine and cosine)."""
    R = np.asarray(Ra).T @ np.asarray(Rb)
    c = 0.5 * (float(np.trace(R)) - 1.0)
    s = 0.5 * math.sqrt((R[2, 1] - R[1, 2]) ** 2 + (R[0, 2] - R[2, 0]) ** 2 + (R[1, 0] - R[0, 1]) ** 2)
    return math.atan2(s, c)


def _vector_angle(u: np.ndarray, v: np.ndarray) -> float:
    return math.atan2(float(np.linalg.norm(np.cross(u, v))), float(u @ v))


def _rotation(value: Any, name: str) -> np.ndarray:
    return _matrix(value, name, ((3, 3), (4, 4)))[:3, :3]


def rotation_error(R_est: Any, R_gt: Any, symmetry: SymmetryLike | None = None) -> float:
    """Rotation error in radians, in [0, pi], optionally modulo the object's symmetry.

    - No symmetry: the geodesic angle of R_est^T R_gt.
    - Discrete symmetries S (object frame): min over S in {I} + discrete of angle(R_est, R_gt S).
    - One continuous axis a (object frame, normalised; its offset does not matter for rotation): the
      angle between the axis directions, min over S of angle(R_est a, R_gt S a), so that a flip
      symmetry (S a = -a) is honoured.
    - Two or more non-parallel continuous axes (a sphere): 0.

    Args:
        R_est, R_gt: (3, 3) rotations, or (4, 4) poses (their rotation blocks).
        symmetry: anything with ``continuous_axes`` and ``discrete`` (:class:`SymmetryLike`).

    Example:
        >>> import numpy as np
        >>> Rz = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
        >>> round(float(np.degrees(rotation_error(Rz, np.eye(3)))), 6)
        90.0
    """
    Re = _rotation(R_est, "R_est")
    Rg = _rotation(R_gt, "R_gt")
    if symmetry is None:
        return geodesic_angle(Re, Rg)
    syms = [np.eye(3)] + [_rotation(T, f"symmetry.discrete[{i}]") for i, T in enumerate(symmetry.discrete)]
    axes: list[np.ndarray] = []
    for i, entry in enumerate(symmetry.continuous_axes):
        a = _vector(entry["axis"], f"symmetry.continuous_axes[{i}].axis")
        n = float(np.linalg.norm(a))
        if n < 1e-12:
            raise field_error(
                KosnetError, f"symmetry.continuous_axes[{i}].axis", "a non-zero axis", a.tolist()
            )
        a = a / n
        if all(np.linalg.norm(np.cross(a, b)) > 1e-9 for b in axes):
            axes.append(a)
    if len(axes) >= 2:
        return 0.0
    if axes:
        a = axes[0]
        ea = Re @ a
        return min(_vector_angle(ea, Rg @ (S @ a)) for S in syms)
    return min(geodesic_angle(Re, Rg @ S) for S in syms)
