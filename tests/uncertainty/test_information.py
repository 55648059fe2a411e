"""pose_information: the paper's claims (III-C) on built-in objects, the matrix's properties, bad input.

Thresholds are on the azimuth standard deviation of angle_stds at the default settings, 128 x 128.
"""

import math
import warnings

import numpy as np
import pytest
import trimesh

from kosnet.errors import GeometryError, KosnetError
from kosnet.geometry import local
from kosnet.uncertainty import (
    RENDERS_PER_SAMPLE,
    NoInformationWarning,
    UncertaintyError,
    angle_stds,
    orbit_pose,
    perturbed_poses,
    pose_information,
    reference_camera,
    uncertainty_label,
)
from tests.uncertainty.conftest import (
    CAMERA,
    CAN,
    CONTRAST,
    MUG,
    MUG_HIDDEN,
    MUG_VISIBLE,
    handle_occluder,
    scene,
)
from tests.uncertainty.conftest import GREY as GREY_BG


def azimuth_deg(renderer, sc, obj, raw=False):
    L = pose_information(renderer, sc, 0)
    s = angle_stds(L, sc.objects[0].cam_from_obj, CAMERA, obj)
    return math.degrees((s["raw"] if raw else s)["azimuth"])


@pytest.fixture(scope="module")
def visible_deg(renderer):
    return azimuth_deg(renderer, scene((MUG, MUG_VISIBLE)), MUG)


# ------------------------------------------------------------------------------- the paper's claims
def test_visible_handle_is_sharp_and_in_the_calibrated_range(visible_deg):
    assert 1.0 <= visible_deg <= 10.0  # the default pixel_sigma's calibration target
    assert visible_deg <= 15.0  # the claim


def test_handle_hidden_behind_the_body_is_wider(renderer, visible_deg):
    assert azimuth_deg(renderer, scene((MUG, MUG_HIDDEN)), MUG) >= 3.0 * visible_deg


def test_handle_hidden_by_an_occluder_is_wider(renderer, visible_deg):
    box, box_pose = handle_occluder(MUG_VISIBLE)
    sc = scene((MUG, MUG_VISIBLE), (box, box_pose, (0.3, 0.6, 0.3)))
    assert azimuth_deg(renderer, sc, MUG) >= 2.0 * visible_deg


def test_camouflage_is_wider(renderer):
    own = azimuth_deg(renderer, scene((MUG, MUG_VISIBLE), background=MUG.color), MUG)
    contrast = azimuth_deg(renderer, scene((MUG, MUG_VISIBLE), background=CONTRAST), MUG)
    assert own >= 1.1 * contrast


def test_symmetric_can(renderer, visible_deg):
    sc = scene((CAN, MUG_VISIBLE))
    assert azimuth_deg(renderer, sc, CAN) >= 60.0
    assert azimuth_deg(renderer, sc, CAN, raw=True) >= 3.0 * visible_deg


# ---------------------------------------------------------------------------- properties of Lambda
def test_information_is_symmetric_psd_float64(renderer):
    L = pose_information(renderer, scene((MUG, MUG_VISIBLE)), 0)
    assert L.shape == (6, 6) and L.dtype == np.float64
    np.testing.assert_array_equal(L, L.T)
    w = np.linalg.eigvalsh(L)
    assert w.min() >= -1e-9 * w.max() and w.max() > 0


def test_pixel_sigma_scales_information(renderer):
    sc = scene((MUG, MUG_VISIBLE))
    np.testing.assert_allclose(
        pose_information(renderer, sc, pixel_sigma=0.5), 4.0 * pose_information(renderer, sc, pixel_sigma=1.0)
    )


def test_translation_block_matches_an_exact_disc_model(renderer):
    # A thin flat-shaded disc facing the camera: the image is bg + (c - bg) * coverage(circle). The
    # same finite differences on finely integrated coverage (numpy, 16 x 16 samples per pixel) must
    # give the renderer's translation information. In the small-step limit depth carries
    # 2 (rho / f)^2 of the lateral information (rho the disc's radius in pixels); at the default
    # step the lateral difference spans 0.6 px and is smoothed a little, so the ratio is a bit higher.
    radius_m, z = 0.04, 0.5
    disc = trimesh.creation.cylinder(radius=radius_m, height=0.0005, sections=256)
    pose = np.eye(4)
    pose[2, 3] = z
    bg = np.array([0.2, 0.3, 0.4])
    from kosnet.render import DirectionalLight

    dark = [DirectionalLight(intensity=0.0)]  # ambient only: a flat colour
    sc = scene((disc, pose, (0.9, 0.5, 0.1)), background=tuple(bg), lights=dark, ambient=1.0)
    step = 0.002
    L = pose_information(renderer, sc, 0, pixel_sigma=1.0, step_m=step, lighting="scene")
    color = renderer.render_rgb_batch(sc, 0, pose[None])[0, 64, 64].astype(np.float64)

    n = 16
    sub = (np.arange(n) + 0.5) / n - 0.5
    uu = (np.arange(CAMERA.width)[:, None] + sub[None, :]).reshape(-1)
    vv = (np.arange(CAMERA.height)[:, None] + sub[None, :]).reshape(-1)

    def image(t):
        zf = t[2] - 0.00025  # the front face
        cu, cv = CAMERA.fx * t[0] / zf + CAMERA.cx, CAMERA.fy * t[1] / zf + CAMERA.cy
        rho = CAMERA.fx * radius_m / zf
        inside = ((uu[None, :] - cu) ** 2 + (vv[:, None] - cv) ** 2) <= rho * rho
        cov = inside.reshape(CAMERA.height, n, CAMERA.width, n).mean(axis=(1, 3))
        return bg + (color - bg) * cov[..., None]

    J = np.stack(
        [
            (image(pose[:3, 3] + step * e) - image(pose[:3, 3] - step * e)).ravel() / (2 * step)
            for e in np.eye(3)
        ],
        axis=1,
    )
    expected = J.T @ J
    np.testing.assert_allclose(np.diag(L)[3:], np.diag(expected), rtol=0.1)
    rho = CAMERA.fx * radius_m / z
    assert L[3, 3] == pytest.approx(L[4, 4], rel=0.05)
    assert L[5, 5] / L[3, 3] == pytest.approx(expected[2, 2] / expected[0, 0], rel=0.1)
    assert 1.0 < (L[5, 5] / L[3, 3]) / (2 * (rho / CAMERA.fx) ** 2) < 1.5


def test_depth_carries_less_information_than_lateral_motion(renderer):
    L = pose_information(renderer, scene((MUG, MUG_VISIBLE)), 0)
    R = MUG_VISIBLE[:3, :3]
    cam_block = R @ L[3:, 3:] @ R.T  # body-frame translation -> camera axes
    assert cam_block[2, 2] < 0.2 * min(cam_block[0, 0], cam_block[1, 1])


def test_resolution_does_not_change_the_information(renderer):
    from kosnet.render import Renderer

    big = Renderer(reference_camera(256))
    sc = scene((MUG, MUG_VISIBLE))
    L128 = pose_information(renderer, sc, 0)
    L256 = pose_information(big, sc, 0)
    assert np.linalg.norm(L256 - L128) < 0.1 * np.linalg.norm(L128)


@pytest.mark.parametrize("width", [160, 192, 320])
def test_a_grid_block_that_does_not_divide_the_image_keeps_the_information(renderer, width):
    # 160 and 320 px round to blocks of 1 and 2, giving 160 cells on the longer side, and 192 px to a
    # block of 2, 96 cells: the information is scaled to a grid of 128 cells. Unscaled, the azimuth
    # spread of one mug pose was 0.75x, 1.65x and 0.77x the one at 128 px (docs/uncertainty.md);
    # scaled, the cell count cancels, and what remains (up to 1.24x at 192 px) is the silhouette's
    # detail on a coarser or finer grid.
    from kosnet.render import Renderer
    from kosnet.uncertainty import angle_stds

    sc = scene((MUG, MUG_VISIBLE))
    ref = angle_stds(pose_information(renderer, sc, 0), MUG_VISIBLE, renderer.camera, MUG)["azimuth"]
    other = Renderer(reference_camera(width))
    try:
        L = pose_information(other, sc, 0)
    finally:
        other.release()
    ratio = angle_stds(L, MUG_VISIBLE, other.camera, MUG)["azimuth"] / ref
    assert 0.85 < ratio < 1.3, ratio


def test_perturbing_a_non_target_object_leaves_information_unchanged(renderer):
    box = trimesh.creation.box(extents=(0.05, 0.05, 0.05))
    a = np.eye(4)
    a[:3, 3] = [-0.14, 0.12, 0.6]  # lower left of the image, far from the mug
    b = a.copy()
    b[:3, :3] = orbit_pose(0.4, 0.3, 1.0)[:3, :3]
    b[:3, 3] += [0.01, -0.01, 0.02]
    L_a = pose_information(renderer, scene((MUG, MUG_VISIBLE), (box, a)), 0)
    L_b = pose_information(renderer, scene((MUG, MUG_VISIBLE), (box, b)), 0)
    L_alone = pose_information(renderer, scene((MUG, MUG_VISIBLE)), 0)
    np.testing.assert_allclose(L_a, L_b, rtol=1e-6, atol=1e-6 * np.abs(L_a).max())
    np.testing.assert_allclose(L_a, L_alone, rtol=1e-6, atol=1e-6 * np.abs(L_a).max())


def test_target_outside_the_image_has_zero_information_and_warns(renderer):
    pose = MUG_VISIBLE.copy()
    pose[0, 3] = 1.0  # 2 m to the right at 0.5 m depth: far outside a 45 deg field of view
    with pytest.warns(NoInformationWarning, match="outside the image"):
        L = pose_information(renderer, scene((MUG, pose)), 0)
    np.testing.assert_array_equal(L, np.zeros((6, 6)))
    s = angle_stds(L, pose, CAMERA, MUG)
    assert math.degrees(s["azimuth"]) == pytest.approx(103.92, abs=0.01)


def test_fully_hidden_target_has_zero_information_and_warns(renderer):
    wall = trimesh.creation.box(extents=(0.5, 0.5, 0.01))
    w = np.eye(4)
    w[2, 3] = 0.3
    with pytest.warns(NoInformationWarning, match="no pixel changes"):
        L = pose_information(renderer, scene((MUG, MUG_VISIBLE), (wall, w)), 0)
    np.testing.assert_array_equal(L, np.zeros((6, 6)))


def test_one_batch_of_twelve_renders(renderer, monkeypatch):
    from kosnet.render import Renderer

    calls = []
    batch = Renderer.render_rgb_batch

    def counting(self, sc, target, poses, **kw):
        calls.append(len(poses))
        return batch(self, sc, target, poses, **kw)

    def single(self, *a, **kw):  # pragma: no cover - must not be used
        raise AssertionError("pose_information must use the batched path")

    monkeypatch.setattr(Renderer, "render_rgb_batch", counting)
    monkeypatch.setattr(Renderer, "render", single)
    for crop in (True, False):
        calls.clear()
        pose_information(renderer, scene((MUG, MUG_VISIBLE)), 0, crop=crop)
        assert calls == [RENDERS_PER_SAMPLE] and RENDERS_PER_SAMPLE <= 15


@pytest.mark.parametrize("background", ["flat", "image"])
def test_rendering_only_the_target_window_changes_nothing(renderer, background):
    from kosnet.render import procedural_background

    bg = GREY_BG if background == "flat" else procedural_background(np.random.default_rng(3), 128, 128)
    box = trimesh.creation.box(extents=(0.05, 0.05, 0.05))
    near = np.eye(4)
    near[:3, 3] = [0.06, 0.0, 0.45]  # overlaps the mug's window: it must be drawn in the crop too
    for pose in (MUG_VISIBLE, MUG_HIDDEN):
        sc = scene((MUG, pose), (box, near), background=bg)
        full = pose_information(renderer, sc, 0, crop=False)
        crop = pose_information(renderer, sc, 0, crop=True)
        np.testing.assert_allclose(crop, full, rtol=1e-3, atol=1e-4 * np.abs(full).max())


def test_perturbed_poses_are_right_perturbations():
    poses = perturbed_poses(MUG_VISIBLE, 0.05, 0.002)
    for i in range(6):
        delta = 0.05 if i < 3 else 0.002
        expected = np.zeros(6)
        expected[i] = delta
        np.testing.assert_allclose(local(MUG_VISIBLE, poses[2 * i]), expected, atol=1e-12)
        np.testing.assert_allclose(local(MUG_VISIBLE, poses[2 * i + 1]), -expected, atol=1e-12)


def test_fd_label(renderer):
    label = uncertainty_label("fd", renderer, scene((MUG, MUG_VISIBLE)), 0)
    assert label.information.shape == (6, 6) and label.covariance.shape == (6, 6)
    assert 1.0 <= math.degrees(label.angle_stds["azimuth"]) <= 10.0
    doc = label.to_json()
    assert set(doc["angle_stds"]) == {"azimuth", "elevation", "inplane_x", "inplane_z", "raw"}
    spike = uncertainty_label("spike", renderer, scene((CAN, MUG_VISIBLE)), 0)
    assert spike.information is None and math.degrees(spike.angle_stds["elevation"]) == pytest.approx(3.0)


# ------------------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("target", [1, -1, True, 0.5, "0"])
def test_bad_target(renderer, target):
    with pytest.raises(UncertaintyError) as err:
        pose_information(renderer, scene((MUG, MUG_VISIBLE)), target)
    assert err.value.field == "target"


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"step_rad": 0.0}, "step_rad"),
        ({"step_rad": -0.01}, "step_rad"),
        ({"step_rad": float("nan")}, "step_rad"),
        ({"step_m": 0.0}, "step_m"),
        ({"step_m": "big"}, "step_m"),
        ({"pixel_sigma": 0.0}, "pixel_sigma"),
        ({"pixel_sigma": -1.0}, "pixel_sigma"),
        ({"pixel_sigma": float("inf")}, "pixel_sigma"),
        ({"grid_px": 0}, "grid_px"),
        ({"lighting": "headlight"}, "lighting"),
    ],
)
def test_bad_settings(renderer, kwargs, field):
    with pytest.raises(UncertaintyError) as err:
        pose_information(renderer, scene((MUG, MUG_VISIBLE)), 0, **kwargs)
    assert err.value.field == field
    assert field in str(err.value)


def test_target_behind_the_camera(renderer):
    pose = MUG_VISIBLE.copy()
    pose[2, 3] = -0.5
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(GeometryError) as err:
            pose_information(renderer, scene((MUG, pose)), 0)
    assert err.value.field == "scene.objects[0].cam_from_obj"
    assert "behind the camera" in str(err.value) and isinstance(err.value, KosnetError)
