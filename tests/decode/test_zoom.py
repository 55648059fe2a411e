"""Zoomed second looks: crop geometry against cv2.projectPoints, the map back, pooling, the Predictor path."""

import math
from dataclasses import replace

import cv2
import numpy as np
import pytest

from kosnet.data.crop import zoom_crop
from kosnet.decode.zoom import ZoomConfig, crop_to_original, look_scales, north_majority, pool_detections
from kosnet.errors import KosnetError, WeightsError
from kosnet.geometry import CameraIntrinsics, kos_from_pose
from kosnet.objects import load_object
from kosnet.schema import Detection
from tests.helpers import default_camera, random_pose_in_view


def _project_cv2(points, camera):
    uv, _ = cv2.projectPoints(points, np.zeros(3), np.zeros(3), camera.K, None)
    return uv.reshape(-1, 2)


@pytest.mark.parametrize("scale", [0.3, 0.8, 1.0, 1.7])
def test_crop_camera_sees_points_where_the_affine_map_puts_them(scale):
    cam = default_camera(200, 150, 180.0)
    rng = np.random.default_rng(1)
    pts = np.column_stack([rng.uniform(-0.3, 0.3, 20), rng.uniform(-0.2, 0.2, 20), rng.uniform(0.6, 1.5, 20)])
    image = np.zeros((150, 200, 3), np.uint8)
    centre = np.array([120.3, 61.7])
    _, crop_cam, A = zoom_crop(image, cam, centre, scale, (64, 48))
    expected = _project_cv2(pts, cam) @ A[:, :2].T + A[:, 2]
    np.testing.assert_allclose(_project_cv2(pts, crop_cam), expected, atol=1e-9)
    np.testing.assert_allclose(A[:, :2] @ centre + A[:, 2], [31.5, 23.5], atol=1e-9)  # onto the middle


@pytest.mark.parametrize("scale", [0.5, 1.0, 2.0])
def test_crop_shows_image_content_at_the_mapped_pixel(scale):
    """A bright blob at pixel p of the image lands at A p in the crop (its intensity centroid)."""
    cam = default_camera(160, 120, 150.0)
    ys, xs = np.mgrid[0:120, 0:160]
    p = np.array([97.0, 44.0])
    blob = np.exp(-((xs - p[0]) ** 2 + (ys - p[1]) ** 2) / (2 * 3.0**2))
    image = np.repeat((255 * blob)[..., None], 3, axis=2).astype(np.uint8)
    crop, _, A = zoom_crop(image, cam, np.array([90.0, 50.0]), scale, (64, 64))
    w = crop[..., 0].astype(np.float64)
    cy, cx = np.mgrid[0:64, 0:64]
    centroid = np.array([(w * cx).sum(), (w * cy).sum()]) / w.sum()
    np.testing.assert_allclose(centroid, A[:, :2] @ p + A[:, 2], atol=0.15 * max(scale, 1.0))


def test_a_detection_in_the_crop_maps_back_to_the_original_kos_exactly():
    mug = load_object("mug")
    cam = default_camera(320, 240, 300.0)
    T = random_pose_in_view(np.random.default_rng(3), (0.5, 0.9))
    truth = kos_from_pose(T, cam, mug)
    _, crop_cam, A = zoom_crop(np.zeros((240, 320, 3), np.uint8), cam, truth.center_px + 2.0, 1.6, (128, 128))
    seen = kos_from_pose(T, crop_cam, mug)
    h = np.ones(72)
    det = Detection(
        object="mug", score=0.9, center_px=seen.center_px, center_cov_px2=np.eye(2) * 2.56,
        radius_px=seen.radius_px, radius_std_px=1.6, elevation_hist=np.ones(36), azimuth_hist=h,
        inplane_x_hist=h, north_px=seen.north_px, north_cov_px2=np.eye(2) * 2.56,
    )
    back = crop_to_original(det, A)
    np.testing.assert_allclose(back.center_px, truth.center_px, atol=1e-9)
    np.testing.assert_allclose(back.north_px, truth.north_px, atol=1e-9)
    assert back.radius_px == pytest.approx(truth.radius_px, rel=1e-12)
    np.testing.assert_allclose(back.center_cov_px2, np.eye(2), atol=1e-12)
    assert back.radius_std_px == pytest.approx(1.0) and back.cam_from_object is None


def _det(center, radius, az_peak, north=None, obj="mug"):
    az = np.full(72, 0.01)
    az[az_peak] = 1.0
    cov = None if north is None else np.eye(2)
    return Detection(
        object=obj, score=0.8, center_px=np.array(center, float), center_cov_px2=np.eye(2),
        radius_px=radius, radius_std_px=0.5, elevation_hist=np.ones(36), azimuth_hist=az,
        inplane_x_hist=np.ones(72), north_px=None if north is None else np.array(north, float),
        north_cov_px2=cov,
    )


def test_pooling_averages_pixels_takes_the_median_radius_and_a_linear_pool():
    a, b = _det([10, 20], 20.0, 5, north=[10, 10]), _det([12, 22], 45.0, 7)
    pooled = pool_detections([a, b])
    np.testing.assert_allclose(pooled.center_px, [11, 21])
    assert pooled.radius_px == pytest.approx(30.0)
    # Only the look that saw one: its arm (north - its centre, (0, -10)) from the pooled centre.
    np.testing.assert_allclose(pooled.north_px, [11, 11])
    ha, hb = a.azimuth_hist / a.azimuth_hist.sum(), b.azimuth_hist / b.azimuth_hist.sum()
    np.testing.assert_allclose(pooled.azimuth_hist, 0.5 * (ha + hb))
    assert pooled.azimuth_hist.max() <= max(ha.max(), hb.max())  # never sharper than the sharpest look
    assert pooled.score == a.score and pooled.cam_from_object is None
    # Three looks: the median radius, so one misread look (5 px against 15) does not drag the others.
    looks = [_det([10, 20], 5.0, 5), _det([10, 20], 15.0, 5), _det([10, 20], 15.5, 5)]
    assert pool_detections(looks).radius_px == pytest.approx(15.0)
    one = pool_detections([a])
    np.testing.assert_allclose(one.azimuth_hist, ha)
    assert one.radius_px == pytest.approx(a.radius_px)


def test_north_points_pool_from_the_looks_that_agree_on_the_axis_end():
    # Three looks put the north above the centre, one below (the other end of the axis). The plain
    # mean of the arms would be (0, -5): half the arm, read as a view along the axis.
    up = [_det([10 + dx, 20], 15.0, 5, north=[10 + dx, 10 + dy]) for dx, dy in ((0, 0), (1, 1), (-1, -1))]
    down = _det([10, 20], 15.0, 5, north=[10, 30])
    kept = north_majority([down, *up])
    assert kept == up  # in their order, the odd one out dropped
    pooled = pool_detections([down, *up])
    np.testing.assert_allclose(pooled.center_px, [10, 20])
    np.testing.assert_allclose(pooled.north_px, [10, 10])  # the full arm, not (10, 15)
    np.testing.assert_allclose(pooled.north_cov_px2, np.eye(2))
    # The histograms still pool over every look (the calibration keeps the disagreement).
    every = np.mean([d.azimuth_hist / d.azimuth_hist.sum() for d in [down, *up]], axis=0)
    np.testing.assert_allclose(pooled.azimuth_hist, every)
    # A tie keeps the first look's end; looks that agree are all kept, in any direction of the arm.
    a, b = _det([0, 0], 9.0, 5, north=[-3, 4]), _det([0, 0], 9.0, 5, north=[3, -4])
    assert north_majority([a, b]) == [a] and north_majority([b, a]) == [b]
    same = [_det([0, 0], 9.0, 5, north=[3, 4]), _det([0, 0], 9.0, 5, north=[4, 3])]
    assert north_majority(same) == same
    np.testing.assert_allclose(pool_detections(same).north_px, [3.5, 3.5])
    assert north_majority([]) == [] and north_majority([a]) == [a]


def test_hist_power_sharpens_the_pooled_histograms_and_nothing_else():
    a, b = _det([10, 20], 20.0, 5, north=[10, 10]), _det([12, 22], 45.0, 7)
    plain, sharp = pool_detections([a, b]), pool_detections([a, b], hist_power=2.0)
    for field in ("azimuth_hist", "elevation_hist", "inplane_x_hist"):
        h = getattr(plain, field) ** 2
        np.testing.assert_allclose(getattr(sharp, field), h / h.sum())
        assert getattr(sharp, field).sum() == pytest.approx(1.0)
    assert sharp.azimuth_hist.max() > plain.azimuth_hist.max()
    np.testing.assert_allclose(sharp.center_px, plain.center_px)
    assert sharp.radius_px == plain.radius_px


def test_pooling_refuses_nothing_and_mixed_objects():
    with pytest.raises(KosnetError, match="looks"):
        pool_detections([])
    with pytest.raises(KosnetError, match="one object"):
        pool_detections([_det([0, 0], 5.0, 0), _det([0, 0], 5.0, 0, obj="plate")])


def test_look_scales_cap_the_radius_and_drop_small_gains():
    cfg = ZoomConfig((1.3, 1.6, 2.0), max_radius_px=32.0)
    assert look_scales(10.0, cfg) == [1.3, 1.6, 2.0]
    assert look_scales(20.0, cfg) == [1.3, 1.6]  # 2.0 and 1.6 both cap at 1.6: one look
    assert look_scales(31.0, cfg) == []  # 32 / 31 < min_gain
    assert look_scales(10.0, ZoomConfig()) == []


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"zooms": (0.5,)}, "zoom.zooms[0]"),
        ({"zooms": (1.5, math.nan)}, "zoom.zooms[1]"),
        ({"zooms": "1.5"}, "zoom.zooms"),
        ({"zooms": 3}, "zoom.zooms"),
        ({"max_radius_px": -1.0}, "zoom.max_radius_px"),
        ({"min_gain": True}, "zoom.min_gain"),
        ({"hist_power": 0.0}, "zoom.hist_power"),
        ({"hist_power": math.inf}, "zoom.hist_power"),
        ({"hist_power": True}, "zoom.hist_power"),
    ],
)
def test_bad_zoom_settings_name_the_field(kwargs, field):
    with pytest.raises(KosnetError) as err:
        ZoomConfig(**kwargs)
    assert err.value.field == field


def _sidecar_with(tmp_path, settings):
    from kosnet.decode.predictor import resolve_weights
    from tests.decode.test_predictor import with_sidecar_entry

    return with_sidecar_entry(resolve_weights("kosnet-kp7-small"), tmp_path, "zoom", settings)


def test_bad_sidecar_zoom_settings_name_the_field(tmp_path):
    from kosnet.decode.predictor import Predictor

    with pytest.raises(WeightsError) as err:
        Predictor(_sidecar_with(tmp_path, {"zoomz": [1.5]}))
    assert err.value.field == "zoom.zoomz"
    with pytest.raises(WeightsError) as err:
        Predictor(_sidecar_with(tmp_path, {"zooms": [0.9]}))
    assert err.value.field == "zoom.zooms[0]"


@pytest.fixture(scope="module")
def mug_scene():
    """A rendered 256x192 image of the mug 0.8 m away (the network letterboxes it to 128x96)."""
    from kosnet.render import Renderer, Scene, SceneObject
    from tests.helpers import look_at_pose

    mug = load_object("mug")
    cam = default_camera(256, 192, 230.0)
    T = look_at_pose(np.array([0.6, -0.5, 0.5]), 0.8)
    scene = Scene(objects=[SceneObject(mug, T, color=mug.color)], background=(0.35, 0.4, 0.45))
    image = Renderer(cam).render(scene).rgb
    return image, cam, T


def test_predictor_pools_zoomed_looks_in_the_original_camera(mug_scene, tmp_path):
    from kosnet.decode.predictor import Predictor

    image, cam, T = mug_scene
    plain = Predictor("kosnet-kp7-small", zoom=ZoomConfig()).predict(image, cam, objects=["mug"])
    zoomed = Predictor(_sidecar_with(tmp_path, {"zooms": [1.5], "max_radius_px": 40})).predict(
        image, cam, objects=["mug"]
    )
    (d0,) = plain.view.detections
    (d1,) = zoomed.view.detections
    truth = kos_from_pose(T, cam, load_object("mug"))
    # Both looks found the mug: the pooled detection is near the truth, in the original camera's pixels,
    # and differs from the single look (a second look was pooled in).
    for det in (d0, d1):
        assert np.linalg.norm(det.center_px - truth.center_px) < 4.0
        assert det.radius_px == pytest.approx(truth.radius_px, rel=0.15)
        assert np.linalg.norm(det.cam_from_object[:3, 3] - T[:3, 3]) < 0.1
    assert abs(d1.radius_px - d0.radius_px) > 1e-6
    assert d1.azimuth_hist.sum() == pytest.approx(1.0)  # pooled histograms are normalised


def test_parse_zoom_reads_auto_off_and_magnifications():
    from kosnet.decode.zoom import parse_zoom

    assert parse_zoom("auto") is None
    assert parse_zoom("OFF") == ZoomConfig() and not parse_zoom("off").enabled
    assert parse_zoom("1.4,1.8").zooms == (1.4, 1.8)
    for bad in ("big", "0.9", "1.5,"):
        with pytest.raises(KosnetError) as err:
            parse_zoom(bad, field="--zoom")
        assert err.value.field == "--zoom"


def test_second_looks_are_the_crops_and_picks_that_are_pooled(mug_scene):
    from kosnet.decode.predictor import Predictor

    image, cam, T = mug_scene
    from kosnet.decode.refine import EdgeRefineConfig

    off = EdgeRefineConfig()  # the pooled detection itself, before any refinement of its distance
    predictor = Predictor("kosnet-kp7-small", zoom=ZoomConfig(zooms=(1.5, 1.8)), edge_refine=off)
    one_look = Predictor("kosnet-kp7-small", zoom=ZoomConfig(), edge_refine=off)
    first = one_look.predict(image, cam, objects=["mug"]).view
    (looks,) = predictor.second_looks(image, cam, first.detections)
    assert [look.zoom for look in looks] == [1.5, 1.8]
    truth = kos_from_pose(T, cam, load_object("mug"))
    for look in looks:
        assert look.crop.shape == (128, 128, 3) and look.detection.cam_from_object is None
        assert look.in_image.radius_px == pytest.approx(truth.radius_px, rel=0.15)
    (pooled,) = predictor.predict(image, cam, objects=["mug"]).view.detections
    expected = pool_detections([first.detections[0], *(look.in_image for look in looks)])
    assert pooled.radius_px == pytest.approx(expected.radius_px)


# ---- mirrored looks ----------------------------------------------------------------------------------

F_MIRROR = np.diag([-1.0, 1.0, 1.0])


def _mirrored_pose(T):
    """The pose the left-right flipped image shows of a mirror-symmetric object: R' = F R S, t' = F t."""
    out = np.eye(4)
    out[:3, :3] = F_MIRROR @ T[:3, :3] @ F_MIRROR
    out[:3, 3] = F_MIRROR @ T[:3, 3]
    return out


def _circ(a, b):
    return abs((a - b + math.pi) % (2 * math.pi) - math.pi)


@pytest.mark.parametrize("seed", range(6))
def test_the_mirror_image_shows_the_mirrored_pose_with_the_mapped_kos(seed):
    from kosnet.decode.zoom import image_mirror

    mug = load_object("mug")
    cam = CameraIntrinsics(310.0, 305.0, 171.3, 118.9, 320, 240)  # principal point off the centre
    T = random_pose_in_view(np.random.default_rng(seed), (0.5, 0.9))
    Tm, cam_m = _mirrored_pose(T), cam.mirrored()
    flip = image_mirror(cam.width)
    # Pixels: the flipped projection of each surface point is cv2's projection of its mirror image.
    pts = mug.points(200)
    uv = _project_cv2((pts @ T[:3, :3].T) + T[:3, 3], cam) @ flip[:, :2].T + flip[:, 2]
    mirrored_pts = pts * [-1.0, 1.0, 1.0]
    np.testing.assert_allclose(_project_cv2((mirrored_pts @ Tm[:3, :3].T) + Tm[:3, 3], cam_m), uv, atol=1e-9)
    # KOS: the same centre, north point and radius through the flip, the angles as the docstring says.
    a, b = kos_from_pose(T, cam, mug), kos_from_pose(Tm, cam_m, mug)
    np.testing.assert_allclose(flip[:, :2] @ a.center_px + flip[:, 2], b.center_px, atol=1e-9)
    np.testing.assert_allclose(flip[:, :2] @ a.north_px + flip[:, 2], b.north_px, atol=1e-9)
    assert b.radius_px == pytest.approx(a.radius_px, rel=1e-12)
    assert b.elevation == pytest.approx(a.elevation, abs=1e-12)
    assert _circ(b.azimuth, math.pi - a.azimuth) < 1e-9
    assert _circ(b.inplane_x, -a.inplane_x) < 1e-9


def test_the_flipped_render_is_the_render_of_the_mirrored_pose():
    """The renderer's depth (the shape; its light is not mirrored, so the shading is not compared)."""
    from kosnet.render import Renderer, Scene, SceneObject
    from tests.helpers import look_at_pose

    mug = load_object("mug")
    cam = CameraIntrinsics(150.0, 150.0, 70.2, 47.1, 128, 96)
    T = look_at_pose(np.array([0.5, -0.7, 0.4]), 0.45, roll_rad=0.3)

    def depth(pose, camera):
        scene = Scene(objects=[SceneObject(mug, pose, color=mug.color)], background=(0.2, 0.3, 0.4))
        return Renderer(camera).render(scene).depth.astype(np.float64)

    flipped = depth(T, cam)[:, ::-1]
    assert (flipped > 0).mean() > 0.05  # the mug fills part of the image
    np.testing.assert_allclose(depth(_mirrored_pose(T), cam.mirrored()), flipped, atol=1e-5)
    turned = T.copy()
    turned[:3, :3] = T[:3, :3] @ cv2.Rodrigues(np.array([0.6, 0.0, 0.0]))[0]  # the mug tipped over
    other = depth(_mirrored_pose(turned), cam.mirrored())
    assert np.abs(other - flipped).max() > 0.02  # metres: another pose is another image


def test_mirror_histograms_move_each_bin_to_the_mirrored_angle():
    from kosnet.decode.zoom import mirror_histograms

    for k_az, k_ip in [(0, 0), (5, 70), (35, 36), (36, 71), (71, 13)]:
        det = _det([10, 20], 12.0, k_az)
        ip = np.full(72, 0.01)
        ip[k_ip] = 1.0
        det = replace(det, inplane_x_hist=ip, elevation_hist=np.arange(36.0) + 1)
        out = mirror_histograms(det)
        centre = lambda k: math.radians(2.5 + 5 * k)  # noqa: E731 - the DESIGN bin centres
        assert _circ(centre(int(np.argmax(out.azimuth_hist))), math.pi - centre(k_az)) < 1e-9
        assert _circ(centre(int(np.argmax(out.inplane_x_hist))), -centre(k_ip)) < 1e-9
        np.testing.assert_array_equal(out.elevation_hist, det.elevation_hist)
        back = mirror_histograms(out)  # its own inverse
        np.testing.assert_array_equal(back.azimuth_hist, det.azimuth_hist)
        np.testing.assert_array_equal(back.inplane_x_hist, det.inplane_x_hist)
    odd = replace(_det([10, 20], 12.0, 3), azimuth_hist=np.ones(71))
    with pytest.raises(KosnetError) as err:
        mirror_histograms(odd)
    assert err.value.field == "azimuth_hist"


def test_the_built_in_objects_are_mirror_symmetric_and_a_turned_mug_is_not():
    import trimesh

    from kosnet.objects import BUILTIN_OBJECTS, ObjectModel

    assert all(load_object(name).mirror_symmetric_x for name in BUILTIN_OBJECTS)
    mug = load_object("mug")
    for angle in (math.pi / 2, 0.15):  # the handle along x, or 9 degrees off the y-z plane
        mesh = mug.mesh.copy()
        mesh.apply_transform(trimesh.transformations.rotation_matrix(angle, [0, 0, 1]))
        assert not ObjectModel("turned", mesh).mirror_symmetric_x


def test_parse_zoom_reads_mirror():
    from kosnet.decode.zoom import parse_zoom

    cfg = parse_zoom("1.4, 1.8,mirror")
    assert cfg.zooms == (1.4, 1.8) and cfg.mirror and cfg.enabled
    only = parse_zoom("mirror")
    assert only.zooms == () and only.mirror and only.enabled
    assert not parse_zoom("1.4").mirror
    with pytest.raises(KosnetError) as err:
        ZoomConfig(mirror="yes")
    assert err.value.field == "zoom.mirror"


def test_mirrored_looks_are_mapped_back_and_skipped_for_asymmetric_objects(mug_scene):
    import trimesh

    from kosnet.decode.predictor import Predictor

    image, cam, T = mug_scene
    predictor = Predictor("kosnet-kp7-small", zoom=ZoomConfig(zooms=(1.5,), mirror=True))
    first = Predictor("kosnet-kp7-small", zoom=ZoomConfig()).predict(image, cam, objects=["mug"]).view
    (looks,) = predictor.second_looks(image, cam, first.detections)
    assert [(look.zoom, look.mirrored) for look in looks] == [(1.5, False), (1.0, True), (1.5, True)]
    truth = kos_from_pose(T, cam, load_object("mug"))
    for look in looks:
        back = look.in_image
        assert np.linalg.norm(back.center_px - truth.center_px) < 4.0
        assert back.radius_px == pytest.approx(truth.radius_px, rel=0.15)
    # The mirrored look at the first look's scale shows the crop of the flipped image: its detection
    # sits at the crop's middle, and the mug's true azimuth is where its mapped-back histogram peaks.
    mirrored = looks[1]
    np.testing.assert_allclose(mirrored.crop, zoom_crop(
        np.ascontiguousarray(image[:, ::-1]), cam.mirrored(),
        np.array([cam.width - 1.0 - first.detections[0].center_px[0], first.detections[0].center_px[1]]),
        cam.letterboxed(128, 128)[1], (128, 128))[0])
    az = mirrored.in_image.azimuth_hist
    assert _circ(math.radians(2.5 + 5 * int(np.argmax(az))), truth.azimuth) < math.radians(30)
    (pooled,) = predictor.predict(image, cam, objects=["mug"]).view.detections
    expected = pool_detections([first.detections[0], *(look.in_image for look in looks)], 1.0)
    np.testing.assert_allclose(pooled.azimuth_hist, expected.azimuth_hist)
    # An object that is not its own mirror image gets no mirrored looks.
    mesh = predictor.object_model("mug").mesh.copy()
    mesh.apply_transform(trimesh.transformations.rotation_matrix(math.pi / 2, [0, 0, 1]))
    predictor.objects = [
        replace(o, mesh=mesh) if o.name == "mug" else o for o in predictor.objects
    ]
    (looks,) = predictor.second_looks(image, cam, first.detections)
    assert [look.mirrored for look in looks] == [False]


# ---- rolled looks ------------------------------------------------------------------------------------


def _roll(deg):
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@pytest.mark.parametrize(("scale", "roll"), [(0.6, 15.0), (1.0, -30.0), (1.7, 15.0), (2.2, 95.0)])
def test_rolled_crop_camera_is_the_camera_rolled_about_its_axis(scale, roll):
    """cv2.projectPoints in the crop's camera, rolled by Rz: where the affine map puts the image's points."""
    cam = CameraIntrinsics(180.0, 184.0, 101.0, 73.0, 200, 150)  # fx != fy: the map is not a similarity
    rng = np.random.default_rng(2)
    pts = np.column_stack([rng.uniform(-0.3, 0.3, 20), rng.uniform(-0.2, 0.2, 20), rng.uniform(0.6, 1.5, 20)])
    centre = np.array([120.3, 61.7])
    _, crop_cam, A = zoom_crop(np.zeros((150, 200, 3), np.uint8), cam, centre, scale, (64, 48), roll)
    rvec, _ = cv2.Rodrigues(_roll(roll))
    seen, _ = cv2.projectPoints(pts, rvec, np.zeros(3), crop_cam.K, None)
    expected = _project_cv2(pts, cam) @ A[:, :2].T + A[:, 2]
    np.testing.assert_allclose(seen.reshape(-1, 2), expected, atol=1e-9)
    np.testing.assert_allclose(A[:, :2] @ centre + A[:, 2], [31.5, 23.5], atol=1e-9)  # onto the middle
    if scale >= 1.0:  # (shrunken crops scale by the rounded image size)
        assert math.sqrt(abs(np.linalg.det(A[:, :2]))) == pytest.approx(scale, rel=1e-12)


def test_rolled_crop_shows_image_content_at_the_mapped_pixel_and_no_roll_is_the_plain_crop():
    cam = default_camera(160, 120, 150.0)
    ys, xs = np.mgrid[0:120, 0:160]
    p = np.array([97.0, 44.0])
    blob = np.exp(-((xs - p[0]) ** 2 + (ys - p[1]) ** 2) / (2 * 3.0**2))
    image = np.repeat((255 * blob)[..., None], 3, axis=2).astype(np.uint8)
    for scale in (0.5, 2.0):
        crop, _, A = zoom_crop(image, cam, np.array([90.0, 50.0]), scale, (64, 64), 40.0)
        w = crop[..., 0].astype(np.float64)
        cy, cx = np.mgrid[0:64, 0:64]
        centroid = np.array([(w * cx).sum(), (w * cy).sum()]) / w.sum()
        np.testing.assert_allclose(centroid, A[:, :2] @ p + A[:, 2], atol=0.15 * max(scale, 1.0))
        plain = zoom_crop(image, cam, np.array([90.0, 50.0]), scale, (64, 64))
        tiny = zoom_crop(image, cam, np.array([90.0, 50.0]), scale, (64, 64), 1e-9)
        np.testing.assert_allclose(tiny[2], plain[2], atol=1e-6)
        np.testing.assert_allclose(tiny[1].K, plain[1].K, atol=1e-6)
    with pytest.raises(KosnetError) as err:
        zoom_crop(image, cam, np.array([90.0, 50.0]), 1.0, (64, 64), math.nan)
    assert err.value.field == "roll_deg"


@pytest.mark.parametrize("seed", range(4))
def test_a_rolled_look_keeps_the_viewpoint_and_turns_the_inplane_angle(seed):
    from kosnet.decode.zoom import roll_histograms
    from kosnet.geometry import gaussian_histogram
    from kosnet.geometry.bins import circular_bins

    mug = load_object("mug")
    cam = CameraIntrinsics(300.0, 306.0, 160.0, 118.0, 320, 240)
    T = random_pose_in_view(np.random.default_rng(seed), (0.5, 0.9))
    truth = kos_from_pose(T, cam, mug)
    for roll in (-30.0, 15.0):
        _, crop_cam, A = zoom_crop(
            np.zeros((240, 320, 3), np.uint8), cam, truth.center_px, 1.6, (128, 128), roll
        )
        Rz = np.eye(4)
        Rz[:3, :3] = _roll(roll)
        seen = kos_from_pose(Rz @ T, crop_cam, mug)  # what the rolled crop camera sees
        assert _circ(seen.azimuth, truth.azimuth) < 1e-9 and abs(seen.elevation - truth.elevation) < 1e-9
        assert _circ(seen.inplane_x, truth.inplane_x + math.radians(roll)) < 1e-9
        centres = circular_bins(72)
        ip = gaussian_histogram(centres, seen.inplane_x, math.radians(3.0))
        det = Detection(
            object="mug",
            score=0.9,
            center_px=seen.center_px,
            center_cov_px2=np.eye(2),
            radius_px=seen.radius_px,
            radius_std_px=1.0,
            elevation_hist=np.ones(36),
            azimuth_hist=np.ones(72),
            inplane_x_hist=ip,
            north_px=seen.north_px,
            north_cov_px2=np.eye(2),
        )
        back = roll_histograms(crop_to_original(det, A), roll)
        np.testing.assert_allclose(back.center_px, truth.center_px, atol=1e-9)
        np.testing.assert_allclose(back.north_px, truth.north_px, atol=1e-9)
        assert back.radius_px == pytest.approx(truth.radius_px, rel=1e-12)
        expected = gaussian_histogram(centres, truth.inplane_x, math.radians(3.0))
        np.testing.assert_allclose(back.inplane_x_hist, expected, atol=1e-9)
    with pytest.raises(KosnetError) as err:
        roll_histograms(det, 12.0)  # not a whole number of 5-degree bins
    assert err.value.field == "zoom.rolls"
    # --zoom roll7 looks at -7 first: the message names the roll as typed, never the -7 looked at
    for roll, typed in ((-7.0, "roll7"), (7.0, "roll7"), (-12.345678, "roll12.345678")):
        with pytest.raises(KosnetError, match="multiples of the 5-degree in-plane bin") as err:
            roll_histograms(det, roll)
        assert str(err.value).endswith(f"found {typed} (a turn of {typed[4:]} degrees)")
        assert "-" not in str(err.value).split("found")[1]


def test_parse_zoom_reads_rolls_and_bad_rolls_name_the_field():
    from kosnet.decode.zoom import parse_zoom

    cfg = parse_zoom("1.4,1.8,mirror,roll15")
    assert cfg.zooms == (1.4, 1.8) and cfg.mirror and cfg.rolls == (-15.0, 15.0)
    assert parse_zoom("roll15,roll30").rolls == (-30.0, -15.0, 15.0, 30.0) and parse_zoom("roll15").enabled
    for bad in ("roll", "rollx", "roll0", "roll180"):
        with pytest.raises(KosnetError) as err:
            parse_zoom(bad, field="--zoom")
        assert err.value.field == "--zoom"
    for rolls, field in [
        ((0.0,), "zoom.rolls[0]"),
        ((15.0, math.nan), "zoom.rolls[1]"),
        ((200.0,), "zoom.rolls[0]"),
        ((15.0, 15.0), "zoom.rolls"),
        ("15", "zoom.rolls"),
    ]:
        with pytest.raises(KosnetError) as err:
            ZoomConfig(rolls=rolls)
        assert err.value.field == field


def test_rolled_looks_are_the_turned_crops_mapped_back(mug_scene):
    from kosnet.decode.predictor import Predictor

    image, cam, T = mug_scene
    predictor = Predictor("kosnet-kp7-small", zoom=ZoomConfig(zooms=(1.5,), rolls=(-15.0, 15.0)))
    first = Predictor("kosnet-kp7-small", zoom=ZoomConfig()).predict(image, cam, objects=["mug"]).view
    (looks,) = predictor.second_looks(image, cam, first.detections)
    assert [(look.zoom, look.roll_deg) for look in looks] == [
        (1.5, 0.0),
        (1.0, -15.0),
        (1.0, 15.0),
        (1.5, -15.0),
        (1.5, 15.0),
    ]
    truth = kos_from_pose(T, cam, load_object("mug"))
    scale = cam.letterboxed(128, 128)[1]
    for look in looks[1:]:
        crop, crop_cam, A = zoom_crop(
            image, cam, first.detections[0].center_px, scale * look.zoom, (128, 128), look.roll_deg
        )
        np.testing.assert_array_equal(look.crop, crop)
        np.testing.assert_allclose(look.crop_from_image, A)
        back = look.in_image
        np.testing.assert_allclose(
            back.inplane_x_hist, np.roll(look.detection.inplane_x_hist, -round(look.roll_deg / 5))
        )
        np.testing.assert_allclose(back.azimuth_hist, look.detection.azimuth_hist)
        assert np.linalg.norm(back.center_px - truth.center_px) < 4.0
        assert back.radius_px == pytest.approx(truth.radius_px, rel=0.15)
        # The network, shown the turned mug, reads the in-plane angle it reads unturned at that scale
        # (raw, that is 15 degrees away: the turn is undone). Unmagnified, this small mug's in-plane
        # angle is 35 degrees off in the first look already; magnified, it is within 5 of the truth.
        peak = math.radians(2.5 + 5 * int(np.argmax(back.inplane_x_hist)))
        unturned = first.detections[0] if look.zoom == 1.0 else looks[0].in_image
        assert _circ(peak, math.radians(2.5 + 5 * int(np.argmax(unturned.inplane_x_hist)))) < math.radians(10)
        raw = math.radians(2.5 + 5 * int(np.argmax(look.detection.inplane_x_hist)))
        assert _circ(raw, peak + math.radians(look.roll_deg)) < 1e-9
        if look.zoom > 1.0:
            assert _circ(peak, truth.inplane_x) < math.radians(10)
    (pooled,) = predictor.predict(image, cam, objects=["mug"]).view.detections
    expected = pool_detections([first.detections[0], *(look.in_image for look in looks)], 1.0)
    np.testing.assert_allclose(pooled.inplane_x_hist, expected.inplane_x_hist)
