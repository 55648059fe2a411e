"""SE(3) and SO(3) in GTSAM's conventions.

Tangent vectors are ``xi = [omega (3), v (3)]`` (rotation first) and perturbations act on the right:
``retract(T, xi) = T @ exp_se3(xi)``, exactly ``gtsam.Pose3.retract`` / ``gtsam.Pose3.Expmap``.
Every 6x6 covariance or information matrix in this project lives in this tangent space.
"""

from __future__ import annotations

import math

import numpy as np

from kosnet.errors import PoseError, field_error

__all__ = [
    "skew",
    "so3_exp",
    "so3_log",
    "so3_left_jacobian",
    "so3_right_jacobian",
    "exp_se3",
    "exp_se3_batch",
    "log_se3",
    "retract",
    "local",
    "adjoint",
    "inverse",
    "make_pose",
    "validate_pose",
    "rotation_angle",
    "rot_z",
]

_SMALL = 1e-8


def skew(w: np.ndarray) -> np.ndarray:
    """The 3x3 cross-product matrix [w]x, so that ``skew(a) @ b == np.cross(a, b)``."""
    x, y, z = (float(c) for c in np.asarray(w, dtype=np.float64).reshape(3))
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def so3_exp(w: np.ndarray) -> np.ndarray:
    """Rotation matrix exp([w]x) (Rodrigues), exact to machine precision near zero."""
    w = np.asarray(w, dtype=np.float64).reshape(3)
    theta2 = float(w @ w)
    W = skew(w)
    if theta2 < _SMALL**2:
        # Taylor series: sin(t)/t ~ 1 - t^2/6, (1 - cos t)/t^2 ~ 1/2 - t^2/24.
        a, b = 1.0 - theta2 / 6.0, 0.5 - theta2 / 24.0
    else:
        theta = math.sqrt(theta2)
        a, b = math.sin(theta) / theta, (1.0 - math.cos(theta)) / theta2
    return np.eye(3) + a * W + b * (W @ W)


def so3_log(R: np.ndarray) -> np.ndarray:
    """The rotation vector w with so3_exp(w) == R, |w| <= pi; robust near 0 and near pi."""
    R = np.asarray(R, dtype=np.float64).reshape(3, 3)
    cos_theta = max(-1.0, min(1.0, (np.trace(R) - 1.0) / 2.0))
    vee = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if cos_theta > 1.0 - 1e-10:
        # theta ~ 0: w ~ vee / 2 * (1 + theta^2 / 6).
        s2 = float(vee @ vee) / 4.0
        return 0.5 * vee * (1.0 + s2 / 6.0)
    if cos_theta < -1.0 + 1e-6:
        # theta ~ pi: read the axis from the symmetric part, R ~ 2 a a^T - I (+ small skew part).
        theta = math.pi - math.asin(min(1.0, 0.5 * math.sqrt(float(vee @ vee))))
        # (R + R^T) / 2 = I + (1 - cos theta) (a a^T - I).
        B = ((R + R.T) / 2.0 - np.eye(3)) / (1.0 - math.cos(theta)) + np.eye(3)
        k = int(np.argmax(np.diag(B)))
        axis = B[:, k] / math.sqrt(max(B[k, k], 1e-300))
        if float(axis @ vee) < 0.0:
            axis = -axis
        axis /= np.linalg.norm(axis)
        return axis * theta
    theta = math.acos(cos_theta)
    return vee * (theta / (2.0 * math.sin(theta)))


def so3_left_jacobian(w: np.ndarray) -> np.ndarray:
    """J_l(w), with exp(w + dw) ~ exp(J_l dw) exp(w); also the V matrix of exp_se3."""
    w = np.asarray(w, dtype=np.float64).reshape(3)
    theta2 = float(w @ w)
    W = skew(w)
    if theta2 < 1e-10:
        b, c = 0.5 - theta2 / 24.0, 1.0 / 6.0 - theta2 / 120.0
    else:
        theta = math.sqrt(theta2)
        b = (1.0 - math.cos(theta)) / theta2
        c = (theta - math.sin(theta)) / (theta2 * theta)
    return np.eye(3) + b * W + c * (W @ W)


def so3_right_jacobian(w: np.ndarray) -> np.ndarray:
    """J_r(w) = J_l(-w), with exp(w + dw) ~ exp(w) exp(J_r dw) (GTSAM's ExpmapDerivative)."""
    return so3_left_jacobian(-np.asarray(w, dtype=np.float64))


def exp_se3(xi: np.ndarray) -> np.ndarray:
    """The 4x4 pose Exp(xi) for xi = [omega, v] (``gtsam.Pose3.Expmap``)."""
    xi = np.asarray(xi, dtype=np.float64).reshape(6)
    T = np.eye(4)
    T[:3, :3] = so3_exp(xi[:3])
    T[:3, 3] = so3_left_jacobian(xi[:3]) @ xi[3:]
    return T


def exp_se3_batch(xi: np.ndarray) -> np.ndarray:
    """(N, 4, 4) poses Exp(xi_n) for (N, 6) tangents xi = [omega, v]: :func:`exp_se3`, vectorised."""
    xi = np.asarray(xi, dtype=np.float64).reshape(-1, 6)
    w, v = xi[:, :3], xi[:, 3:]
    theta2 = np.einsum("ni,ni->n", w, w)
    small = theta2 < _SMALL**2
    theta = np.sqrt(np.where(small, 1.0, theta2))
    a = np.where(small, 1.0 - theta2 / 6.0, np.sin(theta) / theta)
    b = np.where(small, 0.5 - theta2 / 24.0, (1.0 - np.cos(theta)) / theta**2)
    c = np.where(small, 1.0 / 6.0 - theta2 / 120.0, (theta - np.sin(theta)) / theta**3)
    W = np.zeros((len(xi), 3, 3))
    W[:, 0, 1], W[:, 0, 2], W[:, 1, 2] = -w[:, 2], w[:, 1], -w[:, 0]
    W = W - W.transpose(0, 2, 1)
    W2 = W @ W
    T = np.zeros((len(xi), 4, 4))
    T[:, :3, :3] = np.eye(3) + a[:, None, None] * W + b[:, None, None] * W2
    V = np.eye(3) + b[:, None, None] * W + c[:, None, None] * W2  # so3_left_jacobian
    T[:, :3, 3] = np.einsum("nij,nj->ni", V, v)
    T[:, 3, 3] = 1.0
    return T


def log_se3(T: np.ndarray) -> np.ndarray:
    """xi = [omega, v] with exp_se3(xi) == T (``gtsam.Pose3.Logmap``)."""
    T = np.asarray(T, dtype=np.float64)
    w = so3_log(T[:3, :3])
    v = np.linalg.solve(so3_left_jacobian(w), T[:3, 3])
    return np.concatenate([w, v])


def inverse(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4x4 transform (b_from_a from a_from_b)."""
    T = np.asarray(T, dtype=np.float64)
    out = np.eye(4)
    R = T[:3, :3]
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ T[:3, 3]
    return out


def retract(T: np.ndarray, xi: np.ndarray) -> np.ndarray:
    """Right perturbation T * Exp(xi) (``gtsam.Pose3.retract``)."""
    return np.asarray(T, dtype=np.float64) @ exp_se3(xi)


def local(T0: np.ndarray, T1: np.ndarray) -> np.ndarray:
    """xi with retract(T0, xi) == T1: Log(T0^-1 T1) (``gtsam.Pose3.localCoordinates``)."""
    return log_se3(inverse(T0) @ np.asarray(T1, dtype=np.float64))


def adjoint(T: np.ndarray) -> np.ndarray:
    """The 6x6 adjoint for [omega, v] tangents: T Exp(xi) = Exp(Ad_T xi) T (``gtsam.Pose3.AdjointMap``)."""
    T = np.asarray(T, dtype=np.float64)
    R, t = T[:3, :3], T[:3, 3]
    A = np.zeros((6, 6))
    A[:3, :3] = R
    A[3:, :3] = skew(t) @ R
    A[3:, 3:] = R
    return A


def make_pose(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Assemble a 4x4 pose from a 3x3 rotation and a 3-vector translation."""
    T = np.eye(4)
    T[:3, :3] = np.asarray(R, dtype=np.float64).reshape(3, 3)
    T[:3, 3] = np.asarray(t, dtype=np.float64).reshape(3)
    return T


def rot_z(angle_rad: float) -> np.ndarray:
    """4x4 rotation about z by ``angle_rad``."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    return T


def validate_pose(T: object, field: str = "pose", *, tol: float = 1e-6) -> np.ndarray:
    """Check that ``T`` is a finite rigid 4x4 transform and return it as float64.

    The rotation block is re-orthonormalised (nearest rotation) after the check, so that round-off
    in files does not accumulate.

    Raises:
        PoseError: naming ``field`` when T is not 4x4, not finite, not a rotation (|R^T R - I| > tol
            or det(R) < 0) or its last row is not [0, 0, 0, 1].
    """
    try:
        M = np.array(T, dtype=np.float64)
    except (TypeError, ValueError):
        raise field_error(PoseError, field, "a 4x4 array of numbers", T) from None
    if M.shape != (4, 4):
        raise field_error(PoseError, field, "a 4x4 matrix", f"shape {M.shape}")
    if not np.all(np.isfinite(M)):
        raise field_error(PoseError, field, "finite entries", M.tolist())
    if np.max(np.abs(M[3] - [0.0, 0.0, 0.0, 1.0])) > tol:
        raise field_error(PoseError, f"{field}[3]", "[0, 0, 0, 1]", M[3].tolist())
    R = M[:3, :3]
    err = float(np.max(np.abs(R.T @ R - np.eye(3))))
    if err > tol or np.linalg.det(R) <= 0.0:
        raise field_error(PoseError, field, "a rotation block (R^T R = I, det R = +1)", R.tolist())
    U, _, Vt = np.linalg.svd(R)
    M[:3, :3] = U @ Vt
    M[3] = [0.0, 0.0, 0.0, 1.0]
    return M


def rotation_angle(Ra: np.ndarray, Rb: np.ndarray) -> float:
    """Geodesic angle in radians between two rotation matrices."""
    c = (np.trace(np.asarray(Ra).T @ np.asarray(Rb)) - 1.0) / 2.0
    return float(math.acos(max(-1.0, min(1.0, c))))
