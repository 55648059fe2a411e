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
    image: np.ndarray, camera: CameraIntrinsics, center_px: np.ndarray, scale: float, size: tuple[int, int]
) -> tuple[np.ndarray, CameraIntrinsics, np.ndarray]:
    """A (H, W) crop of ``image`` scaled by ``scale`` about ``center_px``, which lands on the crop's centre.

    Shrinking (``scale`` < 1) resizes with area averaging first, as :func:`kosnet.data.dataset.letterbox`
    does, so that the crop is not aliased; enlarging samples bilinearly. Pixels beyond the image repeat
    its border.

    Args:
        image: (h, w, 3) uint8, the camera's size.
        camera: its intrinsics.
        center_px: (2,) the pixel of ``image`` to centre on.
        scale: crop pixels per image pixel, > 0.
        size: (W, H) of the crop.

    Returns:
        (crop, the crop's intrinsics, A): A is the 2x3 map from image pixels to crop pixels.
    """
    W, H = size
    s = float(scale)
    if not math.isfinite(s) or s <= 0.0:
        raise field_error(KosnetError, "scale", "a finite positive scale", scale)
    c = np.asarray(center_px, dtype=np.float64).reshape(2)
    h0, w0 = image.shape[:2]
    src = image
    if s < 1.0:
        new_w, new_h = max(1, round(w0 * s)), max(1, round(h0 * s))
        src = cv2.resize(image, (new_w, new_h), interpolation=cv2.INTER_AREA)
        sx, sy = new_w / w0, new_h / h0
        pre = np.array([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5]])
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
