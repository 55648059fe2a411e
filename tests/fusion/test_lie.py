"""Batched SE(3) maps against the scalar ones and gtsam.Pose3, including near 0 and near pi."""

import gtsam
import numpy as np

from fusion.lie import exp_se3_batch, inverse_batch, log_se3_batch, rot_z_batch, so3_log_batch
from kosnet.geometry.se3 import exp_se3, log_se3, rot_z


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
