"""The projection matrix against cv2.projectPoints, and the scene depth range (pure numpy)."""

import numpy as np
import pytest

from kosnet.geometry.camera import CameraIntrinsics
from kosnet.render.projection import depth_range, projection_matrix

from .reference import make_pose, project_vertices


def test_projection_matches_opencv_pixel_convention():
    cam = CameraIntrinsics(512.3, 498.7, 300.2, 211.9, 640, 480)
    rng = np.random.default_rng(0)
    p = np.column_stack([rng.uniform(-0.3, 0.3, 50), rng.uniform(-0.2, 0.2, 50), rng.uniform(0.4, 2.0, 50)])
    near, far = 0.3, 2.5
    clip = np.column_stack([p, np.ones(50)]) @ projection_matrix(cam, near, far).T
    ndc = clip[:, :3] / clip[:, 3:]
    # OpenGL viewport: x_win = (x_ndc + 1) W / 2, y_win = (y_ndc + 1) H / 2 (rows grow upwards), and
    # the centre of pixel i lies at window coordinate i + 0.5.
    u = (ndc[:, 0] + 1.0) * cam.width / 2.0 - 0.5
    v = cam.height - (ndc[:, 1] + 1.0) * cam.height / 2.0 - 0.5
    expected = project_vertices(p, make_pose(t=(0.0, 0.0, 0.0)), cam)
    np.testing.assert_allclose(np.column_stack([u, v]), expected, atol=1e-9)
    # Depth: near -> -1, far -> +1, monotonic in between.
    depths = np.concatenate([[near], np.geomspace(near, far, 200)[1:-1], [far]])
    pts = np.column_stack([np.zeros((len(depths), 2)), depths, np.ones(len(depths))])
    z = pts @ projection_matrix(cam, near, far).T
    z_ndc = z[:, 2] / z[:, 3]
    np.testing.assert_allclose(z_ndc[[0, -1]], [-1.0, 1.0], atol=1e-12)
    assert np.all(np.diff(z_ndc) > 0) and np.all((z_ndc[1:-1] > -1.0) & (z_ndc[1:-1] < 1.0))
    # Off the optical axis too: NDC depth depends on z only.
    off = pts.copy()
    off[:, 0], off[:, 1] = 0.3 * depths, -0.2 * depths
    z_off = off @ projection_matrix(cam, near, far).T
    np.testing.assert_allclose(z_off[:, 2] / z_off[:, 3], z_ndc, atol=1e-12)


def test_projection_rejects_bad_planes(camera):
    with pytest.raises(ValueError):
        projection_matrix(camera, 0.0, 1.0)
    with pytest.raises(ValueError):
        projection_matrix(camera, 2.0, 1.0)


def test_depth_range_encloses_spheres():
    near, far = depth_range(np.array([[0.0, 0.0, 1.0, 0.1], [0.2, 0.0, 2.0, 0.3]]))
    assert near < 0.9 and near > 0.85
    assert far > 2.3 and far < 2.35
    # Reaching behind the camera: clipped at a fixed fraction of the far plane.
    near, far = depth_range(np.array([[0.0, 0.0, 0.05, 0.2]]))
    assert 0.0 < near < 1e-3 * 0.26 and far > 0.25
    assert depth_range(np.zeros((0, 4))) == (0.01, 1.0)
    assert depth_range(np.array([[0.0, 0.0, -2.0, 0.5]])) == (0.01, 1.0)


def test_depth_range_skips_non_finite_spheres():
    good = [0.0, 0.0, 3.0, 0.3]
    for bad in ([np.nan, 0.0, 0.0, np.nan], [0.0, 0.0, np.inf, 0.1], [0.0, 0.0, 1.0, np.nan]):
        near, far = depth_range(np.array([good, bad]))
        assert (near, far) == depth_range(np.array([good])), bad
        assert 2.69 < near < 2.7 and 3.3 < far < 3.31
    assert depth_range(np.array([[np.nan] * 4])) == (0.01, 1.0)
