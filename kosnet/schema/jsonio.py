"""Strict JSON reading and atomic JSON writing.

Reading accepts standard JSON only (RFC 8259): ``NaN``/``Infinity`` literals and duplicate keys in an
object are errors, not silently accepted. Writing converts numpy arrays and scalars, refuses NaN and
infinity (naming the field), and replaces the target atomically: a temporary file in the same
directory, fsync, ``os.replace``. A crash mid-write leaves either the old file or the new one, and at
worst a ``.<name>.*.tmp`` file beside it.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from kosnet.errors import KosnetError, SchemaError, field_error
from kosnet.schema.validation import _Raw, join_field

__all__ = [
    "loads",
    "read_json",
    "to_jsonable",
    "dumps",
    "write_bytes_atomic",
    "write_json_atomic",
    "check_output_path",
]


def _reject_constant(name: str) -> Any:
    raise ValueError(f"non-standard constant {name} (NaN and Infinity are not JSON)")


def _no_duplicates(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise ValueError(f"duplicate key {key!r} in an object")
        out[key] = value
    return out


def loads(text: str | bytes, where: str = "input") -> Any:
    """Parse standard JSON text strictly.

    Args:
        text: the JSON text.
        where: what to call the text in messages (a file name, ``"line 3"``).

    Raises:
        SchemaError: ``where: invalid JSON at line L column C: ...``, or for NaN/Infinity literals,
            duplicate keys, nesting too deep for the parser, or text that is not UTF-8.
    """
    if isinstance(text, (bytes, bytearray)):
        try:
            text = bytes(text).decode("utf-8")
        except UnicodeDecodeError as err:
            raise SchemaError(
                f"{where}: expected UTF-8 JSON text, found {err.reason} at byte {err.start}", field=where
            ) from None
    try:
        return json.loads(text, parse_constant=_reject_constant, object_pairs_hook=_no_duplicates)
    except json.JSONDecodeError as err:
        raise SchemaError(
            f"{where}: invalid JSON at line {err.lineno} column {err.colno}: {err.msg}", field=where
        ) from None
    except RecursionError:
        raise SchemaError(f"{where}: invalid JSON: nested too deeply", field=where) from None
    except ValueError as err:  # our hooks, and ints beyond Python's digit limit
        raise SchemaError(f"{where}: invalid JSON: {err}", field=where) from None


def read_json(path: str | os.PathLike[str], field: str | None = None) -> Any:
    """Read and parse a JSON file strictly.

    Args:
        path: the file.
        field: the name used in messages (default: the path).

    Raises:
        SchemaError: ``cams/CAM.json: cannot read: No such file or directory``, invalid JSON
            (with line and column), non-UTF-8 text, NaN literals or duplicate keys.
    """
    where = field or str(path)
    try:
        data = Path(path).read_bytes()
    except OSError as err:
        raise SchemaError(f"{where}: cannot read: {err.strerror or err}", field=where) from None
    return loads(data, where)


def to_jsonable(obj: Any, field: str = "") -> Any:
    """Convert to plain JSON types: numpy arrays to lists, numpy scalars to Python numbers, tuples to
    lists, objects with ``to_json()`` to their documents.

    Raises:
        SchemaError: naming the path of a NaN or infinite number (``detections[0].score: expected a
            finite number, found nan``), a non-string key, or a value JSON cannot hold.
    """
    if obj is None or isinstance(obj, (bool, str)):
        return obj
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        if not math.isfinite(v):
            raise field_error(SchemaError, field or "value", "a finite number", v)
        return v
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind not in "biuf":
            raise field_error(SchemaError, field or "value", "a numeric array", _Raw(f"dtype {obj.dtype}"))
        if obj.dtype.kind == "f" and not np.all(np.isfinite(obj)):
            idx = tuple(int(i) for i in np.argwhere(~np.isfinite(obj))[0])
            path = (field or "value") + "".join(f"[{i}]" for i in idx)
            raise field_error(SchemaError, path, "a finite number", float(obj[idx]))
        return obj.tolist()
    if isinstance(obj, Mapping):
        out = {}
        for key, value in obj.items():
            if not isinstance(key, str):
                raise field_error(SchemaError, field or "value", "string keys", key)
            out[key] = to_jsonable(value, join_field(field, key))
        return out
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v, f"{field}[{i}]") for i, v in enumerate(obj)]
    to_json = getattr(obj, "to_json", None)
    if callable(to_json):
        return to_jsonable(to_json(), field)
    raise field_error(SchemaError, field or "value", "a JSON value", _Raw(type(obj).__name__))


def dumps(obj: Any, *, indent: int | None = None, sort_keys: bool = False) -> str:
    """Serialise to standard JSON text (see :func:`to_jsonable`); floats round-trip exactly."""
    return json.dumps(to_jsonable(obj), indent=indent, sort_keys=sort_keys, allow_nan=False)


def check_output_path(path: str | os.PathLike[str], option: str, what: str = "a file path") -> Path:
    """``path`` as a Path if a file can be created there (missing folders are created by the writer);
    else a one-line :class:`KosnetError` naming ``option`` (``--out``, ``--rerun``). Call it before
    long work, so that a run that could not write its result fails at once.

    Refused: a directory at ``path``, a nearest existing parent that is a file, and a folder that
    takes no new files (probed with an unnamed temporary file, so nothing is left behind).
    """
    target = Path(path)
    field = option.lstrip("-").replace("-", "_")

    def refuse(problem: str) -> KosnetError:
        return KosnetError(f"{option}: {problem}", field=field)

    if target.is_dir():
        raise refuse(f"expected {what}, found a directory: {target}")
    folder = next((f for f in (target.parent, *target.parent.parents) if f.exists()), None)
    if folder is None:  # only when the working directory itself is gone
        raise refuse(f"no existing folder above {target}")
    if not folder.is_dir():
        raise refuse(f"{folder} is not a folder, so {target} cannot be created")
    try:
        with tempfile.TemporaryFile(dir=folder):  # O_TMPFILE where supported: nothing left, even by a kill
            pass
    except OSError as err:
        raise refuse(f"cannot create {target}: {err.strerror or err} (in {folder})") from None
    return target


def write_bytes_atomic(path: str | os.PathLike[str], data: bytes) -> None:
    """Replace ``path`` with ``data`` atomically (temporary file in the same directory, fsync, rename).

    On any error the temporary file is removed, the earlier file is left intact and the ``OSError``
    propagates (a full disk is not an input error).
    """
    target = Path(path)
    directory = target.parent if str(target.parent) else Path(".")
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=directory)
    except OSError as err:  # name the file the caller asked for, not the temporary one
        raise OSError(err.errno, err.strerror, str(target)) from None
    os.fchmod(fd, 0o644)  # mkstemp makes 0600; published files get the usual mode
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, target)
    except BaseException as err:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        if isinstance(err, OSError):  # ENOSPC, EIO, ...: name the target file
            raise OSError(err.errno, err.strerror, str(target)) from err
        raise
    try:
        # Persist the rename itself; not every platform lets a directory be opened.
        dir_fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(dir_fd)
    except OSError:
        pass
    finally:
        os.close(dir_fd)


def write_json_atomic(
    path: str | os.PathLike[str], obj: Any, *, indent: int | None = 2, sort_keys: bool = False
) -> None:
    """Write ``obj`` as JSON to ``path`` atomically, with a trailing newline.

    Raises:
        SchemaError: ``out.json: detections[0].score: expected a finite number, found nan`` (nothing
            is written then).
        OSError: when the file system refuses (the earlier file is left intact).
    """
    try:
        text = dumps(obj, indent=indent, sort_keys=sort_keys)
    except SchemaError as err:
        raise SchemaError(f"{path}: {err}", field=err.field) from None
    write_bytes_atomic(path, (text + "\n").encode("utf-8"))
