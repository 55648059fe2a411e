"""kos-detections/1: round trips, the Python API, and a table of malformed fields with their messages."""

from __future__ import annotations

import copy
import json
import math

import numpy as np
import pytest

from kosnet.errors import CameraError, KosnetError, PoseError, SchemaError
from kosnet.geometry import CameraIntrinsics
from kosnet.schema import (
    Detection,
    View,
    dumps,
    loads,
    parse_detections,
    parse_views,
)
from kosnet.schema.examples import example_detection, example_detection_doc, example_view_doc

DELETE = object()


def mutate(doc, path, value):
    """A deep copy of ``doc`` with the node at ``path`` replaced by ``value`` (or deleted)."""
    out = copy.deepcopy(doc)
    node = out
    for key in path[:-1]:
        node = node[key]
    if value is DELETE:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return out


def test_round_trip_is_exact():
    doc = example_view_doc(3)
    view = parse_detections(doc)
    assert view.to_json() == doc
    again = parse_detections(loads(dumps(view)))
    assert again == view
    assert json.dumps(again.to_json()) == json.dumps(view.to_json())


def test_round_trip_keeps_awkward_floats_bit_exact():
    doc = example_view_doc()
    det = doc["detections"][0]
    det["center_px"] = [0.1 + 0.2, 1.0 / 3.0]
    det["azimuth_hist"][5] = 5e-324  # the smallest subnormal
    det["radius_px"] = 41.20000000000001
    view = parse_detections(loads(json.dumps(doc)))
    out = view.to_json()["detections"][0]
    assert out["center_px"] == [0.1 + 0.2, 1.0 / 3.0]
    assert out["azimuth_hist"][5] == 5e-324
    assert out["radius_px"] == 41.20000000000001


def test_optional_fields_absent_and_null():
    doc = example_view_doc(north=False, pose_prior=False)
    del doc["world_from_camera"]
    view = parse_detections(doc)
    det = view.detections[0]
    assert det.north_px is None and det.north_cov_px2 is None
    assert det.cam_from_object is None and det.pose_covariance is None
    assert not det.has_north and not det.has_pose_prior
    np.testing.assert_array_equal(view.world_from_camera, np.eye(4))
    out = view.to_json()
    assert "north_px" not in out["detections"][0] and "cam_from_object" not in out["detections"][0]
    assert out["world_from_camera"] == np.eye(4).tolist()

    doc2 = example_view_doc(north=False, pose_prior=False)
    doc2["world_from_camera"] = None
    doc2["detections"][0]["north_px"] = None
    doc2["detections"][0]["north_cov_px2"] = None
    assert parse_detections(doc2) == view


def test_pose_without_covariance_is_allowed():
    doc = example_view_doc()
    del doc["detections"][0]["pose_covariance"]
    det = parse_detections(doc).detections[0]
    assert det.cam_from_object is not None and not det.has_pose_prior


def test_empty_detections_and_unknown_keys():
    doc = example_view_doc(0)
    doc["producer"] = {"anything": [1, 2, "x"]}
    doc["camera"]["model"] = "pinhole"
    view = parse_detections(doc)
    assert view.detections == ()
    assert "producer" not in view.to_json()


def test_arrays_are_float64_and_read_only():
    view = parse_detections(example_view_doc())
    det = view.detections[0]
    for arr in (
        det.center_px,
        det.center_cov_px2,
        det.azimuth_hist,
        det.pose_covariance,
        view.world_from_camera,
    ):
        assert arr.dtype == np.float64
        with pytest.raises(ValueError):
            arr[0] = 1.0
    with pytest.raises(AttributeError):
        det.score = 0.5  # type: ignore[misc]


def test_covariance_within_tolerance_is_symmetrised():
    doc = example_view_doc()
    doc["detections"][0]["center_cov_px2"] = [[2.0, 0.1], [0.1 + 1e-12, 1.9]]
    cov = parse_detections(doc).detections[0].center_cov_px2
    # (M + M^T) / 2: the off-diagonal pair becomes its mean, the diagonal is kept.
    np.testing.assert_allclose(cov, [[2.0, 0.1 + 0.5e-12], [0.1 + 0.5e-12, 1.9]], rtol=0, atol=1e-15)


def test_python_api_builds_and_validates():
    det = example_detection()
    rebuilt = Detection(**{f: getattr(det, f) for f in det.__dataclass_fields__})
    assert rebuilt == det
    view = View(camera=CameraIntrinsics(600, 600, 319.5, 239.5, 640, 480), detections=[det])
    assert isinstance(view.detections, tuple)
    assert parse_detections(view.to_json()) == view
    with pytest.raises(SchemaError, match=r"^score: expected"):
        Detection(**{**{f: getattr(det, f) for f in det.__dataclass_fields__}, "score": np.nan})
    with pytest.raises(SchemaError, match=r"^azimuth_hist: expected"):
        Detection(
            **{**{f: getattr(det, f) for f in det.__dataclass_fields__}, "azimuth_hist": np.array(["a"] * 8)}
        )
    with pytest.raises(SchemaError, match=r"^detections\[0\]: expected a Detection"):
        View(camera=view.camera, detections=[det.to_json()])
    with pytest.raises(SchemaError, match=r"^camera: expected a CameraIntrinsics"):
        View(camera={"fx": 1.0}, detections=[])


def test_equality_compares_arrays():
    a = parse_detections(example_view_doc())
    b = parse_detections(example_view_doc(azimuth_rad=2.0))
    assert a == parse_detections(example_view_doc())
    assert a != b
    assert a.detections[0] != b.detections[0]


def test_parse_views_list_single_and_passthrough():
    doc = example_view_doc()
    view = parse_detections(doc)
    assert parse_views(doc) == [view]
    assert parse_views([doc, view]) == [view, view]
    assert parse_views([]) == []
    with pytest.raises(SchemaError, match=r"^views: expected a list"):
        parse_views("nope")
    bad = mutate(doc, ("detections", 0, "score"), 2.0)
    with pytest.raises(SchemaError) as info:
        parse_views([doc, doc, bad])
    assert info.value.field == "views[2].detections[0].score"
    assert str(info.value).startswith(
        "views[2].detections[0].score: expected a finite number in [0, 1], found 2.0"
    )
    cam = mutate(doc, ("camera", "fy"), 0)
    with pytest.raises(CameraError, match=r"^views\[1\]\.camera\.fy: expected a finite positive number"):
        parse_views([doc, cam])
    pose = mutate(doc, ("world_from_camera", 0, 1), 0.3)
    with pytest.raises(PoseError, match=r"^views\[1\]\.world_from_camera: expected a rotation"):
        parse_views([doc, pose])


def test_message_example_from_the_contract():
    doc = example_view_doc(3)
    doc["detections"][2]["center_cov_px2"] = [[1.0, 2.0], [2.0, 1.0]]
    with pytest.raises(SchemaError) as info:
        parse_detections(doc)
    assert str(info.value).startswith(
        "detections[2].center_cov_px2: expected a symmetric positive-definite 2x2 matrix, found "
    )


NAN, INF = math.nan, math.inf
D = ("detections", 1)  # mutate the second detection so that the index shows in the path
NOT_ROT = [[1.0, 0.2, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
MIRROR = np.diag([1.0, 1.0, -1.0, 1.0]).tolist()
CASES = [
    # (path, new value or DELETE, error class, the field the message must start with)
    (("schema",), "kos-detections/2", SchemaError, "schema"),
    (("schema",), DELETE, SchemaError, "schema"),
    (("schema",), 1, SchemaError, "schema"),
    (("camera",), DELETE, CameraError, "camera"),
    (("camera",), [600.0], CameraError, "camera"),
    (("camera", "fx"), -1.0, CameraError, "camera.fx"),
    (("camera", "fx"), "600", CameraError, "camera.fx"),
    (("camera", "fx"), True, CameraError, "camera.fx"),
    (("camera", "fy"), INF, CameraError, "camera.fy"),
    (("camera", "cx"), NAN, CameraError, "camera.cx"),
    (("camera", "cy"), None, CameraError, "camera.cy"),
    (("camera", "width"), 640.5, CameraError, "camera.width"),
    (("camera", "width"), 0, CameraError, "camera.width"),
    (("camera", "height"), DELETE, CameraError, "camera.height"),
    (("camera", "height"), True, CameraError, "camera.height"),
    (("camera", "height"), 10**20, CameraError, "camera.height"),
    (("camera", "fx"), 6e302, CameraError, "camera.fx"),
    (("camera", "fy"), 1e-3, CameraError, "camera.fy"),
    (("camera", "cx"), 3e302, CameraError, "camera.cx"),
    (("world_from_camera", 0, 3), 1e300, PoseError, "world_from_camera"),
    (("world_from_camera",), NOT_ROT, PoseError, "world_from_camera"),
    (("world_from_camera",), MIRROR, PoseError, "world_from_camera"),
    (("world_from_camera", 3, 0), 0.5, PoseError, "world_from_camera[3]"),
    (("world_from_camera",), np.eye(3).tolist(), SchemaError, "world_from_camera"),
    (("world_from_camera", 0, 3), NAN, SchemaError, "world_from_camera[0][3]"),
    (("world_from_camera", 1), [0.0, 1.0, 0.0], SchemaError, "world_from_camera[1]"),
    (("world_from_camera",), "identity", SchemaError, "world_from_camera"),
    (("detections",), DELETE, SchemaError, "detections"),
    (("detections",), {}, SchemaError, "detections"),
    (("detections", 0), [1, 2], SchemaError, "detections[0]"),
    (D + ("object",), "", SchemaError, "detections[1].object"),
    (D + ("object",), 3, SchemaError, "detections[1].object"),
    (D + ("object",), "mu\ng", SchemaError, "detections[1].object"),
    (D + ("object",), DELETE, SchemaError, "detections[1].object"),
    (D + ("object",), "mug#2", SchemaError, "detections[1].object"),  # '#' numbers fused instances
    (D + ("score",), 1.5, SchemaError, "detections[1].score"),
    (D + ("score",), -0.1, SchemaError, "detections[1].score"),
    (D + ("score",), "0.9", SchemaError, "detections[1].score"),
    (D + ("score",), True, SchemaError, "detections[1].score"),
    (D + ("score",), NAN, SchemaError, "detections[1].score"),
    (D + ("score",), None, SchemaError, "detections[1].score"),
    (D + ("center_px",), [1.0], SchemaError, "detections[1].center_px"),
    (D + ("center_px",), [1.0, 2.0, 3.0], SchemaError, "detections[1].center_px"),
    (D + ("center_px",), ["a", 1.0], SchemaError, "detections[1].center_px[0]"),
    (D + ("center_px", 1), INF, SchemaError, "detections[1].center_px[1]"),
    (D + ("center_px", 1), 1e9, SchemaError, "detections[1].center_px"),
    (D + ("center_px",), "320,240", SchemaError, "detections[1].center_px"),
    (D + ("center_px",), {"u": 1, "v": 2}, SchemaError, "detections[1].center_px"),
    (D + ("center_px",), DELETE, SchemaError, "detections[1].center_px"),
    (D + ("center_cov_px2",), [[1.0, 2.0], [2.0, 1.0]], SchemaError, "detections[1].center_cov_px2"),
    (D + ("center_cov_px2",), [[1.0, 0.5], [0.0, 1.0]], SchemaError, "detections[1].center_cov_px2"),
    (D + ("center_cov_px2",), [[0.0, 0.0], [0.0, 0.0]], SchemaError, "detections[1].center_cov_px2"),
    (D + ("center_cov_px2",), [[-1.0, 0.0], [0.0, 1.0]], SchemaError, "detections[1].center_cov_px2"),
    (D + ("center_cov_px2",), [[1.0, 0.0], [0.0, 1e-300]], SchemaError, "detections[1].center_cov_px2"),
    (D + ("center_cov_px2",), [[1.0, 0.0]], SchemaError, "detections[1].center_cov_px2"),
    (D + ("center_cov_px2",), [[1.0, NAN], [NAN, 1.0]], SchemaError, "detections[1].center_cov_px2[0][1]"),
    (D + ("center_cov_px2",), [[1e13, 0.0], [0.0, 1.0]], SchemaError, "detections[1].center_cov_px2"),
    (D + ("center_cov_px2",), 2.0, SchemaError, "detections[1].center_cov_px2"),
    (D + ("north_cov_px2",), DELETE, SchemaError, "detections[1].north_cov_px2"),
    (D + ("north_px",), DELETE, SchemaError, "detections[1].north_px"),
    (D + ("north_px",), [1.0, 2.0, 3.0], SchemaError, "detections[1].north_px"),
    (D + ("north_cov_px2",), [[1.0, 3.0], [3.0, 1.0]], SchemaError, "detections[1].north_cov_px2"),
    (D + ("radius_px",), 0.0, SchemaError, "detections[1].radius_px"),
    (D + ("radius_px",), -41.2, SchemaError, "detections[1].radius_px"),
    (D + ("radius_px",), "41.2", SchemaError, "detections[1].radius_px"),
    (D + ("radius_px",), INF, SchemaError, "detections[1].radius_px"),
    (D + ("radius_px",), 1e-300, SchemaError, "detections[1].radius_px"),
    (D + ("radius_px",), 1e7, SchemaError, "detections[1].radius_px"),
    (D + ("radius_px",), [41.2], SchemaError, "detections[1].radius_px"),
    (D + ("radius_std_px",), 0.0, SchemaError, "detections[1].radius_std_px"),
    (D + ("radius_std_px",), -1.0, SchemaError, "detections[1].radius_std_px"),
    (D + ("radius_std_px",), False, SchemaError, "detections[1].radius_std_px"),
    (D + ("radius_std_px",), DELETE, SchemaError, "detections[1].radius_std_px"),
    (D + ("elevation_hist",), [1.0, 1.0, 1.0], SchemaError, "detections[1].elevation_hist"),
    (D + ("elevation_hist",), [], SchemaError, "detections[1].elevation_hist"),
    (D + ("elevation_hist",), [0.0] * 36, SchemaError, "detections[1].elevation_hist"),
    (D + ("elevation_hist", 7), -0.5, SchemaError, "detections[1].elevation_hist[7]"),
    (D + ("elevation_hist", 7), NAN, SchemaError, "detections[1].elevation_hist[7]"),
    (D + ("azimuth_hist", 70), INF, SchemaError, "detections[1].azimuth_hist[70]"),
    (D + ("azimuth_hist", 3), "0.1", SchemaError, "detections[1].azimuth_hist[3]"),
    (D + ("azimuth_hist", 3), True, SchemaError, "detections[1].azimuth_hist[3]"),
    (D + ("azimuth_hist", 3), None, SchemaError, "detections[1].azimuth_hist[3]"),
    (D + ("azimuth_hist", 3), [0.1], SchemaError, "detections[1].azimuth_hist[3]"),
    (D + ("azimuth_hist",), [1e308] * 72, SchemaError, "detections[1].azimuth_hist"),
    (D + ("azimuth_hist",), [1.0] * 5000, SchemaError, "detections[1].azimuth_hist"),
    (D + ("azimuth_hist",), 5.0, SchemaError, "detections[1].azimuth_hist"),
    (D + ("azimuth_hist",), DELETE, SchemaError, "detections[1].azimuth_hist"),
    (D + ("inplane_x_hist",), {"0": 1.0}, SchemaError, "detections[1].inplane_x_hist"),
    (D + ("inplane_x_hist", 0), 10**400, SchemaError, "detections[1].inplane_x_hist[0]"),
    (D + ("cam_from_object",), NOT_ROT, PoseError, "detections[1].cam_from_object"),
    (D + ("cam_from_object",), np.zeros((3, 4)).tolist(), SchemaError, "detections[1].cam_from_object"),
    (D + ("cam_from_object", 2, 3), NAN, SchemaError, "detections[1].cam_from_object[2][3]"),
    (D + ("cam_from_object",), DELETE, SchemaError, "detections[1].cam_from_object"),
    (D + ("cam_from_object", 0, 0), 1e300, PoseError, "detections[1].cam_from_object"),
    (D + ("cam_from_object", 2, 3), -0.7, SchemaError, "detections[1].cam_from_object"),  # behind
    (D + ("cam_from_object", 2, 3), 0.0, SchemaError, "detections[1].cam_from_object"),
    (D + ("pose_covariance",), np.eye(5).tolist(), SchemaError, "detections[1].pose_covariance"),
    (D + ("pose_covariance",), (-np.eye(6)).tolist(), SchemaError, "detections[1].pose_covariance"),
    (D + ("pose_covariance",), np.ones((6, 6)).tolist(), SchemaError, "detections[1].pose_covariance"),
]


@pytest.mark.parametrize(
    ("path", "value", "cls", "field"), CASES, ids=[f"{c[3]}-{i}" for i, c in enumerate(CASES)]
)
def test_malformed_field_is_named(path, value, cls, field):
    doc = mutate(example_view_doc(2), path, value)
    with pytest.raises(cls) as info:
        parse_detections(doc)
    err = info.value
    assert isinstance(err, KosnetError) and isinstance(err, ValueError)
    assert err.field == field
    message = str(err)
    assert message.startswith(f"{field}: expected "), message
    assert ", found " in message
    assert "\n" not in message
    assert len(message) < 400


@pytest.mark.parametrize("doc", [None, [], "kos-detections/1", 3.5, True, [example_view_doc()]])
def test_unknown_top_level_types(doc):
    with pytest.raises(SchemaError, match=r"^document: expected a kos-detections/1 document"):
        parse_detections(doc)


def test_from_json_field_default_and_prefix():
    bad = example_detection_doc()
    bad["score"] = -1
    with pytest.raises(SchemaError, match=r"^detection\.score: "):
        Detection.from_json(bad)
    with pytest.raises(SchemaError, match=r"^x\[3\]\.score: "):
        Detection.from_json(bad, "x[3]")
