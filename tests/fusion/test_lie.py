"""Batched SE(3) maps against the scalar ones and gtsam.Pose3, including near 0 and near pi."""

import gtsam
import numpy as np
import pytest

from fusion.lie import (
    exp_se3_batch,
    inverse_batch,
    log_se3_batch,
    rot_z_batch,
    se3_right_jacobian_inv,
    so3_log_batch,
    so3_right_jacobian_inv,
)
from kosnet.geometry.se3 import exp_se3, log_se3, rot_z, so3_exp, so3_log


def _tangents(rng):
    xi = rng.normal(size=(40, 6))
    n = np.linalg.norm(xi[:, :3], axis=1, keepdims=True)
    xi[:, :3] *= np.minimum(1.0, 3.0 / n)  # |omega| < pi, where Log is unique
    xi[:5, :3] *= 1e-9  # near identity
    axis = rng.normal(size=(5, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    xi[5:10, :3] = axis * (np.pi - np.array([1e-3, 1e-5, 1e-7, 1e-9, 1e-11]))[:, None]  # near pi
    return xi


def test_exp_and_log_match_gtsam_and_scalar(rng):
    xi = _tangents(rng)
    T = exp_se3_batch(xi)
    for i in range(len(xi)):
        np.testing.assert_allclose(T[i], gtsam.Pose3.Expmap(xi[i]).matrix(), atol=1e-12)
        np.testing.assert_allclose(T[i], exp_se3(xi[i]), atol=1e-12)
    back = log_se3_batch(T)
    for i in range(len(xi)):
        np.testing.assert_allclose(back[i], log_se3(T[i]), atol=1e-6)
        np.testing.assert_allclose(back[i], gtsam.Pose3.Logmap(gtsam.Pose3(T[i])), atol=1e-6)
        np.testing.assert_allclose(exp_se3_batch(back[i]), T[i], atol=1e-9)


def test_so3_log_handles_identity_and_half_turns():
    R = np.stack([np.eye(3), np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0])])
    w = so3_log_batch(R)
    np.testing.assert_allclose(w[0], 0.0, atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(w[1:], axis=1), np.pi, atol=1e-9)


def test_inverse_and_rot_z(rng):
    T = exp_se3_batch(rng.normal(size=(10, 6)))
    np.testing.assert_allclose(inverse_batch(T) @ T, np.broadcast_to(np.eye(4), T.shape), atol=1e-12)
    a = rng.uniform(-7, 7, 5)
    for k in range(5):
        np.testing.assert_allclose(rot_z_batch(a)[k], rot_z(a[k]), atol=1e-15)


def _rotation_vectors():
    """Random (|w| < pi), near zero (across the Taylor switch at |w| = 1e-5) and near pi."""
    rng = np.random.default_rng(21)
    axes = rng.normal(size=(14, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = [0.3, 1.0, 2.0, 2.9]  # random
    angles += [0.0, 1e-12, 1e-8, 1e-6, 0.999e-5, 1.001e-5, 1e-3]  # near zero
    angles += [np.pi - 1e-3, np.pi - 1e-6, np.pi - 1e-9]  # near pi
    return axes * np.array(angles)[:, None]


OMEGAS = _rotation_vectors()
OMEGA_IDS = [f"theta={np.linalg.norm(w):.6g}" for w in OMEGAS]


@pytest.mark.parametrize("w", OMEGAS, ids=OMEGA_IDS)
def test_so3_right_jacobian_inv_is_the_inverse_of_gtsam_expmap_derivative(w):
    # GTSAM's Rot3.ExpmapDerivative is the right Jacobian: Exp(w + d) ~ Exp(w) Exp(J_r(w) d).
    J_r = np.asarray(gtsam.Rot3.ExpmapDerivative(w))
    Jinv = so3_right_jacobian_inv(w)
    # 2e-9: within 1e-9 of pi, 1 + cos(theta) in its coefficient cancels (7e-10 at pi - 1e-9).
    np.testing.assert_allclose(Jinv, np.linalg.inv(J_r), atol=2e-9)
    np.testing.assert_allclose(Jinv @ J_r, np.eye(3), atol=2e-9)


@pytest.mark.parametrize("w", OMEGAS, ids=OMEGA_IDS)
def test_se3_right_jacobian_inv_is_the_inverse_of_gtsam_expmap_derivative(w):
    v = np.random.default_rng(int(1e6 * np.linalg.norm(w)) % 2**32).normal(size=3)
    xi = np.concatenate([w, v])
    J_r = np.asarray(gtsam.Pose3.ExpmapDerivative(xi))
    Jinv = se3_right_jacobian_inv(xi)
    assert Jinv.shape == (6, 6)
    # 1e-7: it is GTSAM 4.3's Pose3.LogmapDerivative, whose series near pi is off by 5e-8 at pi - 1e-3
    # (ExpmapDerivative, inverted, is exact to 1e-15 there). Convention errors are O(0.1).
    np.testing.assert_allclose(Jinv, np.linalg.inv(J_r), atol=1e-7)
    np.testing.assert_allclose(Jinv[:3, :3], so3_right_jacobian_inv(w), atol=1e-7)  # [omega, v] order
    np.testing.assert_allclose(Jinv[:3, 3:], 0.0, atol=0.0)


def test_right_jacobian_inverses_match_central_differences_of_log():
    # Independent of GTSAM: d/dd Log(Exp(xi) Exp(d)) at d = 0, for tangents away from |w| = pi (where
    # Log wraps). Not near |w| = 1e-5 either: there kosnet's log_se3 is off by ~1e-11, 1e-6 in the
    # differences (1 - cos(theta) cancels in so3_left_jacobian).
    eps = 1e-6
    for w in list(OMEGAS[:6]) + [OMEGAS[10]]:
        xi = np.concatenate([w, [0.2, -0.5, 0.3]])
        N3, N6 = np.zeros((3, 3)), np.zeros((6, 6))
        for j in range(6):
            d = np.zeros(6)
            d[j] = eps
            N6[:, j] = (log_se3(exp_se3(xi) @ exp_se3(d)) - log_se3(exp_se3(xi) @ exp_se3(-d))) / (2 * eps)
            if j < 3:
                plus, minus = so3_log(so3_exp(w) @ so3_exp(d[:3])), so3_log(so3_exp(w) @ so3_exp(-d[:3]))
                N3[:, j] = (plus - minus) / (2 * eps)
        np.testing.assert_allclose(so3_right_jacobian_inv(w), N3, atol=1e-7)
        np.testing.assert_allclose(se3_right_jacobian_inv(xi), N6, atol=1e-7)
