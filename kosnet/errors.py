"""Typed errors. Every error raised for bad input is a :class:`KosnetError`, which is a ``ValueError``.

Messages name the field, what was expected and what was found, so that the command line can
print them as one line.
"""

from __future__ import annotations

import math
import numbers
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
    "check_real",
    "check_int",
    "check_seed",
    "SEED_MAX",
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


def check_real(
    cls: type[KosnetError],
    field: str,
    value: Any,
    *,
    above: float | None = None,
    at_least: float | None = None,
    below: float | None = None,
) -> float:
    """``value`` as a float if it is a finite real number (numpy scalars too, never a bool) within the
    bounds given (``above`` and ``below`` exclusive, ``at_least`` inclusive); else ``cls`` naming
    ``field``."""
    bounds = [
        f"{op} {bound:g}"
        for op, bound in ((">", above), (">=", at_least), ("<", below))
        if bound is not None
    ]
    expected = "a finite number" + (" " + " and ".join(bounds) if bounds else "")
    ok = isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(float(value))
    if ok:
        x = float(value)
        ok = (
            (above is None or x > above)
            and (at_least is None or x >= at_least)
            and (below is None or x < below)
        )
    if not ok:
        raise field_error(cls, field, expected, value)
    return float(value)


SEED_MAX = 2**32 - 1
"""The largest seed numpy's legacy generators and torch.manual_seed both take."""


def check_int(
    cls: type[KosnetError], field: str, value: Any, *, at_least: int, at_most: int | None = None
) -> int:
    """``value`` as an int if it is an integer (numpy integers too, never a bool) in
    [``at_least``, ``at_most``]."""
    ok = not isinstance(value, bool) and isinstance(value, numbers.Integral) and int(value) >= at_least
    if not ok or (at_most is not None and int(value) > at_most):
        expected = f"an integer >= {at_least}"
        if at_most is not None:
            expected = f"an integer in [{at_least}, {at_most}]"
        raise field_error(cls, field, expected, value)
    return int(value)


def check_seed(cls: type[KosnetError], field: str, value: Any) -> int:
    """A random seed: an integer in [0, 2**32 - 1] (numpy and torch refuse others, deep inside)."""
    return check_int(cls, field, value, at_least=0, at_most=SEED_MAX)
