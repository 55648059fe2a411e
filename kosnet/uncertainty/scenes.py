"""Reference cameras and poses for finite differences (used by the CLI, examples, benchmarks, tests).

The defaults of :mod:`kosnet.uncertainty` are calibrated at the reference set-up: a 128 x 128 image
with f = 1.2 x width (a ~45 deg field of view) and an object about half a metre away.
"""

from __future__ import annotations

import math

import numpy as np

from kosnet.errors import field_error
from kosnet.geometry.camera import CameraIntrinsics
from kosnet.geometry.kos import viewpoint_vector
from kosnet.geometry.se3 import so3_exp
from kosnet.uncertainty.errors import UncertaintyError

__all__ = ["reference_camera", "orbit_pose", "fd_camera"]


def reference_camera(
    width: int = 128, height: int | None = None, focal_ratio: float = 1.2
) -> CameraIntrinsics:
    """A centred pinhole camera with f = ``focal_ratio`` x width (128 x 128, f = 153.6 px by default)."""
    height = width if height is None else height
    f = focal_ratio * width
    return CameraIntrinsics(f, f, (width - 1) / 2.0, (height - 1) / 2.0, width, height)


def fd_camera(camera: CameraIntrinsics, long_side: int = 128) -> CameraIntrinsics:
    """``camera`` resized so that its longer side is about ``long_side`` pixels (aspect kept).

    Rendering the finite differences at this size gives the same information as rendering at full
    size (the differences are averaged onto a ``grid_px`` grid anyway) for a fraction of the cost.
    """
    if isinstance(long_side, bool) or not isinstance(long_side, int) or long_side < 8:
        raise field_error(UncertaintyError, "long_side", "an integer >= 8", long_side)
    s = long_side / max(camera.width, camera.height)
    return camera if abs(s - 1.0) < 1e-12 else camera.scaled(s)


def orbit_pose(
    azimuth_rad: float, elevation_rad: float, distance_m: float, roll_rad: float = 0.0
) -> np.ndarray:
    """``cam_from_obj`` of a camera on the viewing sphere of the object, looking at its origin O.

    The camera sits at ``distance_m * v`` with v = (cos el cos az, cos el sin az, sin el) in the
    object frame, so :func:`~kosnet.geometry.kos_from_pose` returns these azimuth and elevation. With
    ``roll_rad = 0`` the object's +z axis points up in the image (image -y); at the poles the image
    up direction is the object's +x axis instead.

    Args:
        azimuth_rad, elevation_rad: viewpoint angles (radians), elevation in [-pi/2, pi/2].
        distance_m: |t| in metres, > 0.
        roll_rad: rotation of the camera about its optical axis (radians).

    Returns:
        (4, 4) float64 rigid transform, O on the optical axis at depth ``distance_m``.
    """
    if not (math.isfinite(distance_m) and distance_m > 0.0):
        raise field_error(UncertaintyError, "distance_m", "a finite distance > 0", distance_m)
    if not (math.isfinite(elevation_rad) and abs(elevation_rad) <= math.pi / 2 + 1e-12):
        raise field_error(UncertaintyError, "elevation_rad", "an angle in [-pi/2, pi/2]", elevation_rad)
    v = viewpoint_vector(float(azimuth_rad), float(elevation_rad))
    z_cam = -v  # optical axis, object frame
    up = np.array([0.0, 0.0, 1.0]) if abs(v[2]) < 0.999 else np.array([1.0, 0.0, 0.0])
    x_cam = np.cross(z_cam, up)
    x_cam /= np.linalg.norm(x_cam)
    y_cam = np.cross(z_cam, x_cam)
    obj_R_cam = np.stack([x_cam, y_cam, z_cam], axis=1) @ so3_exp(np.array([0.0, 0.0, float(roll_rad)]))
    T = np.eye(4)
    T[:3, :3] = obj_R_cam.T
    T[:3, 3] = [0.0, 0.0, float(distance_m)]
    return T
