"""CameraIntrinsics validation and K adjustments."""

import math

import numpy as np
import pytest

from kosnet.errors import CameraError
from kosnet.geometry import CameraIntrinsics


def test_k_and_json_round_trip():
    cam = CameraIntrinsics(600.0, 610.0, 319.5, 239.5, 640, 480)
    np.testing.assert_array_equal(cam.K, [[600.0, 0, 319.5], [0, 610.0, 239.5], [0, 0, 1]])
    assert CameraIntrinsics.from_json(cam.to_json()) == cam
    assert CameraIntrinsics.from_K(cam.K, 640, 480) == cam
    assert cam.focal_px == pytest.approx(math.sqrt(600 * 610))


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"fx": 0.0}, "camera.fx"),
        ({"fy": -1.0}, "camera.fy"),
        ({"fx": float("nan")}, "camera.fx"),
        ({"cx": float("inf")}, "camera.cx"),
        ({"cy": "abc"}, "camera.cy"),
        ({"width": 0}, "camera.width"),
        ({"height": 10.5}, "camera.height"),
        ({"width": True}, "camera.width"),
    ],
)
def test_invalid_camera_names_field(kwargs, field):
    args = {"fx": 600.0, "fy": 600.0, "cx": 319.5, "cy": 239.5, "width": 640, "height": 480} | kwargs
    with pytest.raises(CameraError) as info:
        CameraIntrinsics(**args)
    assert info.value.field == field
    assert field in str(info.value)


def test_from_json_missing_key_and_prefix():
    with pytest.raises(CameraError, match=r"views\[0\].camera.fx"):
        CameraIntrinsics.from_json({"fy": 1, "cx": 1, "cy": 1, "width": 2, "height": 2}, "views[0].camera")
    with pytest.raises(CameraError, match=r"doc.camera.fy"):
        CameraIntrinsics.from_json(
            {"fx": 1, "fy": -1, "cx": 1, "cy": 1, "width": 2, "height": 2}, "doc.camera"
        )


def test_scaling_keeps_pixel_centres():
    # A point that projects to pixel u in the original lands at (u + 0.5) * s - 0.5 after resizing.
    cam = CameraIntrinsics(500.0, 500.0, 100.0, 80.0, 200, 160)
    half = cam.scaled(0.5)
    p = np.array([[0.05, -0.02, 1.0]])
    u0 = cam.project(p)[0]
    u1 = half.project(p)[0]
    np.testing.assert_allclose(u1, (u0 + 0.5) * 0.5 - 0.5)
    assert half.size == (100, 80)


@pytest.mark.parametrize("scale", [0.5, 0.37, 1.7])
def test_scaling_to_a_size_that_is_not_a_whole_multiple_keeps_the_image_edges(scale):
    # 641 x 481 pixels at 0.5 are resized to 320 x 240 (cv2.resize's size): the scale applied is
    # 320/641 across and 240/481 down, so the image's outer edges (-0.5 and W - 0.5) stay the edges.
    cam = CameraIntrinsics(600.0, 590.0, 320.0, 240.0, 641, 481)
    small = cam.scaled(scale)
    assert small.size == (round(641 * scale), round(481 * scale))
    edges = np.array([[-0.5, -0.5], [640.5, 480.5]])
    rays = np.column_stack([(edges[:, 0] - cam.cx) / cam.fx, (edges[:, 1] - cam.cy) / cam.fy, np.ones(2)])
    np.testing.assert_allclose(small.project(rays), [[-0.5, -0.5], [small.width - 0.5, small.height - 0.5]])


def test_letterbox_and_crop():
    cam = CameraIntrinsics(500.0, 500.0, 319.5, 239.5, 640, 480)
    boxed, s, (px, py) = cam.letterboxed(128, 128)
    assert s == pytest.approx(0.2)
    assert (px, py) == (0, 16)
    p = np.array([[0.1, 0.05, 1.0]])
    np.testing.assert_allclose(boxed.project(p)[0], (cam.project(p)[0] + 0.5) * 0.2 - 0.5 + [0, 16])
    crop = cam.cropped(10, 20, 100, 100)
    np.testing.assert_allclose(crop.project(p)[0], cam.project(p)[0] - [10, 20])
