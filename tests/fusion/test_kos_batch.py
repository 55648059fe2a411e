"""The vectorised KOS map against kos_from_pose / kos_jacobian, at random and singular poses."""

import numpy as np
import pytest

from fusion.kos_batch import inplane_z_from_north, kos_batch, poses_from_kos_batch
from kosnet.geometry import kos_from_pose, kos_jacobian
from tests.fusion._cases import random_cam_from_obj, singular_cam_from_objs
from tests.helpers import anisotropic_camera, default_camera, numerical_jacobian

# fx != fy in the second camera: a square one hides fx / fy swaps and fx used for sqrt(fx fy).
CAMERAS = pytest.mark.parametrize(
    "cam", [default_camera(), anisotropic_camera()], ids=["square", "anisotropic"]
)


def wrapped_diff(a, b):
    """|a - b| on the circle, radians."""
    return np.abs((np.asarray(a) - np.asarray(b) + np.pi) % (2 * np.pi) - np.pi)


@pytest.fixture(scope="module")
def poses():
    rng = np.random.default_rng(7)
    rand = [random_cam_from_obj(rng) for _ in range(60)]
    return np.stack(rand + list(singular_cam_from_objs().values()))


@CAMERAS
def test_values_and_jacobians_match_the_scalar_kos_map(poses, mug, cam):
    kb = kos_batch(
        poses, cam.fx, cam.fy, cam.cx, cam.cy, mug.bounding_radius, mug.north_point, jacobians=True
    )
    assert kb.valid.all()
    for i, T in enumerate(poses):
        k = kos_from_pose(T, cam, mug)
        np.testing.assert_allclose(kb.center[i], k.center_px, atol=1e-9)
        np.testing.assert_allclose(kb.north[i], k.north_px, atol=1e-9)
        np.testing.assert_allclose([kb.radius[i], kb.elevation[i]], [k.radius_px, k.elevation], atol=1e-9)
        diff = wrapped_diff([kb.azimuth[i], kb.inplane_x[i]], [k.azimuth, k.inplane_x])
        assert np.all(diff < 1e-9), (i, diff)
        J = kos_jacobian(T, cam, mug)
        mine = np.vstack(
            [
                kb.J_center[i],
                kb.J_radius[i],
                kb.J_azimuth[i],
                kb.J_elevation[i],
                kb.J_inplane_x[i],
                kb.J_north[i],
            ]
        )
        np.testing.assert_allclose(
            mine, J[[0, 1, 2, 3, 4, 5, 7, 8]], rtol=1e-9, atol=1e-9 * (1 + np.abs(J).max())
        )


def test_definedness_gradients_match_central_differences(poses, mug):
    cam = default_camera()
    kb = kos_batch(
        poses, cam.fx, cam.fy, cam.cx, cam.cy, mug.bounding_radius, mug.north_point, jacobians=True
    )

    def rho(T):
        k = kos_batch(T[None], cam.fx, cam.fy, cam.cx, cam.cy, mug.bounding_radius, mug.north_point)
        return np.array([k.rho_az[0], k.rho_ip[0]])

    for i in range(0, 60, 3):  # smooth away from the singularities, where rho is a cone
        np.testing.assert_allclose(
            np.vstack([kb.J_rho_az[i], kb.J_rho_ip[i]]), numerical_jacobian(rho, poses[i]), atol=1e-7
        )


@CAMERAS
def test_inverse_round_trips_with_either_inplane_angle(poses, mug, cam):
    kb = kos_batch(poses[:60], cam.fx, cam.fy, cam.cx, cam.cy, mug.bounding_radius, mug.north_point)
    for use_z in (False, True):
        ip = (
            kb.inplane_x
            if not use_z
            else np.array([kos_from_pose(T, cam, mug).inplane_z for T in poses[:60]])
        )
        back = poses_from_kos_batch(
            kb.center,
            kb.radius,
            kb.azimuth,
            kb.elevation,
            ip,
            np.full(60, use_z),
            cam.fx,
            cam.fy,
            cam.cx,
            cam.cy,
            mug.bounding_radius,
        )
        np.testing.assert_allclose(back, poses[:60], atol=1e-9)


@CAMERAS
def test_inplane_z_from_the_north_pixel_is_exact(poses, mug, cam):
    for T in poses[:30]:
        k = kos_from_pose(T, cam, mug)
        assert np.cos(inplane_z_from_north(k.center_px, k.north_px, cam) - k.inplane_z) == pytest.approx(
            1.0, abs=1e-12
        )


def test_invalid_poses_are_flagged_not_nan(mug):
    cam = default_camera()
    T = np.stack([np.eye(4)] * 3)
    T[0, 2, 3] = -0.5  # behind the camera
    T[1, 2, 3] = 0.01  # inside the bounding sphere
    T[2, 2, 3] = 0.7
    kb = kos_batch(T, cam.fx, cam.fy, cam.cx, cam.cy, mug.bounding_radius, mug.north_point, jacobians=True)
    assert kb.valid.tolist() == [False, False, True]
    for name in ("center", "radius", "azimuth", "J_center", "J_inplane_x"):
        assert np.all(np.isfinite(getattr(kb, name)))
