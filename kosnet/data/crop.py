"""Magnified crops as cameras of their own: the crop, its intrinsics and the pixel map.

Used by training's zoom augmentation (:class:`kosnet.data.augment.AugmentConfig` ``zoom_p``) and by
the decoder's second looks (:mod:`kosnet.decode.zoom`), so that both cut crops the same way.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from kosnet.errors import KosnetError, field_error
from kosnet.geometry import CameraIntrinsics

__all__ = ["zoom_crop"]


def zoom_crop(
    image: np.ndarray,
    camera: CameraIntrinsics,
    center_px: np.ndarray,
    scale: float,
    size: tuple[int, int],
    roll_deg: float = 0.0,
) -> tuple[np.ndarray, CameraIntrinsics, np.ndarray]:
    """A (H, W) crop of ``image`` scaled by ``scale`` about ``center_px``, which lands on the crop's centre.

    Shrinking (``scale`` < 1) resizes with area averaging first, as :func:`kosnet.data.dataset.letterbox`
    does, so that the crop is not aliased; enlarging samples bilinearly. Pixels beyond the image repeat
    its border.

    With ``roll_deg`` the crop is what the crop's camera sees after rolling about its optical axis by
    that angle: a point X of the original camera's frame is X' = Rz(roll) X in the crop's (Rz turns x
    towards y, so the image turns clockwise on screen by ``roll_deg``). The map stays affine, A = K_crop
    Rz K^-1 up to the crop's principal point, which is placed so that ``center_px`` still lands on the
    crop's centre. The KOS viewpoint (azimuth, elevation) is the same in both frames and the in-plane
    angles gain ``roll_deg`` (:func:`kosnet.decode.zoom.roll_histograms`).

    Args:
        image: (h, w, 3) uint8, the camera's size.
        camera: its intrinsics.
        center_px: (2,) the pixel of ``image`` to centre on.
        scale: crop pixels per image pixel, > 0.
        size: (W, H) of the crop.
        roll_deg: the crop camera's roll about its optical axis, degrees (0: the plain crop).

    Returns:
        (crop, the crop's intrinsics, A): A is the 2x3 map from image pixels to crop pixels.
    """
    W, H = size
    s = float(scale)
    if not math.isfinite(s) or s <= 0.0:
        raise field_error(KosnetError, "scale", "a finite positive scale", scale)
    roll = float(roll_deg)
    if not math.isfinite(roll):
        raise field_error(KosnetError, "roll_deg", "a finite angle in degrees", roll_deg)
    c = np.asarray(center_px, dtype=np.float64).reshape(2)
    if roll != 0.0:
        return _rolled_crop(image, camera, c, s, (W, H), roll)
    src = image
    if s < 1.0:
        src, pre = _area_shrink(image, s)
        sx, sy = float(pre[0, 0]), float(pre[1, 1])
    else:
        sx = sy = s
        pre = np.array([[s, 0.0, 0.0], [0.0, s, 0.0]])
    c_pre = pre[:, :2] @ c + pre[:, 2]
    shift = np.array([(W - 1) / 2.0, (H - 1) / 2.0]) - c_pre
    A = pre.copy()
    A[:, 2] += shift
    M = np.array([[1.0, 0.0, shift[0]], [0.0, 1.0, shift[1]]]) if s < 1.0 else A
    crop = cv2.warpAffine(src, M, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    crop_camera = CameraIntrinsics(
        camera.fx * sx,
        camera.fy * sy,
        camera.cx * sx + A[0, 2],
        camera.cy * sy + A[1, 2],
        W,
        H,
    )
    return crop, crop_camera, A


def _area_shrink(image: np.ndarray, s: float) -> tuple[np.ndarray, np.ndarray]:
    """``image`` shrunk by about ``s`` < 1 with area averaging, and the 2x3 pixel map to it (the sizes
    round, so the map's scales are the exact ratios; pixel centres stay centres)."""
    h0, w0 = image.shape[:2]
    new_w, new_h = max(1, round(w0 * s)), max(1, round(h0 * s))
    src = cv2.resize(image, (new_w, new_h), interpolation=cv2.INTER_AREA)
    sx, sy = new_w / w0, new_h / h0
    return src, np.array([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5]])


def _rolled_crop(
    image: np.ndarray, camera: CameraIntrinsics, c: np.ndarray, s: float, size: tuple[int, int], roll: float
) -> tuple[np.ndarray, CameraIntrinsics, np.ndarray]:
    """:func:`zoom_crop` with the crop camera rolled by ``roll`` degrees (its docstring)."""
    W, H = size
    src, src_camera, pre = image, camera, np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    if s < 1.0:  # area-average first, then roll the shrunken image's camera at unit scale
        src, pre = _area_shrink(image, s)
        sx, sy = float(pre[0, 0]), float(pre[1, 1])
        src_camera = CameraIntrinsics(
            camera.fx * sx,
            camera.fy * sy,
            camera.cx * sx + pre[0, 2],
            camera.cy * sy + pre[1, 2],
            src.shape[1],
            src.shape[0],
        )
        c, s = pre[:, :2] @ c + pre[:, 2], 1.0
    th = math.radians(roll)
    R2 = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    F = np.diag([s * src_camera.fx, s * src_camera.fy])
    K_inv = np.diag([1.0 / src_camera.fx, 1.0 / src_camera.fy])
    principal = np.array([src_camera.cx, src_camera.cy])
    middle = np.array([(W - 1) / 2.0, (H - 1) / 2.0])
    pp = middle - F @ R2 @ (K_inv @ (c - principal))  # the crop's principal point: c lands in the middle
    L = F @ R2 @ K_inv
    M = np.column_stack([L, pp - L @ principal])  # source pixels -> crop pixels
    crop = cv2.warpAffine(src, M, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    A = np.column_stack([M[:, :2] @ pre[:, :2], M[:, :2] @ pre[:, 2] + M[:, 2]])
    crop_camera = CameraIntrinsics(F[0, 0], F[1, 1], float(pp[0]), float(pp[1]), W, H)
    return crop, crop_camera, A
