"""OpenCV-exact OpenGL projection (pure numpy; no GL).

The renderer draws directly in the OpenCV camera frame (x right, y down, z forward, metres). A camera
point p = (x, y, z) lands at the pixel ``u = fx x / z + cx``, ``v = fy y / z + cy`` with pixel centres at
integers, exactly like ``cv2.projectPoints`` without distortion. OpenGL's viewport maps normalised device
coordinates [-1, 1] onto pixel *edges*, and covers a pixel when its centre, at window coordinate
``i + 0.5``, lies inside a triangle. So in window coordinates x_win = u + 0.5, and

    x_ndc = 2 (u + 0.5) / W - 1,          y_ndc = 1 - 2 (v + 0.5) / H   (GL rows grow upwards),

which is the usual K-to-OpenGL matrix with the principal point shifted by half a pixel: (cx + 0.5,
cy + 0.5). Without the shift, geometry lands half a pixel up and to the left of OpenCV. Because the GL
image is bottom-up, the renderer flips rows on readback.

Depth: clip w = z, and [near, far] map to NDC z in [-1, 1] for the depth test only; the metric depth
output is the camera-space z interpolated per pixel and written to a float target.
"""

from __future__ import annotations

import math

import numpy as np

from kosnet.geometry.camera import CameraIntrinsics

__all__ = ["projection_matrix", "depth_range"]

# Margins around the scene's depth range: relative, then absolute (metres).
_RANGE_MARGIN = 1e-3
_RANGE_ABS_M = 1e-6
# The nearest plane allowed, as a fraction of the far plane, for geometry that reaches behind the
# camera: keeps 24-bit depth resolution at about 1e-4 of the far distance.
_MIN_NEAR_FRACTION = 1e-3


def projection_matrix(camera: CameraIntrinsics, near: float, far: float) -> np.ndarray:
    """The 4x4 float64 matrix taking OpenCV camera-frame points to OpenGL clip coordinates.

    Args:
        camera: intrinsics; width and height give the viewport.
        near, far: depth-test clip planes in metres along the camera z axis, 0 < near < far.

    Returns:
        P (4, 4) with clip = P @ [x, y, z, 1] for a camera-frame point in metres, clip w = z.
    """
    if not (0.0 < near < far) or not (math.isfinite(near) and math.isfinite(far)):
        raise ValueError(f"near/far: expected 0 < near < far, found {near}, {far}")
    W, H = camera.width, camera.height
    a = (far + near) / (far - near)
    b = -2.0 * far * near / (far - near)
    return np.array(
        [
            [2.0 * camera.fx / W, 0.0, 2.0 * (camera.cx + 0.5) / W - 1.0, 0.0],
            [0.0, -2.0 * camera.fy / H, 1.0 - 2.0 * (camera.cy + 0.5) / H, 0.0],
            [0.0, 0.0, a, b],
            [0.0, 0.0, 1.0, 0.0],
        ],
        dtype=np.float64,
    )


def depth_range(spheres_cam: np.ndarray) -> tuple[float, float]:
    """Near and far planes that enclose bounding spheres given in the camera frame.

    Args:
        spheres_cam: (N, 4) rows (x, y, z, radius) in metres, camera frame.

    Returns:
        (near, far) in metres: the spheres' z range with a small margin. Geometry that reaches behind
        the camera is clipped at ``near = far * 1e-3``; with nothing in front of the camera, (0.01, 1).
        Rows with a non-finite entry are skipped, so that one broken sphere cannot clip the others.
    """
    s = np.asarray(spheres_cam, dtype=np.float64).reshape(-1, 4)
    s = s[np.isfinite(s).all(axis=1)]
    if len(s) == 0:
        return 0.01, 1.0
    z_lo = s[:, 2] - s[:, 3]
    z_hi = s[:, 2] + s[:, 3]
    far = float(z_hi.max())
    if not math.isfinite(far) or far <= 0.0:
        return 0.01, 1.0
    far = far * (1.0 + _RANGE_MARGIN) + _RANGE_ABS_M
    near = float(z_lo.min()) * (1.0 - _RANGE_MARGIN) - _RANGE_ABS_M
    near = max(near, far * _MIN_NEAR_FRACTION)
    return near, far
