"""Belief-map targets: peaks at the projected keypoints (within half a cell), angle volumes at true bins."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from kosnet.data.targets import (
    SPIKE_STD_RAD,
    InstanceTarget,
    TargetConfig,
    circle_map,
    dope_targets,
    keypoint_maps,
    kosnet_targets,
    label_stds,
    link_fields,
    to_output_cells,
    uniform_std,
)
from kosnet.geometry import AZIMUTH_BINS, ELEVATION_BINS, INPLANE_BINS, CameraIntrinsics, kos_from_pose
from kosnet.objects import load_object
from tests.data.helpers import fake_stds
from tests.helpers import look_at_pose

CAM = CameraIntrinsics(150.0, 150.0, 63.5, 63.5, 128, 128)
OUT = (16, 16)


def _poses(n, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        T = look_at_pose(rng.normal(size=3), rng.uniform(0.5, 0.8), roll_rad=rng.uniform(0, 2 * math.pi))
        T[:2, 3] += rng.uniform(-0.08, 0.08, size=2)
        out.append(T)
    return out


def _project_cv(points_obj, cam_from_obj):
    """(N, 2) pixels by ``cv2.projectPoints``, independent of the code under test."""
    rvec = cv2.Rodrigues(np.asarray(cam_from_obj[:3, :3], dtype=np.float64))[0]
    tvec = np.asarray(cam_from_obj[:3, 3], dtype=np.float64)
    uv, _ = cv2.projectPoints(np.asarray(points_obj, dtype=np.float64), rvec, tvec, CAM.K, None)
    return uv.reshape(-1, 2)


def _in_image(uv):
    return np.all(np.isfinite(uv)) and 0 <= uv[0] < CAM.width and 0 <= uv[1] < CAM.height


def test_pixel_centre_convention():
    # The centre of output cell (i, j) is input pixel (8 j + 3.5, 8 i + 3.5).
    np.testing.assert_allclose(to_output_cells(np.array([3.5, 11.5]), 8), [0.0, 1.0])
    np.testing.assert_allclose(to_output_cells(np.array([-0.5, 127.5]), 8), [-0.5, 15.5])


@pytest.mark.parametrize("name,count", [("mug", 7), ("box", 7), ("plate", 2)])
def test_keypoint_maps_peak_at_projected_keypoints(name, count):
    obj = load_object(name)
    checked = 0
    for T in _poses(12, seed=count):
        t = InstanceTarget.from_pose(T, CAM, obj, keypoint_count=count, stds=fake_stds())
        maps = kosnet_targets([t], OUT, count)["keypoints"]
        assert maps.shape == (count, 16, 16) and maps.dtype == np.float32
        expected = _project_cv(obj.keypoints(count), T)
        np.testing.assert_allclose(t.keypoints_px, expected, atol=1e-9)
        for k in range(count):
            uv = expected[k]
            if not _in_image(uv):
                continue
            i, j = np.unravel_index(np.argmax(maps[k]), maps[k].shape)
            cell = to_output_cells(uv, 8)
            assert abs(j - cell[0]) <= 0.5 + 1e-9 and abs(i - cell[1]) <= 0.5 + 1e-9
            assert maps[k].max() <= 1.0 and maps[k].max() > math.exp(
                -0.25
            )  # at most half a cell off the peak
            checked += 1
    assert checked > 10


def test_angle_volumes_peak_at_true_bins_and_centre():
    mug = load_object("mug")
    for T in _poses(10, seed=3):
        kos = kos_from_pose(T, CAM, mug)
        t = InstanceTarget.from_pose(T, CAM, mug, stds=fake_stds(6.0))
        maps = kosnet_targets([t], OUT, 2)
        c = to_output_cells(kos.center_px, 8)
        i, j = int(round(c[1])), int(round(c[0]))
        for key, bins in (
            ("elevation", ELEVATION_BINS),
            ("azimuth", AZIMUTH_BINS),
            ("inplane_x", INPLANE_BINS),
        ):
            V = maps[key]
            assert V.shape == (bins.count, 16, 16)
            k, y, x = np.unravel_index(np.argmax(V), V.shape)
            assert (y, x) == (i, j)
            truth = getattr(kos, key)
            assert k == bins.index(truth) or abs(bins.delta(bins.centers[k], truth)) <= bins.width / 2 + 1e-9
            # V = G_centre * g: the spatial slice at the true bin is the centre map scaled.
            np.testing.assert_allclose(
                V[k] / V[k].max(), maps["keypoints"][0] / maps["keypoints"][0].max(), atol=1e-6
            )


def test_angle_std_floor_and_spike_and_symmetry():
    mug = load_object("mug")
    T = _poses(1, seed=5)[0]
    narrow = InstanceTarget.from_pose(T, CAM, mug, stds=fake_stds(0.01))
    half_bin = InstanceTarget.from_pose(T, CAM, mug, stds=fake_stds(2.5))
    a = kosnet_targets([narrow], OUT)["azimuth"]
    b = kosnet_targets([half_bin], OUT)["azimuth"]
    np.testing.assert_allclose(a, b, atol=1e-7)  # floored at half a bin (2.5 deg)
    spike = label_stds(None, "spike", obj=mug, cam_from_obj=T)
    assert spike == {"elevation": SPIKE_STD_RAD, "azimuth": SPIKE_STD_RAD, "inplane_x": SPIKE_STD_RAD}
    can = load_object("can")
    sym = label_stds(None, "spike", obj=can, cam_from_obj=T)
    assert sym["elevation"] == SPIKE_STD_RAD and sym["azimuth"] == pytest.approx(uniform_std(AZIMUTH_BINS))
    flat = InstanceTarget.from_pose(T, CAM, can, stds=sym)
    maps = kosnet_targets([flat], OUT)
    for key in ("azimuth", "inplane_x"):  # a continuous symmetry about z: uniform over both angles
        V = maps[key]
        column = V[(slice(None), *np.unravel_index(np.argmax(V[0]), V[0].shape))]
        np.testing.assert_allclose(column, column.max(), rtol=1e-12)
    assert np.argmax(maps["elevation"].max(axis=(1, 2))) == ELEVATION_BINS.index(
        kos_from_pose(T, CAM, can).elevation
    )
    with pytest.raises(ValueError, match="finite-difference labels"):
        label_stds(None, "fd")


def test_circle_ring_radius_and_links():
    cfg = TargetConfig()
    center = np.array([[63.5, 63.5]])
    ring = circle_map(center, np.array([40.0]), OUT, cfg)
    ys, xs = np.mgrid[0:16, 0:16]
    d = np.hypot(xs - 7.5, ys - 7.5)
    assert ring.max() <= 1.0
    assert abs(d[ring > 0.9].mean() - 5.0) < 0.3  # 40 px / stride 8
    # A link from a keypoint at (100, 63.5) to the centre: unit vectors pointing -x, only near the segment.
    pts = np.array([[[63.5, 63.5], [100.0, 63.5]]])
    L = link_fields(pts, OUT, cfg)
    assert L.shape == (2, 16, 16)
    norm = np.hypot(L[0], L[1])
    on = norm > 0
    np.testing.assert_allclose(norm[on], 1.0, atol=1e-6)
    assert np.all(L[0][on] < -0.99)
    cells = to_output_cells(pts[0], 8)
    assert on[int(round(cells[0, 1])), 10] and not on[2, 10] and not on[8, 1]
    # Two instances: each cell follows the nearer segment.
    pts2 = np.array([[[30.0, 30.0], [30.0, 10.0]], [[90.0, 90.0], [110.0, 90.0]]])
    L2 = link_fields(pts2, OUT, cfg)
    c0, c1 = to_output_cells(pts2[0, 1], 8), to_output_cells(pts2[1, 1], 8)
    np.testing.assert_allclose(L2[:, int(round(c0[1])), int(round(c0[0]))], [0.0, 1.0], atol=1e-6)
    np.testing.assert_allclose(L2[:, int(round(c1[1])), int(round(c1[0]))], [-1.0, 0.0], atol=1e-6)


def test_max_over_instances_and_empty():
    pts = np.array([[[20.0, 20.0]], [[100.0, 90.0]]])
    m = keypoint_maps(pts, OUT)
    for p in pts[:, 0]:
        c = to_output_cells(p, 8)
        assert m[0, int(round(c[1])), int(round(c[0]))] > 0.85
    empty = kosnet_targets([], OUT, 7)
    assert empty["keypoints"].shape == (7, 16, 16) and empty["links"].shape == (12, 16, 16)
    assert empty["elevation"].shape == (36, 16, 16) and not any(v.any() for v in empty.values())


def test_dope_targets_peak_at_cuboid_corners():
    box = load_object("box")
    T = look_at_pose(np.array([1.0, 0.6, 0.8]), 0.9)
    t = InstanceTarget.from_pose(T, CAM, box, keypoint_count=9)
    maps = dope_targets([t], OUT)
    assert maps["beliefs"].shape == (9, 16, 16) and maps["affinities"].shape == (16, 16, 16)
    # The corners from the mesh's bounds, in the documented order (x = max if i & 4, y if i & 2, z if i & 1).
    lo, hi = box.mesh.bounds
    corners = np.array([[(lo, hi)[(i >> s) & 1][a] for a, s in enumerate((2, 1, 0))] for i in range(8)])
    expected = _project_cv(np.vstack([corners, corners.mean(axis=0)]), T)
    np.testing.assert_allclose(t.cuboid_px, expected, atol=1e-9)
    for k in range(9):
        uv = expected[k]
        if not _in_image(uv):
            continue
        i, j = np.unravel_index(np.argmax(maps["beliefs"][k]), (16, 16))
        c = to_output_cells(uv, 8)
        assert abs(j - c[0]) <= 0.5 + 1e-9 and abs(i - c[1]) <= 0.5 + 1e-9
    # The centroid is the box centre, which is O for the built-in box.
    np.testing.assert_allclose(t.cuboid_px[8], kos_from_pose(T, CAM, box).center_px, atol=1e-9)
    # Affinity at a corner's cell points at the centroid.
    c0 = to_output_cells(t.cuboid_px[0], 8)
    i, j = int(round(c0[1])), int(round(c0[0]))
    v = maps["affinities"][0:2, i, j]
    d = t.cuboid_px[8] - t.cuboid_px[0]
    np.testing.assert_allclose(v, d / np.linalg.norm(d), atol=1e-6)
