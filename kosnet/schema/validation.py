"""Field-level validators shared by the schema documents, fusion and decoding.

Every check raises a :class:`~kosnet.errors.KosnetError` subclass whose message starts with the field's
full path (``detections[2].center_cov_px2: expected ..., found ...``) and whose ``field`` attribute is
that path. Validators are strict about JSON types: ``true`` is not a number, ``"1.5"`` is not a
number, and NaN or infinity is never accepted.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from kosnet.errors import KosnetError, PoseError, SchemaError, field_error
from kosnet.geometry.se3 import validate_pose

__all__ = [
    "MAX_ABS_PX",
    "MAX_ABS_M",
    "MAX_HIST_LENGTH",
    "MIN_HIST_LENGTH",
    "join_field",
    "prefixed",
    "as_number",
    "as_int",
    "as_bool",
    "as_str",
    "as_array",
    "validate_covariance",
    "validate_histogram",
]

MAX_ABS_PX = 1.0e6
"""Largest pixel coordinate, radius or pixel standard deviation accepted (guards overflow downstream)."""

MAX_ABS_M = 1.0e9
"""Largest translation component of a pose, metres (room for UTM-sized world frames)."""

MIN_HIST_LENGTH = 4
MAX_HIST_LENGTH = 4096

_REAL_TYPES = (int, float, np.integer, np.floating)


class _Raw(str):
    """A description shown as-is after "found" (no quotes)."""

    def __repr__(self) -> str:
        return str(self)


def join_field(prefix: str, field: str | None) -> str:
    """Join a path prefix and a relative field: ``join_field("views[1]", "camera.fx")``."""
    if not field:
        return prefix
    if not prefix:
        return field
    return prefix + field if field.startswith("[") else f"{prefix}.{field}"


def prefixed(err: KosnetError, prefix: str, *, strip: str | None = None) -> KosnetError:
    """A copy of ``err`` (same class) whose field path is moved under ``prefix``.

    Args:
        err: an error whose message starts with its field (``"camera.fx: expected ..."``).
        prefix: the new leading path (``"views[1]"``); ``""`` keeps the path.
        strip: a leading path component to drop first (``"camera"`` turns ``camera.fx`` into ``fx``).
    """
    old = err.field or ""
    message = str(err)
    rel = old
    if strip and (rel == strip or rel.startswith(strip + ".") or rel.startswith(strip + "[")):
        rel = rel[len(strip) :].lstrip(".")
    new = join_field(prefix, rel)
    if old and message.startswith(old):
        message = new + message[len(old) :]
    elif new:
        message = f"{new}: {message}"
    out = type(err)(message, field=new or None)
    out.__cause__ = err.__cause__
    return out


def _big_int(value: Any) -> Any:
    # repr() of an int with more than 4300 digits raises ValueError, so describe such a one instead.
    n = int(value)
    return n if n.bit_length() < 14000 else _Raw(f"an integer of {n.bit_length()} bits")


def _is_real(value: Any) -> bool:
    return isinstance(value, _REAL_TYPES) and not isinstance(value, (bool, np.bool_))


def as_number(
    value: Any,
    field: str,
    *,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    expected: str | None = None,
    cls: type[KosnetError] = SchemaError,
) -> float:
    """A finite real number (not a bool, not a string) as float, optionally within [lo, hi].

    Args:
        lo, hi: inclusive bounds (``lo_open`` makes the lower one exclusive).
        expected: the message's "expected" text; built from the bounds when omitted.
    """
    if expected is None:
        expected = "a finite number"
        if lo is not None and hi is not None:
            expected += f" in {'(' if lo_open else '['}{lo:g}, {hi:g}]"
        elif lo is not None:
            expected += f" {'>' if lo_open else '>='} {lo:g}"
        elif hi is not None:
            expected += f" <= {hi:g}"
    if not _is_real(value):
        raise field_error(cls, field, expected, value)
    try:
        v = float(value)
    except OverflowError:
        raise field_error(cls, field, expected, _big_int(value)) from None
    if not math.isfinite(v):
        raise field_error(cls, field, expected, value)
    if lo is not None and (v <= lo if lo_open else v < lo):
        raise field_error(cls, field, expected, value)
    if hi is not None and v > hi:
        raise field_error(cls, field, expected, value)
    return v


def as_int(value: Any, field: str, *, lo: int | None = None, cls: type[KosnetError] = SchemaError) -> int:
    """An integer (a JSON integer, or a float with an integral value), not a bool."""
    expected = "an integer" if lo is None else f"an integer >= {lo}"
    if not _is_real(value):
        raise field_error(cls, field, expected, value)
    if isinstance(value, (float, np.floating)):
        if not math.isfinite(float(value)) or float(value) != math.floor(float(value)):
            raise field_error(cls, field, expected, value)
        if abs(float(value)) > 2.0**53:
            raise field_error(cls, field, expected, value)
    out = int(value)
    if lo is not None and out < lo:
        raise field_error(cls, field, expected, value)
    return out


def as_bool(value: Any, field: str, *, cls: type[KosnetError] = SchemaError) -> bool:
    """A JSON boolean (``true``/``false``); 0 and 1 are not booleans."""
    if not isinstance(value, (bool, np.bool_)):
        raise field_error(cls, field, "true or false", value)
    return bool(value)


def as_str(value: Any, field: str, *, max_length: int = 256, cls: type[KosnetError] = SchemaError) -> str:
    """A non-empty string without control characters, at most ``max_length`` characters."""
    expected = f"a non-empty name (at most {max_length} characters, no control characters)"
    if not isinstance(value, str) or not value.strip() or len(value) > max_length:
        raise field_error(cls, field, expected, value)
    if any(ord(c) < 32 or ord(c) == 127 for c in value):
        raise field_error(cls, field, expected, value)
    return value


def _shape_text(shape: tuple[int, ...]) -> str:
    if len(shape) == 1:
        return "a list of finite numbers" if shape[0] < 0 else f"a list of {shape[0]} finite numbers"
    dims = "x".join("N" if s < 0 else str(s) for s in shape)
    return f"a {dims} matrix of finite numbers (a list of rows)"


def _check_nested(value: Any, shape: tuple[int, ...], field: str, cls: type[KosnetError]) -> None:
    """Walk nested lists and check their lengths and element types, naming the first bad element."""
    if not shape:
        if not _is_real(value):
            raise field_error(cls, field, "a finite number", value)
        try:
            float(value)
        except OverflowError:  # an integer beyond float range
            raise field_error(cls, field, "a finite number", _big_int(value)) from None
        return
    if not isinstance(value, (list, tuple)):
        raise field_error(cls, field, _shape_text(shape), value)
    if shape[0] >= 0 and len(value) != shape[0]:
        raise field_error(cls, field, _shape_text(shape), value)
    for i, item in enumerate(value):
        _check_nested(item, shape[1:], f"{field}[{i}]", cls)


def _index_path(field: str, index: tuple[int, ...]) -> str:
    return field + "".join(f"[{int(i)}]" for i in index)


def as_array(
    value: Any,
    field: str,
    shape: tuple[int, ...],
    *,
    max_length: int | None = None,
    cls: type[KosnetError] = SchemaError,
) -> np.ndarray:
    """A finite float64 array of the given shape from nested lists or a numeric numpy array.

    Args:
        value: nested lists/tuples of real numbers, or a numpy array of integer or float dtype.
        shape: the expected shape; -1 leaves a dimension free.
        max_length: an upper bound on a free first dimension (checked before any element).

    Returns:
        A new, writeable float64 array.
    """
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in "iuf":
            raise field_error(cls, field, _shape_text(shape), _Raw(f"an array of dtype {value.dtype}"))
        if value.ndim != len(shape) or any(
            s >= 0 and s != n for s, n in zip(shape, value.shape, strict=True)
        ):
            raise field_error(cls, field, _shape_text(shape), _Raw(f"an array of shape {value.shape}"))
        if max_length is not None and value.shape[0] > max_length:
            raise field_error(cls, field, f"at most {max_length} entries", _Raw(f"{value.shape[0]} entries"))
        out = np.array(value, dtype=np.float64)
    else:
        if max_length is not None and isinstance(value, (list, tuple)) and len(value) > max_length:
            raise field_error(cls, field, f"at most {max_length} entries", _Raw(f"{len(value)} entries"))
        _check_nested(value, shape, field, cls)
        out = np.array(value, dtype=np.float64)
    bad = ~np.isfinite(out)
    if bad.any():
        idx = tuple(np.argwhere(bad)[0])
        raise field_error(cls, _index_path(field, idx), "a finite number", float(out[idx]))
    return out


def validate_covariance(
    matrix: Any,
    field: str,
    size: int,
    *,
    max_eigenvalue: float | None = None,
    cls: type[KosnetError] = SchemaError,
) -> np.ndarray:
    """Check a covariance (or information) matrix and return it symmetrised, as float64.

    Checks, in order: a ``size`` x ``size`` matrix of finite real numbers; symmetric to a relative
    tolerance of 1e-9 of its largest entry; positive definite with its smallest eigenvalue above
    ``1e-12 * max(1, trace)`` (so that inverting it, or whitening with it, stays finite).

    Args:
        matrix: nested lists or a numpy array.
        field: the field path used in messages.
        size: the expected dimension (2 for pixel covariances, 6 for pose covariances).
        max_eigenvalue: an optional upper bound on the eigenvalues.

    Returns:
        (size, size) float64, ``(M + M^T) / 2``.

    Raises:
        SchemaError: naming ``field``.

    Example:
        >>> validate_covariance([[2.0, 0.1], [0.1, 1.0]], "center_cov_px2", 2).shape
        (2, 2)
    """
    expected = f"a symmetric positive-definite {size}x{size} matrix"
    M = as_array(matrix, field, (size, size), cls=cls)
    scale = float(np.max(np.abs(M)))
    with np.errstate(over="ignore", invalid="ignore"):
        asym = float(np.max(np.abs(M - M.T)))
    if asym > 1e-9 * scale:
        raise field_error(cls, field, expected, _Raw(f"{M.tolist()} (asymmetry {asym:.3g})"))
    with np.errstate(over="ignore", invalid="ignore"):
        S = 0.5 * M + 0.5 * M.T  # no overflow for entries near the float limit
        trace = float(np.trace(S))
        eig = np.linalg.eigvalsh(S) if np.all(np.isfinite(S)) else np.full(size, np.nan)
    floor = 1e-12 * max(1.0, trace)
    if not (np.all(np.isfinite(eig)) and math.isfinite(trace)) or float(eig[0]) <= floor:
        raise field_error(cls, field, expected, _Raw(f"min eigenvalue {float(eig[0]):.3g} in {M.tolist()}"))
    if max_eigenvalue is not None and float(eig[-1]) > max_eigenvalue:
        raise field_error(
            cls,
            field,
            f"{expected} with eigenvalues <= {max_eigenvalue:g}",
            _Raw(f"max eigenvalue {float(eig[-1]):.3g}"),
        )
    return S


def validate_histogram(
    values: Any,
    field: str,
    *,
    min_length: int = MIN_HIST_LENGTH,
    max_length: int = MAX_HIST_LENGTH,
    length: int | None = None,
    cls: type[KosnetError] = SchemaError,
) -> np.ndarray:
    """Check an angle histogram and return it as float64 (unnormalised: any positive scale).

    A histogram is a list of ``min_length`` to ``max_length`` (or exactly ``length``) finite,
    non-negative numbers with a positive, finite sum. Its length sets the bin count.

    Raises:
        SchemaError: naming ``field`` (and the offending entry where there is one).

    Example:
        >>> validate_histogram([0.0, 1.0, 3.0, 1.0], "azimuth_hist").tolist()
        [0.0, 1.0, 3.0, 1.0]
    """
    h = as_array(values, field, (-1,), max_length=max_length, cls=cls)
    n = h.shape[0]
    if length is not None and n != length:
        raise field_error(cls, field, f"{length} bins", _Raw(f"{n} bins"))
    if n < min_length:
        raise field_error(cls, field, f"at least {min_length} bins", _Raw(f"{n} bins"))
    negative = np.flatnonzero(h < 0.0)
    if negative.size:
        k = int(negative[0])
        raise field_error(cls, f"{field}[{k}]", "a non-negative number", float(h[k]))
    with np.errstate(over="ignore", invalid="ignore"):
        total = float(np.sum(h))
    if total <= 0.0:
        raise field_error(cls, field, "a histogram that is not all zero", h.tolist())
    if not math.isfinite(total):
        raise field_error(cls, field, "a histogram with a finite sum", _Raw(f"sum {total}"))
    return h


def _validate_rigid(value: Any, field: str) -> np.ndarray:
    """A 4x4 rigid transform, returned as the float64 values given (not re-orthonormalised).

    Types, shape and finiteness are checked here (SchemaError); rigidity by
    :func:`kosnet.geometry.se3.validate_pose` (PoseError: |R^T R - I| <= 1e-6, det R = +1, last row
    [0, 0, 0, 1]; PoseError also for a translation beyond +-1e9 m). The input values are kept so
    that documents round-trip exactly; use ``validate_pose`` on the result where an exactly
    orthonormal rotation is needed.
    """
    M = as_array(value, field, (4, 4))
    with np.errstate(over="ignore", invalid="ignore"):
        validate_pose(M, field)
    if np.max(np.abs(M[:3, 3])) > MAX_ABS_M:
        raise field_error(PoseError, field, f"a translation within +-{MAX_ABS_M:g} m", M[:3, 3].tolist())
    return M
