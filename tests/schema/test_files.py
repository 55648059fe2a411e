"""CAM.json, POSE.json and VIEWS.json files."""

from __future__ import annotations

import json

import numpy as np
import pytest

from kosnet.errors import CameraError, PoseError, SchemaError
from kosnet.geometry import CameraIntrinsics
from kosnet.schema import parse_detections, pose_file_json, read_camera_file, read_pose_file, read_views_file
from kosnet.schema.examples import example_view_doc

CAM = {"fx": 600.0, "fy": 610.0, "cx": 319.5, "cy": 239.5, "width": 640, "height": 480}


def write(tmp_path, name, obj):
    path = tmp_path / name
    path.write_text(obj if isinstance(obj, str) else json.dumps(obj))
    return path


def test_camera_file(tmp_path):
    cam = read_camera_file(write(tmp_path, "CAM.json", CAM))
    assert cam == CameraIntrinsics(600.0, 610.0, 319.5, 239.5, 640, 480)
    assert cam.to_json() == CAM


@pytest.mark.parametrize(
    ("doc", "cls", "message"),
    [
        ({**CAM, "fx": -1.0}, CameraError, "CAM.json: fx: expected a finite positive number, found -1.0"),
        ({**CAM, "fx": "600"}, CameraError, "CAM.json: fx: expected a finite positive number, found '600'"),
        ({k: v for k, v in CAM.items() if k != "height"}, CameraError, "CAM.json: height: expected"),
        ({**CAM, "width": 0}, CameraError, "CAM.json: width: expected a positive integer"),
        ([1, 2], CameraError, "CAM.json: camera: expected an object"),
        ("{", SchemaError, "CAM.json: invalid JSON at line 1"),
    ],
)
def test_bad_camera_file(tmp_path, doc, cls, message):
    path = write(tmp_path, "CAM.json", doc)
    with pytest.raises(cls) as info:
        read_camera_file(path)
    assert str(info.value).startswith(f"{tmp_path}/{message}"), str(info.value)


def test_pose_file(tmp_path):
    T = np.eye(4)
    T[:3, 3] = [0.1, -0.2, 0.9]
    path = write(tmp_path, "POSE.json", pose_file_json(T))
    np.testing.assert_array_equal(read_pose_file(path), T)


@pytest.mark.parametrize(
    ("doc", "cls", "message"),
    [
        ({}, SchemaError, "POSE.json: cam_from_object: expected a 4x4 pose (required), found nothing"),
        ({"cam_from_object": np.eye(3).tolist()}, SchemaError, "POSE.json: cam_from_object: expected a 4x4"),
        ({"cam_from_object": (2 * np.eye(4)).tolist()}, PoseError, "POSE.json: cam_from_object[3]: expected"),
        (
            {"cam_from_object": np.diag([2.0, 1, 1, 1]).tolist()},
            PoseError,
            "POSE.json: cam_from_object: expected",
        ),
        ([np.eye(4).tolist()], SchemaError, "POSE.json: document: expected an object"),
    ],
)
def test_bad_pose_file(tmp_path, doc, cls, message):
    path = write(tmp_path, "POSE.json", doc)
    with pytest.raises(cls) as info:
        read_pose_file(path)
    assert str(info.value).startswith(f"{tmp_path}/{message}"), str(info.value)


def test_views_file(tmp_path):
    docs = [example_view_doc(), example_view_doc(2)]
    views = read_views_file(write(tmp_path, "VIEWS.json", docs))
    assert views == [parse_detections(d) for d in docs]
    docs[1]["detections"][1]["score"] = None
    with pytest.raises(
        SchemaError, match=r"VIEWS\.json: views\[1\]\.detections\[1\]\.score: expected a value"
    ):
        read_views_file(write(tmp_path, "VIEWS.json", docs))
