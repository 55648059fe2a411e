"""Typed errors. Every error raised for bad input is a :class:`KosnetError`, which is a ``ValueError``.

Messages name the field, what was expected and what was found, so that the command line can
print them as one line.
"""

from __future__ import annotations

from typing import Any

__all__ = [
    "KosnetError",
    "CameraError",
    "PoseError",
    "GeometryError",
    "ObjectError",
    "SchemaError",
    "DataError",
    "WeightsError",
    "RenderError",
    "field_error",
]


class KosnetError(ValueError):
    """Base of every input error in this project.

    Args:
        message: the full one-line message.
        field: the name of the offending field (``"camera.fx"``, ``"detections[0].azimuth_hist"``).
    """

    def __init__(self, message: str, *, field: str | None = None) -> None:
        super().__init__(message)
        self.field = field


class CameraError(KosnetError):
    """Invalid camera intrinsics."""


class PoseError(KosnetError):
    """A pose matrix that is not a finite rigid transform."""


class GeometryError(KosnetError):
    """A pose that the KOS representation cannot express (behind the camera, inside the sphere)."""


class ObjectError(KosnetError):
    """An object or mesh that cannot be used (unknown name, empty, NaN, unreadable)."""


class SchemaError(KosnetError):
    """A detection, fused-estimate or sequence document that does not follow its schema."""


class DataError(KosnetError):
    """A dataset on disk (BOP folder, image) that is missing or malformed."""


class WeightsError(KosnetError):
    """Weights or checkpoints that are missing, corrupted or unsafe."""


class RenderError(KosnetError):
    """Renderer set-up or scene errors (no EGL context, bad background, bad colour)."""


def _short(value: Any, limit: int = 80) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def field_error(cls: type[KosnetError], field: str, expected: str, found: Any) -> KosnetError:
    """Build ``cls`` with the project's standard message: ``field: expected X, found Y``."""
    return cls(f"{field}: expected {expected}, found {_short(found)}", field=field)
