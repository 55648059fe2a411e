"""SE(3) helpers agree with gtsam.Pose3 (the reference for the tangent convention)."""

import gtsam
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from kosnet.errors import PoseError
from kosnet.geometry import se3

RNG = np.random.default_rng(1)
XIS = [RNG.normal(size=6) for _ in range(20)] + [
    np.zeros(6),
    np.array([1e-9, -2e-9, 3e-9, 0.1, 0.2, 0.3]),
    np.array([np.pi - 1e-7, 0.0, 0.0, 1.0, 0.0, 0.0]),
    np.array([0.0, (np.pi - 1e-11), 0.0, 0.0, 0.0, 1.0]),
    np.array([1.0, 1.0, 1.0, 0.0, 0.0, 0.0]) / np.sqrt(3) * (np.pi - 1e-5),
]


@pytest.mark.parametrize("xi", XIS)
def test_exp_log_adjoint_match_gtsam(xi):
    T = se3.exp_se3(xi)
    ref = gtsam.Pose3.Expmap(xi)
    np.testing.assert_allclose(T, ref.matrix(), atol=1e-12)
    np.testing.assert_allclose(se3.exp_se3(se3.log_se3(T)), T, atol=1e-12)
    np.testing.assert_allclose(se3.adjoint(T), ref.AdjointMap(), atol=1e-12)
    np.testing.assert_allclose(se3.inverse(T), ref.inverse().matrix(), atol=1e-12)


@pytest.mark.parametrize("xi", XIS[:20])
def test_log_matches_gtsam(xi):
    T = se3.exp_se3(xi)
    np.testing.assert_allclose(se3.log_se3(T), gtsam.Pose3.Logmap(gtsam.Pose3(T)), atol=1e-12)


def test_retract_and_local_match_gtsam():
    for _ in range(10):
        T = se3.exp_se3(RNG.normal(size=6))
        xi = RNG.normal(size=6) * 0.3
        P = gtsam.Pose3(T)
        np.testing.assert_allclose(se3.retract(T, xi), P.retract(xi).matrix(), atol=1e-12)
        T1 = se3.retract(T, xi)
        np.testing.assert_allclose(se3.local(T, T1), P.localCoordinates(gtsam.Pose3(T1)), atol=1e-10)


def test_adjoint_identity():
    T = se3.exp_se3(RNG.normal(size=6))
    xi = RNG.normal(size=6)
    np.testing.assert_allclose(T @ se3.exp_se3(xi), se3.exp_se3(se3.adjoint(T) @ xi) @ T, atol=1e-12)


def test_right_jacobian_matches_gtsam():
    for _ in range(5):
        w = RNG.normal(size=3)
        np.testing.assert_allclose(se3.so3_right_jacobian(w), gtsam.Rot3.ExpmapDerivative(w), atol=1e-12)


@pytest.mark.parametrize(
    "bad, fragment",
    [
        (np.eye(3), "4x4"),
        (np.full((4, 4), np.nan), "finite"),
        (np.diag([1.0, 1.0, 2.0, 1.0]), "rotation"),
        (np.diag([1.0, 1.0, -1.0, 1.0]), "rotation"),
        (np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1.0]]), "[0, 0, 0, 1]"),
        ("pose", "4x4"),
    ],
)
def test_validate_pose_rejects(bad, fragment):
    with pytest.raises(PoseError, match="my_pose") as info:
        se3.validate_pose(bad, "my_pose")
    assert fragment in str(info.value)


def test_validate_pose_returns_the_nearest_rotation_to_a_slightly_off_one():
    # A rotation with round-off of 3e-7 (within the 1e-6 tolerance, as a file with 7 digits gives) comes
    # back exactly orthonormal, with the translation and the rotation's own angle unchanged.
    R = Rotation.from_rotvec([0.3, -1.1, 0.7]).as_matrix()
    T = np.eye(4)
    T[:3, :3] = R + 3e-7 * np.array([[1.0, -1.0, 0.5], [0.2, 0.0, -0.7], [0.9, 0.4, 1.0]])
    T[:3, 3] = [0.1, -0.2, 0.8]
    M = se3.validate_pose(T, "pose")
    np.testing.assert_allclose(M[:3, :3].T @ M[:3, :3], np.eye(3), atol=1e-15)
    assert np.linalg.det(M[:3, :3]) == pytest.approx(1.0, abs=1e-15)
    np.testing.assert_allclose(M[:3, :3], R, atol=1e-6)
    np.testing.assert_array_equal(M[:3, 3], T[:3, 3])
    assert np.abs(T[:3, :3].T @ T[:3, :3] - np.eye(3)).max() > 1e-7  # the input really was off


def test_exp_se3_batch_matches_gtsam_pose3_expmap():
    rng = np.random.default_rng(12)
    xi = np.concatenate(
        [
            rng.normal(scale=[1.0, 1.0, 1.0, 0.1, 0.1, 0.1], size=(20, 6)),
            rng.normal(scale=1e-9, size=(3, 6)),  # the Taylor branch
            [[0.0, 0.0, np.pi - 1e-9, 0.01, 0.0, 0.0], [0.0] * 6],
        ]
    )
    batch = se3.exp_se3_batch(xi)
    assert batch.shape == (len(xi), 4, 4)
    for x, T in zip(xi, batch, strict=True):
        np.testing.assert_allclose(T, gtsam.Pose3.Expmap(x).matrix(), atol=1e-12)
        np.testing.assert_allclose(T, se3.exp_se3(x), atol=1e-12)
