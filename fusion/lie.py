"""Batched SE(3) / SO(3) maps in GTSAM's conventions (vectorised over leading axes).

The scalar versions live in :mod:`kosnet.geometry.se3`; these do the same for arrays of poses
(``(..., 4, 4)``) and tangents (``(..., 6)``, ``[omega, v]``, right perturbation), so that fusion can
score hundreds of pose hypotheses in one numpy pass. Tests pin them against the scalar functions and
``gtsam.Pose3``.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "skew_batch",
    "so3_exp_batch",
    "so3_log_batch",
    "exp_se3_batch",
    "log_se3_batch",
    "inverse_batch",
    "rot_z_batch",
    "so3_right_jacobian_inv",
    "se3_right_jacobian_inv",
]


def skew_batch(w: np.ndarray) -> np.ndarray:
    """(..., 3) -> (..., 3, 3) cross-product matrices."""
    w = np.asarray(w, dtype=np.float64)
    out = np.zeros(w.shape[:-1] + (3, 3))
    out[..., 0, 1] = -w[..., 2]
    out[..., 0, 2] = w[..., 1]
    out[..., 1, 0] = w[..., 2]
    out[..., 1, 2] = -w[..., 0]
    out[..., 2, 0] = -w[..., 1]
    out[..., 2, 1] = w[..., 0]
    return out


def _exp_coeffs(theta2: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """sin(t)/t, (1 - cos t)/t^2, (t - sin t)/t^3 with Taylor series near zero."""
    small = theta2 < 1e-10
    t2 = np.where(small, 1.0, theta2)
    theta = np.sqrt(t2)
    a = np.where(small, 1.0 - theta2 / 6.0, np.sin(theta) / theta)
    b = np.where(small, 0.5 - theta2 / 24.0, (1.0 - np.cos(theta)) / t2)
    c = np.where(small, 1.0 / 6.0 - theta2 / 120.0, (theta - np.sin(theta)) / (t2 * theta))
    return a, b, c


def so3_exp_batch(w: np.ndarray) -> np.ndarray:
    """(..., 3) rotation vectors -> (..., 3, 3) rotation matrices (Rodrigues)."""
    w = np.asarray(w, dtype=np.float64)
    theta2 = np.sum(w * w, axis=-1)
    a, b, _ = _exp_coeffs(theta2)
    W = skew_batch(w)
    return np.eye(3) + a[..., None, None] * W + b[..., None, None] * (W @ W)


def _left_jacobian(w: np.ndarray) -> np.ndarray:
    theta2 = np.sum(w * w, axis=-1)
    _, b, c = _exp_coeffs(theta2)
    W = skew_batch(w)
    return np.eye(3) + b[..., None, None] * W + c[..., None, None] * (W @ W)


def so3_log_batch(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations -> (..., 3) rotation vectors with |w| <= pi (robust near 0 and pi)."""
    R = np.asarray(R, dtype=np.float64)
    cos_theta = np.clip((np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    vee = np.stack(
        [R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1
    )
    theta = np.arccos(cos_theta)
    sin_theta = np.sin(theta)
    near_zero = cos_theta > 1.0 - 1e-10
    near_pi = cos_theta < -1.0 + 1e-6
    s2 = np.sum(vee * vee, axis=-1) / 4.0
    scale = np.where(near_zero | near_pi, 0.5, theta / (2.0 * np.where(near_zero | near_pi, 1.0, sin_theta)))
    scale = np.where(near_zero, 0.5 * (1.0 + s2 / 6.0), scale)
    out = vee * scale[..., None]
    if np.any(near_pi):
        # Axis from the symmetric part (R ~ 2 a a^T - I near pi), sign from the skew part.
        idx = np.nonzero(near_pi)
        Rp = R[idx]
        vp = vee[idx]
        th = np.pi - np.arcsin(np.minimum(1.0, 0.5 * np.sqrt(np.sum(vp * vp, axis=-1))))
        one_minus_cos = (1.0 - np.cos(th))[:, None, None]
        # (R + R^T) / 2 = I + (1 - cos theta) (a a^T - I).
        B = ((Rp + np.swapaxes(Rp, -1, -2)) / 2.0 - np.eye(3)) / one_minus_cos + np.eye(3)
        k = np.argmax(np.diagonal(B, axis1=-2, axis2=-1), axis=-1)
        axis = B[np.arange(len(k)), :, k] / np.sqrt(np.maximum(B[np.arange(len(k)), k, k], 1e-300))[:, None]
        flip = np.sum(axis * vp, axis=-1) < 0.0
        axis = np.where(flip[:, None], -axis, axis)
        axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
        out[idx] = axis * th[:, None]
    return out


def exp_se3_batch(xi: np.ndarray) -> np.ndarray:
    """(..., 6) tangents [omega, v] -> (..., 4, 4) poses Exp(xi) (``gtsam.Pose3.Expmap``)."""
    xi = np.asarray(xi, dtype=np.float64)
    T = np.zeros(xi.shape[:-1] + (4, 4))
    T[..., :3, :3] = so3_exp_batch(xi[..., :3])
    T[..., :3, 3] = np.einsum("...ij,...j->...i", _left_jacobian(xi[..., :3]), xi[..., 3:])
    T[..., 3, 3] = 1.0
    return T


def log_se3_batch(T: np.ndarray) -> np.ndarray:
    """(..., 4, 4) poses -> (..., 6) tangents with exp_se3(xi) == T (``gtsam.Pose3.Logmap``)."""
    T = np.asarray(T, dtype=np.float64)
    w = so3_log_batch(T[..., :3, :3])
    v = np.linalg.solve(_left_jacobian(w), T[..., :3, 3, None])[..., 0]
    return np.concatenate([w, v], axis=-1)


def inverse_batch(T: np.ndarray) -> np.ndarray:
    """(..., 4, 4) rigid transforms -> their inverses."""
    T = np.asarray(T, dtype=np.float64)
    out = np.zeros_like(T)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def rot_z_batch(angles_rad: np.ndarray) -> np.ndarray:
    """(K,) angles -> (K, 4, 4) rotations about z."""
    a = np.asarray(angles_rad, dtype=np.float64)
    T = np.zeros(a.shape + (4, 4))
    c, s = np.cos(a), np.sin(a)
    T[..., 0, 0] = c
    T[..., 0, 1] = -s
    T[..., 1, 0] = s
    T[..., 1, 1] = c
    T[..., 2, 2] = 1.0
    T[..., 3, 3] = 1.0
    return T


def so3_right_jacobian_inv(w: np.ndarray) -> np.ndarray:
    """J_r^-1(w) (3x3): Log(Exp(w) Exp(dw)) ~ w + J_r^-1(w) dw."""
    w = np.asarray(w, dtype=np.float64).reshape(3)
    theta2 = float(w @ w)
    W = skew_batch(w)
    if theta2 < 1e-10:
        return np.eye(3) + 0.5 * W + (W @ W) / 12.0
    theta = np.sqrt(theta2)
    coef = 1.0 / theta2 - (1.0 + np.cos(theta)) / (2.0 * theta * np.sin(theta))
    return np.eye(3) + 0.5 * W + coef * (W @ W)


def se3_right_jacobian_inv(xi: np.ndarray) -> np.ndarray:
    """J_r^-1(xi) (6x6) of SE(3), GTSAM's ``Pose3.LogmapDerivative``: Log(Exp(xi) Exp(d)) ~ xi + J d."""
    import gtsam  # local: keep this module importable without GTSAM for pure numpy users

    return np.asarray(gtsam.Pose3.LogmapDerivative(np.asarray(xi, dtype=np.float64).reshape(6)))
