"""Shared test helpers: cameras, random poses, numerical derivatives on the manifold."""

from __future__ import annotations

import math

import numpy as np

from kosnet.geometry import CameraIntrinsics
from kosnet.geometry.se3 import exp_se3, retract, so3_exp


def default_camera(width: int = 640, height: int = 480, f: float = 600.0) -> CameraIntrinsics:
    """A pinhole camera with the principal point at the image centre."""
    return CameraIntrinsics(f, f, (width - 1) / 2.0, (height - 1) / 2.0, width, height)


def anisotropic_camera() -> CameraIntrinsics:
    """A camera with fx != fy and an off-centre principal point: a square camera hides fx / fy mix-ups
    (fx used where sqrt(fx fy) or fy belongs), this one does not."""
    return CameraIntrinsics(600.0, 540.0, 331.7, 228.4, 640, 480)


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A uniformly random rotation matrix."""
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def random_pose_in_view(rng: np.random.Generator, distance: tuple[float, float] = (0.4, 1.2)) -> np.ndarray:
    """A random cam_from_obj with the object in front of the camera, near the optical axis."""
    T = np.eye(4)
    T[:3, :3] = random_rotation(rng)
    z = rng.uniform(*distance)
    T[:3, 3] = [rng.uniform(-0.2, 0.2) * z, rng.uniform(-0.15, 0.15) * z, z]
    return T


def look_at_pose(viewpoint_obj: np.ndarray, distance: float, roll_rad: float = 0.0) -> np.ndarray:
    """cam_from_obj for a camera at ``distance * viewpoint_obj`` (object frame) looking at O."""
    v = np.asarray(viewpoint_obj, dtype=np.float64)
    v = v / np.linalg.norm(v)
    z_cam = -v  # optical axis in the object frame
    up = np.array([0.0, 0.0, 1.0]) if abs(v[2]) < 0.99 else np.array([1.0, 0.0, 0.0])
    x_cam = np.cross(z_cam, up)
    x_cam /= np.linalg.norm(x_cam)
    y_cam = np.cross(z_cam, x_cam)
    obj_R_cam = np.stack([x_cam, y_cam, z_cam], axis=1)
    obj_R_cam = obj_R_cam @ so3_exp(np.array([0.0, 0.0, roll_rad]))
    T = np.eye(4)
    T[:3, :3] = obj_R_cam.T
    T[:3, 3] = -obj_R_cam.T @ (distance * v)
    return T


def numerical_jacobian(fun, T: np.ndarray, eps: float = 1e-6, wrap_rows: tuple[int, ...] = ()) -> np.ndarray:
    """Central-difference Jacobian of ``fun(T)`` w.r.t. the right-perturbation tangent of T.

    Rows listed in ``wrap_rows`` are angles: their differences are wrapped to (-pi, pi].
    """
    f0 = np.asarray(fun(T), dtype=np.float64)
    J = np.zeros((f0.size, 6))
    for j in range(6):
        e = np.zeros(6)
        e[j] = eps
        plus = np.asarray(fun(retract(T, e)), dtype=np.float64)
        d = plus - np.asarray(fun(retract(T, -e)), dtype=np.float64)
        for r in wrap_rows:
            d[r] = (d[r] + math.pi) % (2 * math.pi) - math.pi
        J[:, j] = d / (2 * eps)
    return J


__all__ = [
    "anisotropic_camera",
    "default_camera",
    "exp_se3",
    "look_at_pose",
    "numerical_jacobian",
    "random_pose_in_view",
    "random_rotation",
]
