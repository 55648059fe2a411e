"""Rerun logging writes real recordings; read them back and check entities and values."""

import os
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fusion.rerun_viz import (
    RerunLogger,
    check_recording_path,
    covariance_ellipsoid,
    default_blueprint,
    open_recording,
)
from kosnet.errors import KosnetError
from kosnet.objects import load_object
from tests.helpers import default_camera
from tests.rrd import read_column, read_entities

# A known rotation and a full (non-diagonal) covariance built from it: C = Q diag(d) Q^T.
Q_KNOWN = Rotation.from_rotvec([0.4, -0.9, 0.6]).as_matrix()


def rotated_covariance(d):
    return Q_KNOWN @ np.diag(d) @ Q_KNOWN.T


def reconstruct(half_sizes, quat_xyzw, n_sigma):
    """The covariance an n-sigma ellipsoid (half sizes along its axes, orientation quat_xyzw) stands for."""
    R = Rotation.from_quat(quat_xyzw).as_matrix()  # scipy and Rerun: xyzw
    return R @ np.diag((np.asarray(half_sizes) / n_sigma) ** 2) @ R.T


def test_recording_holds_cameras_images_overlays_ellipsoids_histograms_and_mesh(tmp_path):
    import rerun as rr

    rr.set_strict_mode(True)
    path = tmp_path / "scene.rrd"
    cam = default_camera(160, 120, 150.0)
    blueprint = default_blueprint(["cam0"], ["azimuth"])
    log = RerunLogger(open_recording("test", save=path, blueprint=blueprint), save=path)
    log.world_axes()
    world_from_cam = np.eye(4)
    world_from_cam[:3, 3] = [0.1, 0.2, -0.5]
    log.set_frame(0, 0.0)
    log.camera("cam0", cam, world_from_cam, np.zeros((120, 160, 3), np.uint8))
    log.beliefs("cam0", {"center": np.random.default_rng(0).random((15, 20))}, (160, 120))
    log.detection_overlay("cam0", "mug", np.array([80.0, 60.0]), 20.0, np.array([80.0, 40.0]))
    mug = load_object("mug")
    world_from_obj = np.eye(4)
    world_from_obj[:3, :3] = Rotation.from_rotvec([-0.7, 0.3, 1.1]).as_matrix()
    world_from_obj[:3, 3] = [0.05, -0.02, 0.3]
    log.object_mesh("mug/estimate", mug, world_from_obj)
    cov = np.zeros((6, 6))  # [omega, v]: rotation and translation blocks, each a rotated ellipsoid
    cov[:3, :3] = rotated_covariance([0.01, 0.04, 0.09])
    cov[3:, 3:] = Q_KNOWN.T @ np.diag([1e-4, 4e-4, 9e-4]) @ Q_KNOWN
    log.covariance("mug", world_from_obj, cov)
    log.histogram("azimuth", np.arange(72.0))
    log.scalar("rotation_deg", 2.5)
    assert log.close() == path
    assert path.exists() and not (tmp_path / "scene.rrd.partial").exists()

    entities = read_entities(path)
    assert "Pinhole:image_from_camera" in entities["/world/cam0"]
    assert "Transform3D:translation" in entities["/world/cam0"]
    assert "Image:buffer" in entities["/world/cam0/image"]
    assert "Image:buffer" in entities["/world/cam0/image/belief_center"]
    assert "LineStrips2D:strips" in entities["/world/cam0/image/detection/mug/circle"]
    assert "Mesh3D:vertex_positions" in entities["/world/mug/estimate/mesh"]
    assert "Ellipsoids3D:half_sizes" in entities["/world/mug/position_cov"]
    assert "BarChart:values" in entities["/charts/azimuth"]
    assert "Scalars:scalars" in entities["/errors/rotation_deg"]
    translation = read_column(path, "/world/cam0", "Transform3D:translation")
    np.testing.assert_allclose(translation[0][0], [0.1, 0.2, -0.5], atol=1e-6)
    R = world_from_obj[:3, :3]
    mat = read_column(path, "/world/mug/estimate", "Transform3D:mat3x3")[0][0]
    np.testing.assert_allclose(np.reshape(mat, (3, 3), order="F"), R, atol=1e-6)  # Rerun: column-major
    # 2-sigma position ellipsoid of the translation block: half sizes 2 * [0.01, 0.02, 0.03] m, and in
    # the world frame the body-frame translation covariance turns with R.
    half = read_column(path, "/world/mug/position_cov", "Ellipsoids3D:half_sizes")[0][0]
    np.testing.assert_allclose(sorted(half), [0.02, 0.04, 0.06], atol=1e-6)
    quat = read_column(path, "/world/mug/position_cov", "Ellipsoids3D:quaternions")[0][0]
    centre = read_column(path, "/world/mug/position_cov", "Ellipsoids3D:centers")[0][0]
    np.testing.assert_allclose(centre, world_from_obj[:3, 3], atol=1e-6)
    np.testing.assert_allclose(reconstruct(half, quat, 2.0), R @ cov[3:, 3:] @ R.T, atol=1e-9)
    # Rotation ellipsoid: 2 sigma of the rotation vector (rad) times radius_m (0.05 m), turned by R too.
    half_r = read_column(path, "/world/mug/rotation_cov", "Ellipsoids3D:half_sizes")[0][0]
    quat_r = read_column(path, "/world/mug/rotation_cov", "Ellipsoids3D:quaternions")[0][0]
    np.testing.assert_allclose(
        reconstruct(np.asarray(half_r) / 0.05, quat_r, 2.0), R @ cov[:3, :3] @ R.T, atol=1e-7
    )


def test_no_save_and_no_spawn_logs_nothing():
    log = RerunLogger(open_recording("test"))
    assert not log.enabled
    log.camera("cam0", default_camera(), np.eye(4))
    assert log.close() is None


def test_covariance_ellipsoid_axes():
    C = np.array([[4.0, 0, 0], [0, 1.0, 0], [0, 0, 9.0]])
    half, quat = covariance_ellipsoid(C, n_sigma=1.0)
    assert sorted(half) == pytest.approx([1.0, 2.0, 3.0])
    assert np.linalg.norm(quat) == pytest.approx(1.0)


@pytest.mark.parametrize("n_sigma", [1.0, 2.0, 3.0])
@pytest.mark.parametrize("d", [[4.0, 1.0, 9.0], [1e-4, 4e-4, 9e-4], [2.0, 2.0, 5.0], [1.0, 3.0, 0.0]])
def test_covariance_ellipsoid_orientation_reconstructs_a_rotated_covariance(d, n_sigma):
    C = rotated_covariance(d)
    half, quat = covariance_ellipsoid(C, n_sigma=n_sigma)
    assert np.linalg.norm(quat) == pytest.approx(1.0, abs=1e-12)
    # Variances, not half sizes: sqrt magnifies the round-off of a zero eigenvalue (a flat ellipsoid).
    np.testing.assert_allclose(np.sort(half / n_sigma) ** 2, sorted(d), rtol=1e-9, atol=1e-12 * max(d))
    np.testing.assert_allclose(reconstruct(half, quat, n_sigma), C, atol=1e-12 * max(d))


def _bad_recording_paths(tmp_path):
    (tmp_path / "adir").mkdir()
    (tmp_path / "afile").write_bytes(b"")
    (tmp_path / "stale.rrd.partial").mkdir()
    cases = [
        (tmp_path / "adir", "found a directory"),
        (tmp_path / "afile" / "x.rrd", "is not a folder"),
        (tmp_path / "afile" / "deeper" / "x.rrd", "is not a folder"),
        (tmp_path / "stale.rrd", "found a directory"),
    ]
    if os.path.isdir("/proc/self"):  # a folder that refuses new files even to root
        cases.append((Path("/proc/kosnet_test_recording.rrd"), "cannot create"))
    return cases


def test_a_recording_path_that_cannot_be_published_is_refused_up_front(tmp_path):
    for path, problem in _bad_recording_paths(tmp_path):
        before = sorted(tmp_path.rglob("*"))
        with pytest.raises(KosnetError, match=f"^--rerun: .*{problem}") as info:
            check_recording_path(path, option="--rerun")
        assert info.value.field == "rerun" and "\n" not in str(info.value)
        with pytest.raises(KosnetError, match=f"^save: .*{problem}"):
            open_recording("test", save=path)  # the library refuses it too, never Rerun's RuntimeError
        assert sorted(tmp_path.rglob("*")) == before, path
    good = tmp_path / "new" / "folders" / "run.rrd"  # missing folders are created when it opens
    assert check_recording_path(good) == good and not (tmp_path / "new").exists()


def test_discard_removes_the_unpublished_recording(tmp_path):
    import rerun as rr

    path = tmp_path / "demo.rrd"
    log = RerunLogger(open_recording("test", save=path), save=path)
    log.rec.log("world/points", rr.Points3D(np.zeros((3, 3))))
    assert (tmp_path / "demo.rrd.partial").is_file()
    log.discard()
    assert not log.enabled and list(tmp_path.iterdir()) == []
    assert log.close() is None  # nothing left to publish


def test_close_that_cannot_publish_removes_the_partial_file_and_names_the_target(tmp_path):
    import rerun as rr

    path = tmp_path / "demo.rrd"
    log = RerunLogger(open_recording("test", save=path), save=path)
    log.rec.log("world/points", rr.Points3D(np.zeros((3, 3))))
    path.mkdir()  # appears while the run records: the rename onto it fails
    with pytest.raises(OSError) as info:
        log.close()
    assert info.value.filename == str(path)
    assert not (tmp_path / "demo.rrd.partial").exists() and path.is_dir()
