"""Pinhole camera intrinsics in the OpenCV convention (pixel centres at integers, x right, y down)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from kosnet.errors import CameraError, field_error

__all__ = ["CameraIntrinsics"]


def _finite_positive(name: str, value: Any) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise field_error(CameraError, name, "a finite positive number", value) from None
    if not math.isfinite(v) or v <= 0.0:
        raise field_error(CameraError, name, "a finite positive number", value)
    return v


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics, OpenCV convention.

    The centre of the top-left pixel is (0, 0); a principal point of ((W - 1) / 2, (H - 1) / 2) is the
    image centre. There is no distortion model: undistort images before using them.

    Args:
        fx, fy: focal lengths in pixels, finite and positive.
        cx, cy: principal point in pixels, finite (it may lie outside the image, for crops).
        width, height: image size in pixels, positive integers.

    Raises:
        CameraError: naming the first invalid field.

    Example:
        >>> cam = CameraIntrinsics(600.0, 600.0, 319.5, 239.5, 640, 480)
        >>> cam.K[0, 2]
        319.5
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        object.__setattr__(self, "fx", _finite_positive("camera.fx", self.fx))
        object.__setattr__(self, "fy", _finite_positive("camera.fy", self.fy))
        for name in ("cx", "cy"):
            value = getattr(self, name)
            try:
                v = float(value)
            except (TypeError, ValueError):
                raise field_error(CameraError, f"camera.{name}", "a finite number", value) from None
            if not math.isfinite(v):
                raise field_error(CameraError, f"camera.{name}", "a finite number", value)
            object.__setattr__(self, name, v)
        for name in ("width", "height"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer, float)):
                raise field_error(CameraError, f"camera.{name}", "a positive integer", value)
            if not math.isfinite(float(value)) or float(value) != int(value) or int(value) <= 0:
                raise field_error(CameraError, f"camera.{name}", "a positive integer", value)
            if int(value) > 65536:
                raise field_error(CameraError, f"camera.{name}", "at most 65536 pixels", value)
            object.__setattr__(self, name, int(value))

    @property
    def K(self) -> np.ndarray:  # noqa: N802 - K is the standard name
        """The 3x3 float64 calibration matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]], dtype=np.float64)

    @property
    def focal_px(self) -> float:
        """The geometric-mean focal length sqrt(fx * fy) in pixels (the ``f`` of the radius formula)."""
        return math.sqrt(self.fx * self.fy)

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels."""
        return (self.width, self.height)

    @classmethod
    def from_K(cls, K: np.ndarray, width: int, height: int) -> CameraIntrinsics:  # noqa: N802
        """Build from a 3x3 matrix (skew must be zero)."""
        K = np.asarray(K, dtype=np.float64)
        if K.shape != (3, 3):
            raise field_error(CameraError, "camera.K", "a 3x3 matrix", K.shape)
        if not np.all(np.isfinite(K)):
            raise field_error(CameraError, "camera.K", "finite entries", K.tolist())
        if abs(K[0, 1]) > 1e-9 or abs(K[1, 0]) > 1e-9 or abs(K[2, 0]) > 1e-9 or abs(K[2, 1]) > 1e-9:
            raise field_error(CameraError, "camera.K", "zero skew and a [0, 0, 1] last row", K.tolist())
        if abs(K[2, 2] - 1.0) > 1e-9:
            raise field_error(CameraError, "camera.K[2][2]", "1", K[2, 2])
        return cls(K[0, 0], K[1, 1], K[0, 2], K[1, 2], width, height)

    def to_json(self) -> dict[str, float | int]:
        """The kos-detections/1 ``camera`` object."""
        return {
            "fx": self.fx,
            "fy": self.fy,
            "cx": self.cx,
            "cy": self.cy,
            "width": self.width,
            "height": self.height,
        }

    @classmethod
    def from_json(cls, doc: Any, field: str = "camera") -> CameraIntrinsics:
        """Parse a ``camera`` object (``{"fx", "fy", "cx", "cy", "width", "height"}``)."""
        if not isinstance(doc, dict):
            raise field_error(CameraError, field, "an object with fx, fy, cx, cy, width, height", doc)
        missing = [k for k in ("fx", "fy", "cx", "cy", "width", "height") if k not in doc]
        if missing:
            raise field_error(CameraError, f"{field}.{missing[0]}", "a value", "nothing")
        try:
            return cls(doc["fx"], doc["fy"], doc["cx"], doc["cy"], doc["width"], doc["height"])
        except CameraError as err:
            # Re-prefix with the document's own field path.
            name = (err.field or "camera").replace("camera", field, 1)
            raise CameraError(str(err).replace(err.field or "camera", name, 1), field=name) from None

    def scaled(self, scale_x: float, scale_y: float | None = None) -> CameraIntrinsics:
        """Intrinsics of the image resized by (scale_x, scale_y).

        The new size is round(width * s) (at least 1), and the scale applied is the one that resizes
        the image to that size exactly, new_width / width (and likewise for the height), so that the
        intrinsics describe the resized image whatever s is (641 px at s = 0.5 becomes 320 px, scale
        320/641). With pixel centres at integers, a pixel u maps to (u + 0.5) * s - 0.5, and the
        principal point moves by the same rule.
        """
        sy = scale_x if scale_y is None else scale_y
        sx = _finite_positive("scale_x", scale_x)
        sy = _finite_positive("scale_y", sy)
        width, height = max(1, round(self.width * sx)), max(1, round(self.height * sy))
        sx, sy = width / self.width, height / self.height
        return CameraIntrinsics(
            self.fx * sx,
            self.fy * sy,
            (self.cx + 0.5) * sx - 0.5,
            (self.cy + 0.5) * sy - 0.5,
            width,
            height,
        )

    def mirrored(self) -> CameraIntrinsics:
        """Intrinsics of the image flipped left to right (``image[:, ::-1]``): pixel u becomes W - 1 - u.

        The flipped image is what this camera would see of the world mirrored in its y-z plane
        (x_cam -> -x_cam), so it is a proper pinhole image with the principal point mirrored too.
        """
        cx = self.width - 1.0 - self.cx
        return CameraIntrinsics(self.fx, self.fy, cx, self.cy, self.width, self.height)

    def cropped(self, x0: int, y0: int, width: int, height: int) -> CameraIntrinsics:
        """Intrinsics of the crop whose top-left pixel is (x0, y0) in this image."""
        return CameraIntrinsics(self.fx, self.fy, self.cx - x0, self.cy - y0, width, height)

    def letterboxed(self, width: int, height: int) -> tuple[CameraIntrinsics, float, tuple[int, int]]:
        """Fit the image into (width, height) keeping its aspect ratio, padding the rest.

        Returns:
            (camera, scale, (pad_x, pad_y)): the new intrinsics, the uniform scale applied, and the
            integer offset of the resized image inside the padded canvas.
        """
        s = min(width / self.width, height / self.height)
        new_w = max(1, round(self.width * s))
        new_h = max(1, round(self.height * s))
        sx, sy = new_w / self.width, new_h / self.height
        pad_x, pad_y = (width - new_w) // 2, (height - new_h) // 2
        cam = CameraIntrinsics(
            self.fx * sx,
            self.fy * sy,
            (self.cx + 0.5) * sx - 0.5 + pad_x,
            (self.cy + 0.5) * sy - 0.5 + pad_y,
            width,
            height,
        )
        return cam, s, (pad_x, pad_y)

    def project(self, points_cam: np.ndarray) -> np.ndarray:
        """Project (N, 3) camera-frame points (metres) to (N, 2) pixels. Points need z > 0: at z = 0
        the pixels are inf or NaN and behind the camera (z < 0) they are mirrored through the principal
        point; this hot path does not check (callers that can meet such points test z first)."""
        p = np.asarray(points_cam, dtype=np.float64).reshape(-1, 3)
        return np.stack(
            [self.fx * p[:, 0] / p[:, 2] + self.cx, self.fy * p[:, 1] / p[:, 2] + self.cy], axis=1
        )
