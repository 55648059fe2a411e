"""Reference rasterisation for the renderer tests: triangles projected with ``cv2.projectPoints``."""

from __future__ import annotations

import cv2
import numpy as np

from kosnet.geometry.camera import CameraIntrinsics

__all__ = ["make_pose", "project_vertices", "reference_coverage", "centroid", "sphere_depth"]


def make_pose(rotvec=(0.0, 0.0, 0.0), t=(0.0, 0.0, 0.5)) -> np.ndarray:
    """cam_from_obj from a rotation vector (rad) and a translation (m)."""
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.asarray(rotvec, dtype=np.float64).reshape(3, 1))[0]
    T[:3, 3] = t
    return T


def project_vertices(vertices: np.ndarray, cam_from_obj: np.ndarray, camera: CameraIntrinsics) -> np.ndarray:
    """(N, 2) pixels of object-frame vertices, by OpenCV (no distortion)."""
    rvec, _ = cv2.Rodrigues(np.asarray(cam_from_obj[:3, :3], dtype=np.float64))
    pts, _ = cv2.projectPoints(
        np.asarray(vertices, dtype=np.float64), rvec, cam_from_obj[:3, 3].astype(np.float64), camera.K, None
    )
    return pts.reshape(-1, 2)


def reference_coverage(
    mesh, cam_from_obj: np.ndarray, camera: CameraIntrinsics, supersample: int = 8
) -> np.ndarray:
    """(H, W) float coverage in [0, 1]: the union of the projected triangles on an S x S sub-grid.

    Sample (j, k) of output pixel (x, y) sits at ((j + 0.5) / S - 0.5 + x, (k + 0.5) / S - 0.5 + y):
    a regular grid over the pixel's square [x - 0.5, x + 0.5] x [y - 0.5, y + 0.5]. A sample is
    covered when it lies inside a triangle projected with ``cv2.projectPoints`` (edge functions).
    """
    S = supersample
    W, H = camera.width, camera.height
    uv = project_vertices(mesh.vertices, cam_from_obj, camera)
    hi = np.zeros((H * S, W * S), bool)
    p = (uv + 0.5) * S - 0.5  # vertices in sample-grid coordinates (sample centres at integers)
    for a, b, c in p[np.asarray(mesh.faces)]:
        x0, y0 = np.floor(np.minimum(np.minimum(a, b), c)).astype(int)
        x1, y1 = np.ceil(np.maximum(np.maximum(a, b), c)).astype(int)
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, W * S - 1), min(y1, H * S - 1)
        if x1 < x0 or y1 < y0:
            continue
        yy, xx = np.mgrid[y0 : y1 + 1, x0 : x1 + 1]
        e = [
            (q[0] - pp[0]) * (yy - pp[1]) - (q[1] - pp[1]) * (xx - pp[0])
            for pp, q in ((a, b), (b, c), (c, a))
        ]
        inside = ((e[0] >= 0) & (e[1] >= 0) & (e[2] >= 0)) | ((e[0] <= 0) & (e[1] <= 0) & (e[2] <= 0))
        hi[y0 : y1 + 1, x0 : x1 + 1] |= inside
    return hi.reshape(H, S, W, S).mean(axis=(1, 3))


def centroid(weights: np.ndarray) -> np.ndarray:
    """(x, y) weighted centroid of an (H, W) map, in pixels."""
    w = np.asarray(weights, dtype=np.float64)
    yy, xx = np.mgrid[0 : w.shape[0], 0 : w.shape[1]]
    return np.array([(xx * w).sum(), (yy * w).sum()]) / w.sum()


def sphere_depth(camera: CameraIntrinsics, center: np.ndarray, radius: float) -> np.ndarray:
    """(H, W) camera z of the first hit of each pixel-centre ray with a sphere (0 where it misses)."""
    W, H = camera.width, camera.height
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    d = np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, np.ones_like(u)], axis=-1)
    c = np.asarray(center, dtype=np.float64)
    a = (d * d).sum(-1)
    b = d @ c
    disc = b * b - a * (c @ c - radius * radius)
    t = (b - np.sqrt(np.maximum(disc, 0.0))) / a
    return np.where(disc > 0, t, 0.0)
