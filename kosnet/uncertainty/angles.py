"""From a 6x6 pose information matrix to KOS angle standard deviations (paper III-C, DESIGN 5).

The information ``Lambda`` lives in the tangent of ``cam_from_obj`` in GTSAM's convention: xi = [omega,
v] (body-frame rotation in radians, body-frame translation in metres), right perturbation
``cam_from_obj @ Exp(xi)``. Its covariance is ``C = (Lambda + P)^-1`` with a weak prior ``P``
(:class:`PosePrior`), so that a direction the image says nothing about (a symmetry axis, a hidden
handle) gets a broad, finite spread instead of a singular matrix. The angles of the KOS map are
propagated to first order, ``var_k = J_k C J_k^T`` with ``J = kos_jacobian(cam_from_obj, camera, obj)``,
and every standard deviation is capped at that of a uniform distribution over the angle's range.

A declared continuous symmetry is made exact by projecting its generator out of ``Lambda`` before
the inversion: a mesh's facets and the rasteriser leak a little information about the rotation
about the symmetry axis that the real object does not have. The figures without that step are
returned too, under ``raw``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.linalg import cho_factor, cho_solve

from kosnet.errors import field_error
from kosnet.geometry.camera import CameraIntrinsics
from kosnet.geometry.kos import KOS_ROWS, kos_jacobian
from kosnet.geometry.se3 import exp_se3_batch, validate_pose
from kosnet.uncertainty.errors import UncertaintyError

__all__ = [
    "ANGLE_NAMES",
    "CIRCULAR_STD_CAP_RAD",
    "ELEVATION_STD_CAP_RAD",
    "STD_CAPS_RAD",
    "PosePrior",
    "DEFAULT_PRIOR",
    "validate_information",
    "symmetry_generators",
    "remove_symmetric_directions",
    "pose_covariance",
    "angle_stds",
    "angle_stds_from_covariance",
    "apply_singularity_caps",
]

ANGLE_NAMES = ("azimuth", "elevation", "inplane_x", "inplane_z")
"""The angle keys of :func:`angle_stds` (KOS rows 3 to 6)."""

CIRCULAR_STD_CAP_RAD = 2.0 * math.pi / math.sqrt(12.0)
"""Standard deviation of a uniform angle on the circle, 2 pi / sqrt(12) ~ 1.814 rad ~ 103.9 deg."""

ELEVATION_STD_CAP_RAD = math.pi / math.sqrt(12.0)
"""Standard deviation of a uniform elevation on [-pi/2, pi/2], pi / sqrt(12) ~ 0.907 rad ~ 52.0 deg."""

STD_CAPS_RAD = {
    "azimuth": CIRCULAR_STD_CAP_RAD,
    "elevation": ELEVATION_STD_CAP_RAD,
    "inplane_x": CIRCULAR_STD_CAP_RAD,
    "inplane_z": CIRCULAR_STD_CAP_RAD,
}
"""The largest standard deviation reported for each angle: a uniform distribution over its range."""

_ROWS = {name: KOS_ROWS.index(name) for name in ANGLE_NAMES}

# An angle is undefined when the vector it is measured from has an image-plane part shorter than
# this (unit vectors): azimuth and inplane_z at elevation +-90 deg, inplane_x with x on the ray.
# kos_jacobian floors its denominators at the same scale, so its rows are meaningless below it.
_UNDEFINED_BELOW = 1e-6

# Relative tolerances of the information checks (float32 renders summed in float64).
_SYMMETRY_RTOL = 1e-6
_PSD_RTOL = 1e-9


@dataclass(frozen=True)
class PosePrior:
    """A weak zero-mean Gaussian prior on the pose tangent, P = diag(1/sigma_rot^2 (x3), 1/sigma_m^2 (x3)).

    It only matters in directions where the image carries (almost) no information. The rotation
    default is moment-matched to a uniform angle: sigma_rot = 2 pi / sqrt(12) ~ 1.81 rad, so a
    rotation the image cannot see comes out with the spread of a uniform distribution (which is
    also the cap), not with a number that depends on an arbitrary prior width. One metre for
    translation is far wider than any object-scale ambiguity at table-top distances.

    Attributes:
        sigma_rot_rad: prior standard deviation of each body-frame rotation component, radians.
        sigma_m: prior standard deviation of each body-frame translation component, metres.
    """

    sigma_rot_rad: float = CIRCULAR_STD_CAP_RAD
    sigma_m: float = 1.0

    def __post_init__(self) -> None:
        for name in ("sigma_rot_rad", "sigma_m"):
            value = getattr(self, name)
            try:
                v = float(value)
            except (TypeError, ValueError):
                raise field_error(UncertaintyError, f"prior.{name}", "a finite number > 0", value) from None
            if not math.isfinite(v) or v <= 0.0:
                raise field_error(UncertaintyError, f"prior.{name}", "a finite number > 0", value)
            object.__setattr__(self, name, v)

    def information(self) -> np.ndarray:
        """(6, 6) diagonal prior information in the [omega, v] tangent."""
        return np.diag([self.sigma_rot_rad**-2] * 3 + [self.sigma_m**-2] * 3)


DEFAULT_PRIOR = PosePrior()


def _prior_matrix(prior: PosePrior | np.ndarray | None) -> np.ndarray:
    if prior is None:
        return DEFAULT_PRIOR.information()
    if isinstance(prior, PosePrior):
        return prior.information()
    P = validate_information(prior, "prior")
    if float(np.linalg.eigvalsh(P).min()) <= 0.0:
        raise field_error(
            UncertaintyError, "prior", "a positive-definite 6x6 information matrix", "a singular one"
        )
    return P


def validate_information(information: Any, field: str = "information") -> np.ndarray:
    """Check a 6x6 information matrix and return its symmetric float64 copy.

    Args:
        information: (6, 6) array, [omega, v] tangent (GTSAM order).
        field: name used in error messages.

    Raises:
        UncertaintyError: not 6x6, not finite, not symmetric, or with a clearly negative eigenvalue.
    """
    try:
        L = np.array(information, dtype=np.float64)
    except (TypeError, ValueError):
        raise field_error(UncertaintyError, field, "a 6x6 matrix of numbers", information) from None
    if L.shape != (6, 6):
        raise field_error(UncertaintyError, field, "a 6x6 matrix", f"shape {L.shape}")
    if not np.all(np.isfinite(L)):
        raise field_error(UncertaintyError, field, "finite entries", "NaN or inf")
    scale = float(np.max(np.abs(L))) if L.size else 0.0
    if float(np.max(np.abs(L - L.T))) > _SYMMETRY_RTOL * scale + 1e-300:
        raise field_error(
            UncertaintyError, field, "a symmetric matrix", f"max |L - L^T| = {np.max(np.abs(L - L.T)):.3g}"
        )
    L = 0.5 * (L + L.T)
    lo = float(np.linalg.eigvalsh(L).min())
    if lo < -_PSD_RTOL * max(scale, 1e-300) * 6.0:
        raise field_error(UncertaintyError, field, "a positive semi-definite matrix", f"eigenvalue {lo:.3g}")
    return L


def symmetry_generators(symmetry: Any) -> np.ndarray:
    """Tangent directions of an object's continuous symmetries, (K, 6) in [omega, v] order.

    The rotation about a unit axis ``a`` through the point ``o`` (object frame) moves a body point p by
    d p = a x (p - o) per radian, which is the right perturbation xi = [a, o x a].
    For the KOS case (z through O) that is e_2: tangent component 2.
    """
    rows = []
    for ax in getattr(symmetry, "continuous_axes", ()) or ():
        a = np.asarray(ax["axis"], dtype=np.float64).reshape(3)
        a = a / np.linalg.norm(a)
        o = np.asarray(ax.get("offset", np.zeros(3)), dtype=np.float64).reshape(3)
        rows.append(np.concatenate([a, np.cross(o, a)]))
    return np.asarray(rows, dtype=np.float64).reshape(-1, 6)


def remove_symmetric_directions(information: np.ndarray, symmetry: Any) -> np.ndarray:
    """Project the continuous-symmetry generators out of ``information``.

    With G the generators and Q an orthonormal basis of their span, returns (I - Q Q^T) L (I - Q Q^T).
    For a z axis through O this zeroes row and column 2. It is the information of the image Jacobian
    J (I - Q Q^T), the Jacobian closest to the rendered one that has the declared symmetry exactly
    (J g = 0): the leak of the mesh's facets is removed, the rest is kept.

    Args:
        information: (6, 6) [omega, v] information.
        symmetry: a :class:`~kosnet.objects.Symmetry` (or anything with ``continuous_axes``).

    Returns:
        (6, 6) information with ``L @ g == 0`` for every generator g.
    """
    L = validate_information(information)
    P = _symmetry_projector(symmetry)
    if P is None:
        return L
    out = P @ L @ P
    return 0.5 * (out + out.T)


def _symmetry_projector(symmetry: Any) -> np.ndarray | None:
    """I - Q Q^T, Q an orthonormal basis of the continuous-symmetry generators; None without any."""
    G = symmetry_generators(symmetry)
    if len(G) == 0:
        return None
    Q, _ = np.linalg.qr(G.T)
    return np.eye(6) - Q @ Q.T


def pose_covariance(
    information: Any, obj: Any = None, *, prior: PosePrior | np.ndarray | None = None, symmetry: bool = True
) -> np.ndarray:
    """The 6x6 pose covariance (Lambda + P)^-1, [omega, v] tangent of ``cam_from_obj`` (GTSAM order).

    Args:
        information: (6, 6) raw information from :func:`~kosnet.uncertainty.pose_information`.
        obj: the object (for its declared symmetry); None: no symmetry step.
        prior: :class:`PosePrior` or a (6, 6) positive-definite information; None: :data:`DEFAULT_PRIOR`.
        symmetry: apply the declared continuous symmetry (project its generator out first).

    Returns:
        (6, 6) symmetric positive-definite covariance; units rad^2, rad m, m^2.
    """
    L = validate_information(information)
    if symmetry and obj is not None:
        L = remove_symmetric_directions(L, getattr(obj, "symmetry", None))
    A = L + _prior_matrix(prior)
    # A is positive definite (prior > 0) but its diagonal may span 1e12 (rad vs m, seen vs hidden
    # directions): equilibrate it with its diagonal before the Cholesky solve.
    d = 1.0 / np.sqrt(np.diag(A))
    C = d[:, None] * cho_solve(cho_factor(A * np.outer(d, d)), np.eye(6)) * d[None, :]
    return 0.5 * (C + C.T)


def _defined_measure(cam_from_obj: np.ndarray) -> dict[str, float]:
    """Length of the image-plane part of the vector each angle is measured from (1: well defined)."""
    v = _viewing_ray(cam_from_obj)
    cos_el = math.hypot(v[0], v[1])
    return {
        "azimuth": cos_el,
        "elevation": 1.0,
        "inplane_x": math.sqrt(max(0.0, 1.0 - v[0] * v[0])),
        "inplane_z": cos_el,
    }


def apply_singularity_caps(stds: dict[str, float], cam_from_obj: np.ndarray) -> dict[str, float]:
    """Cap each std at its uniform value, and set it to the cap where the angle is undefined.

    Azimuth and inplane_z are undefined at elevation +-90 deg, inplane_x when the object's x axis lies on
    the viewing ray; there any value is as good as any other, so the spread is that of a uniform.
    """
    T = validate_pose(cam_from_obj, "cam_from_obj")
    measure = _defined_measure(T)
    out = {}
    for name in ANGLE_NAMES:
        cap = STD_CAPS_RAD[name]
        value = float(stds[name])
        if not math.isfinite(value) or measure[name] < _UNDEFINED_BELOW:
            value = cap
        out[name] = min(max(value, 0.0), cap)
    return out


def angle_stds_from_covariance(
    covariance: np.ndarray, cam_from_obj: np.ndarray, camera: CameraIntrinsics, obj: Any
) -> dict[str, float]:
    """First-order angle standard deviations sqrt(diag(J_kos C J_kos^T)), capped (radians)."""
    J = kos_jacobian(cam_from_obj, camera, obj)
    C = np.asarray(covariance, dtype=np.float64)
    stds = {}
    for name in ANGLE_NAMES:
        row = J[_ROWS[name]]
        stds[name] = math.sqrt(max(float(row @ C @ row), 0.0))
    # Near a pole the elevation folds over at +-90 deg (its maximum), where its first-order row
    # vanishes: within 30 deg of one its spread is taken through the exact map (_pole_elevation_std).
    T = validate_pose(cam_from_obj, "cam_from_obj")
    if abs(_viewing_ray(T)[2]) > math.cos(math.radians(30.0)):
        stds["elevation"] = _pole_elevation_std(C, T, getattr(obj, "symmetry", None))
    return apply_singularity_caps(stds, T)


def _viewing_ray(cam_from_obj: np.ndarray) -> np.ndarray:
    """The unit vector from the object's origin to the camera, in the object frame."""
    t = cam_from_obj[:3, 3]
    return -cam_from_obj[:3, :3].T @ (t / np.linalg.norm(t))


_POLE_DRAWS = 4096
"""Fixed standard-normal draws (antithetic pairs, seed 0) for :func:`_pole_elevation_std`: the same labels
on every run; the RMS they give is within about 1% of its limit."""


def _pole_elevation_std(covariance: np.ndarray, cam_from_obj: np.ndarray, symmetry: Any = None) -> float:
    """The elevation's RMS error under ``covariance`` (the [omega, v] tangent of ``cam_from_obj``),
    through the exact map: the elevation of the viewing ray of ``T Exp(xi)`` for fixed normal draws of
    xi. Near a pole the first-order spread fails (0 at the pole itself, where the elevation is at its
    maximum and falls whichever way the ray tilts).

    The declared continuous symmetries' directions are projected out of the covariance first: a turn
    about the axis moves no ray, but the weak prior's pi rad there, drawn together with the small
    tilts, would spin them round (the exponential map couples the components), and a plate's labels
    came out 10x too wide that way between 60 and 90 degrees of elevation.
    """
    C = np.asarray(covariance, dtype=np.float64)
    P = _symmetry_projector(symmetry)
    if P is not None:
        C = P @ C @ P
    lam, vec = np.linalg.eigh(0.5 * (C + C.T))
    half = np.random.default_rng(0).standard_normal((_POLE_DRAWS // 2, 6))
    xi = np.concatenate([half, -half]) @ (vec * np.sqrt(np.maximum(lam, 0.0))).T  # (N, 6) ~ N(0, C)
    moved = cam_from_obj @ exp_se3_batch(xi)  # T Exp(xi), (N, 4, 4)
    t = moved[:, :3, 3]
    rays = -np.einsum("nji,nj->ni", moved[:, :3, :3], t / np.linalg.norm(t, axis=1, keepdims=True))
    el = np.arcsin(np.clip(rays[:, 2], -1.0, 1.0))
    el0 = math.asin(float(np.clip(_viewing_ray(cam_from_obj)[2], -1.0, 1.0)))
    return math.sqrt(float(np.mean((el - el0) ** 2)))


def angle_stds(
    information: Any,
    cam_from_obj: np.ndarray,
    camera: CameraIntrinsics,
    obj: Any,
    *,
    prior: PosePrior | np.ndarray | None = None,
) -> dict[str, Any]:
    """Standard deviations of the KOS angles from a pose information matrix (DESIGN section 5).

    ``std_k = sqrt(diag(J_kos (Lambda_s + P)^-1 J_kos^T))_k`` for the rows azimuth, elevation, inplane_x
    and inplane_z of :func:`~kosnet.geometry.kos_jacobian`, where Lambda_s is ``information`` with the
    object's declared continuous symmetry projected out (:func:`remove_symmetric_directions`) and P
    the weak prior. Within 30 degrees of a pole the elevation's spread is the RMS through the exact
    map instead (it folds over at +-90 deg, where its first-order row vanishes). Each value is capped
    at :data:`STD_CAPS_RAD` (a uniform over the angle's range) and
    set to the cap where the angle is undefined (azimuth and inplane_z at elevation +-90 deg,
    inplane_x with the x axis on the viewing ray).

    Args:
        information: (6, 6) raw information, [omega, v] tangent of ``cam_from_obj``.
        cam_from_obj: (4, 4) pose at which the information was rendered, metres.
        camera: the intrinsics (the angle rows do not depend on them; the KOS map needs them).
        obj: the :class:`~kosnet.objects.ObjectModel` (bounding radius, north point, symmetry).
        prior: :class:`PosePrior` or (6, 6) information; None: :data:`DEFAULT_PRIOR`.

    Returns:
        ``{"azimuth", "elevation", "inplane_x", "inplane_z": float radians, "raw": {same four keys}}``;
        ``raw`` skips the symmetry step (the finite-difference figures as rendered).

    Example:
        >>> import numpy as np
        >>> from kosnet.geometry import CameraIntrinsics
        >>> from kosnet.objects import load_object
        >>> T = np.eye(4); T[:3, :3] = [[0, 1, 0], [0, 0, -1], [-1, 0, 0]]; T[2, 3] = 0.5
        >>> cam = CameraIntrinsics(154.0, 154.0, 63.5, 63.5, 128, 128)
        >>> s = angle_stds(np.eye(6) * 1e4, T, cam, load_object("can"))
        >>> round(float(np.degrees(s["azimuth"])), 1), round(float(np.degrees(s["raw"]["azimuth"])), 2)
        (103.9, 1.28)
    """
    L = validate_information(information)
    T = validate_pose(cam_from_obj, "cam_from_obj")
    raw = angle_stds_from_covariance(pose_covariance(L, None, prior=prior), T, camera, obj)
    if symmetry_generators(getattr(obj, "symmetry", None)).size:
        sym = angle_stds_from_covariance(pose_covariance(L, obj, prior=prior), T, camera, obj)
    else:
        sym = dict(raw)
    return {**sym, "raw": raw}
