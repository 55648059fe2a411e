"""Edge refinement of the distance: the edge score, the rendered outline, the refinement, the Predictor."""

import math
from dataclasses import replace

import cv2
import numpy as np
import pytest

from kosnet.decode.refine import EdgeRefineConfig, edge_scores, refine_distance, silhouette_outline
from kosnet.errors import KosnetError, WeightsError
from kosnet.geometry import CameraIntrinsics, kos_from_pose
from kosnet.objects import load_object
from kosnet.schema import Detection
from tests.helpers import look_at_pose


def _render_depth():
    from kosnet.render import Renderer, Scene, SceneObject

    renderers = {}

    def depth(obj, T, camera):
        key = (camera.width, camera.height, camera.fx, camera.cx)
        renderers.setdefault(key, Renderer(camera))
        scene = Scene(objects=[SceneObject(obj, T, color=obj.color)], background=(0.0, 0.0, 0.0))
        return renderers[key].render(scene, ssaa=1).depth

    return depth


def _disc_image(center, radius, size=96, ss=8):
    """An anti-aliased bright disc on a dark background (area-averaged from a supersampled mask)."""
    big = np.zeros((size * ss, size * ss), np.uint8)
    c = (np.asarray(center) + 0.5) * ss - 0.5
    cv2.circle(big, (round(c[0] * 16), round(c[1] * 16)), round(radius * ss * 16), 255, -1, cv2.LINE_8, 4)
    small = cv2.resize(big, (size, size), interpolation=cv2.INTER_AREA)
    return np.repeat(small[..., None], 3, axis=2)


def test_edge_scores_peak_where_the_scaled_outline_meets_the_edge():
    center, radius = np.array([47.3, 45.8]), 20.0
    image = _disc_image(center, radius)
    angles = np.linspace(0, 2 * math.pi, 200, endpoint=False)
    normals = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    points = center + 18.0 * normals  # an outline 10% too small
    scales = np.linspace(0.9, 1.3, 161)
    scores = edge_scores(image, center, points, normals, scales)
    assert scales[int(np.argmax(scores))] == pytest.approx(radius / 18.0, abs=0.006)
    assert scores.max() > 5 * scores[0]  # off the edge the gradient is small
    # the normals' sign does not matter (absolute derivative), nor the channels' count
    flipped = edge_scores(image[..., 0], center, points, -normals, scales)
    np.testing.assert_allclose(flipped, scores / 3, rtol=1e-9)


def test_the_outline_of_a_plate_seen_face_on_is_its_projected_rim():
    plate = load_object("plate")
    cam = CameraIntrinsics(150.0, 150.0, 63.5, 63.5, 128, 128)
    T = look_at_pose(np.array([0.0, 0.0, 1.0]), 0.9)  # looking down its axis
    points, normals = silhouette_outline(_render_depth(), plate, T, cam, supersample=4)
    rim = float(np.max(np.linalg.norm(plate.mesh.vertices[:, :2], axis=1)))
    center = kos_from_pose(T, cam, plate).center_px
    # the rim's nearest point is at depth d - top (the plate's top face towards the camera)
    top = float(plate.bbox[1, 2])
    expected = cam.fx * rim / (0.9 - top)
    distances = np.linalg.norm(points - center, axis=1)
    assert np.median(distances) == pytest.approx(expected, abs=0.3)
    outward = np.einsum("ij,ij->i", normals, (points - center) / distances[:, None])
    assert np.all(np.abs(outward) > 0.9)  # normals across the outline


def _mug_case(distance_error, background=(0.15, 0.2, 0.55)):
    from kosnet.render import Renderer, Scene, SceneObject

    mug = load_object("mug")
    cam = CameraIntrinsics(160.0, 160.0, 66.2, 61.7, 128, 128)
    T = look_at_pose(np.array([0.6, -0.5, 0.45]), 0.6, roll_rad=0.2)
    scene = Scene(objects=[SceneObject(mug, T, color=(0.8, 0.5, 0.2))], background=background)
    image = Renderer(cam).render(scene).rgb
    off = T.copy()
    off[:3, 3] *= 1.0 + distance_error
    kos = kos_from_pose(off, cam, mug)
    det = Detection(
        object="mug", score=0.9, center_px=kos.center_px, center_cov_px2=np.eye(2), radius_px=kos.radius_px,
        radius_std_px=0.5, elevation_hist=np.ones(36), azimuth_hist=np.ones(72), inplane_x_hist=np.ones(72),
        cam_from_object=off,
    )
    return mug, cam, T, image, det


@pytest.mark.parametrize("distance_error", [-0.05, 0.04])
def test_refinement_recovers_a_distance_that_is_a_few_percent_off(distance_error):
    mug, cam, T, image, det = _mug_case(distance_error)
    config = EdgeRefineConfig(enabled=True, prior_weight=0.0)
    out = refine_distance(image, cam, det, mug, config, _render_depth())
    d_true = np.linalg.norm(T[:3, 3])
    d_new = np.linalg.norm(out.detection.cam_from_object[:3, 3])
    assert abs(d_new - d_true) < 0.004 * d_true  # from 4-5% off to within 0.4%
    assert out.scale == pytest.approx(1.0 + distance_error, abs=0.01)
    np.testing.assert_allclose(out.detection.cam_from_object[:3, :3], det.cam_from_object[:3, :3])
    ray = det.cam_from_object[:3, 3] / np.linalg.norm(det.cam_from_object[:3, 3])
    np.testing.assert_allclose(out.detection.cam_from_object[:3, 3] / d_new, ray, atol=1e-12)  # same ray
    assert out.detection.radius_px == pytest.approx(kos_from_pose(T, cam, mug).radius_px, rel=0.005)
    # A strong prior keeps the network's distance.
    strong = EdgeRefineConfig(enabled=True, prior_weight=1e3)
    kept = refine_distance(image, cam, det, mug, strong, _render_depth())
    assert kept.scale == 1.0 and kept.detection is det


def test_an_outline_mostly_outside_the_image_keeps_the_distance():
    mug, cam, T, image, det = _mug_case(0.03)
    far_left = det.cam_from_object.copy()
    far_left[0, 3] -= 0.3  # the mug beyond the image's left border, most of it outside
    from dataclasses import replace

    det = replace(det, cam_from_object=far_left)
    out = refine_distance(image, cam, det, mug, EdgeRefineConfig(enabled=True), _render_depth())
    assert out.scale == 1.0 and out.scores is None and out.detection is det
    with pytest.raises(KosnetError) as err:
        no_pose = replace(det, cam_from_object=None)
        refine_distance(image, cam, no_pose, mug, EdgeRefineConfig(), _render_depth())
    assert err.value.field == "cam_from_object"


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"enabled": 1}, "edge_refine.enabled"),
        ({"prior_weight": -0.1}, "edge_refine.prior_weight"),
        ({"prior_weight": math.nan}, "edge_refine.prior_weight"),
        ({"prior_sigma": 0.0}, "edge_refine.prior_sigma"),
        ({"prior_weight": 1e308}, "edge_refine.prior_weight"),  # overflowed the prior's penalty
        ({"prior_weight": 1.0000001e6}, "edge_refine.prior_weight"),
        ({"prior_sigma": 1e-300}, "edge_refine.prior_sigma"),
        ({"max_change": 0.9}, "edge_refine.max_change"),
        ({"steps": 80}, "edge_refine.steps"),
        ({"steps": 2.5}, "edge_refine.steps"),
        ({"supersample": 0}, "edge_refine.supersample"),
        ({"min_inside": 1.5}, "edge_refine.min_inside"),
        ({"blur_sigma_px": True}, "edge_refine.blur_sigma_px"),
    ],
)
def test_bad_refine_settings_name_the_field(kwargs, field):
    with pytest.raises(KosnetError) as err:
        EdgeRefineConfig(**kwargs)
    assert err.value.field == field


def test_the_largest_prior_keeps_the_distance_without_overflow():
    from kosnet.decode.refine import choose_scale

    weakest = EdgeRefineConfig(enabled=True, prior_weight=1e6, prior_sigma=1e-6, max_change=0.5, steps=1001)
    scales = weakest.scales
    scores = 1e3 * (1.0 + np.cos(8.0 * (scales - 1.2)))  # peaks away from 1: only the prior keeps 1
    with np.errstate(all="raise"):
        assert choose_scale(scores, scales, weakest.prior_weight, weakest.prior_sigma) == 1.0
        assert choose_scale(scores, scales, 0.0, weakest.prior_sigma) != 1.0
    expected = r"edge_refine.prior_weight: expected a finite number >= 0 and <= 1e\+06"
    with pytest.raises(KosnetError, match=expected):
        EdgeRefineConfig(prior_weight=1e308)


def test_the_predictor_refines_the_shipped_networks_distance(tmp_path):
    from kosnet.decode.predictor import Predictor, resolve_weights
    from tests.decode.test_predictor import with_sidecar_entry

    mug, cam, T, image, _ = _mug_case(0.0, background=(0.35, 0.4, 0.45))
    looks = Predictor("kosnet-kp7-small").zoom_config  # the shipped second looks: a centre within a pixel
    plain = Predictor("kosnet-kp7-small", zoom=looks, edge_refine=EdgeRefineConfig())
    (d0,) = plain.predict(image, cam, objects=["mug"]).view.detections
    sidecar = with_sidecar_entry(resolve_weights("kosnet-kp7-small"), tmp_path, "edge_refine",
                                 {"enabled": True, "prior_weight": 0.0})
    refined = Predictor(sidecar, zoom=looks)
    assert refined.edge_refine == EdgeRefineConfig(enabled=True, prior_weight=0.0)
    (d1,) = refined.predict(image, cam, objects=["mug"]).view.detections
    d_true = np.linalg.norm(T[:3, 3])
    err0 = abs(np.linalg.norm(d0.cam_from_object[:3, 3]) - d_true)
    err1 = abs(np.linalg.norm(d1.cam_from_object[:3, 3]) - d_true)
    assert err1 <= err0 + 1e-4 and err1 < 0.015 * d_true  # 7 mm off, left there (this scene's peak is 1)
    np.testing.assert_allclose(d1.cam_from_object[:3, :3], d0.cam_from_object[:3, :3])
    # The same detection 4% too far is pulled back to the edges' distance.
    far_pose = d0.cam_from_object.copy()
    far_pose[:3, 3] *= 1.04
    far = refined.refine(image, cam, replace(d0, cam_from_object=far_pose)).detection
    err_far = abs(np.linalg.norm(far_pose[:3, 3]) - d_true)
    err_back = abs(np.linalg.norm(far.cam_from_object[:3, 3]) - d_true)
    assert err_far > 0.03 * d_true and err_back < 0.5 * err_far
    (tmp_path / "b").mkdir()
    with pytest.raises(WeightsError) as err:
        Predictor(with_sidecar_entry(resolve_weights("kosnet-kp7-small"), tmp_path / "b", "edge_refine",
                                     {"weight": 1.0}))
    assert err.value.field == "edge_refine.weight"


def test_without_a_renderer_the_predictor_keeps_the_networks_distance(caplog):
    from kosnet.decode.predictor import Predictor
    from kosnet.errors import RenderError

    mug, cam, T, image, _ = _mug_case(0.0, background=(0.35, 0.4, 0.45))
    looks = Predictor("kosnet-kp7-small").zoom_config
    plain = Predictor("kosnet-kp7-small", zoom=looks, edge_refine=EdgeRefineConfig())
    (expected,) = plain.predict(image, cam, objects=["mug"]).view.detections
    predictor = Predictor("kosnet-kp7-small", zoom=looks, edge_refine=EdgeRefineConfig(enabled=True))

    def no_egl(*_):
        raise RenderError("EGL: no display (a test's stand-in)", field="renderer")

    predictor.render_depth = no_egl
    with caplog.at_level("WARNING", logger="kosnet.decode.predictor"):
        (det,) = predictor.predict(image, cam, objects=["mug"]).view.detections
    np.testing.assert_allclose(det.cam_from_object, expected.cam_from_object)
    assert not predictor.edge_refine.enabled
    assert sum("edge refinement turned off" in r.message for r in caplog.records) == 1
