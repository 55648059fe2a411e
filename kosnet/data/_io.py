"""File I/O shared by the BOP reader/writer and the generator: atomic, deterministic, typed errors.

Every write goes to a temporary name in the target's folder, is flushed and fsynced, and then
``os.replace``-d onto the final name (the helpers of :mod:`kosnet.schema.jsonio`), so that a reader
(or a resumed run) sees either the old file or the complete new one, never a torn one. Encodings are
deterministic: the same arrays and documents always give the same bytes (JSON with a fixed layout and
Python's shortest float repr, PNG with fixed compression settings), which is what makes an
interrupted and resumed render byte-identical to an uninterrupted one.
"""

from __future__ import annotations

import json
import math
import os
import socket
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from kosnet.errors import DataError, KosnetError

__all__ = [
    "TMP_MARK",
    "tmp_name",
    "fsync_dir",
    "sync_filesystem",
    "write_bytes",
    "write_bytes_atomic",
    "dumps_json",
    "write_json_atomic",
    "read_json",
    "encode_png",
    "read_image",
]

TMP_MARK = ".tmp-"
"""Temporary files and folders are named ``.<final name>.tmp-<host>-<pid>``."""

PNG_COMPRESSION = 3
"""zlib level for PNGs: fixed, so that the bytes are reproducible (3 is ~2x faster than the default 6
for a few percent more bytes)."""


def tmp_name(final: Path) -> Path:
    """The temporary sibling of ``final`` for this process (host and pid make it unique)."""
    host = socket.gethostname().replace(os.sep, "_").replace(".", "_") or "host"
    return final.with_name(f".{final.name}{TMP_MARK}{host}-{os.getpid()}")


def fsync_dir(path: Path) -> None:
    """fsync a directory so that renames inside it are durable (a no-op where unsupported)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass  # some file systems (or platforms) refuse fsync on directories; the rename still happened
    finally:
        os.close(fd)


def sync_filesystem(folder: Path) -> None:
    """Make everything written to ``folder``'s file system durable: one ``syncfs`` (Linux), else ``os.sync``.

    The generator writes a scene's files without a per-file fsync (a few ms each) and calls this once
    before renaming the scene's temporary folder into place.
    """
    fd = os.open(folder, os.O_RDONLY)
    try:
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            if libc.syncfs(fd) == 0:
                return
        except (OSError, AttributeError):
            pass
        os.sync()
    finally:
        os.close(fd)


def write_bytes(path: Path, data: bytes, *, fsync: bool = True) -> None:
    """Write ``data`` to ``path`` in place (for files inside a temporary folder that is renamed later)."""
    with open(path, "wb") as f:
        f.write(data)
        if fsync:
            f.flush()
            os.fsync(f.fileno())


def write_bytes_atomic(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (``kosnet.schema.write_bytes_atomic``: temporary sibling
    ``.<name>.*.tmp``, fsync, ``os.replace``, fsync of the folder)."""
    from kosnet.schema.jsonio import write_bytes_atomic as _atomic

    _atomic(path, data)


def _check_finite(value: Any, where: str) -> None:
    if isinstance(value, float) and not math.isfinite(value):
        raise DataError(f"{where}: expected finite numbers, found {value}", field=where)
    if isinstance(value, Mapping):
        for k, v in value.items():
            _check_finite(v, f"{where}.{k}")
    elif isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            _check_finite(v, f"{where}[{i}]")


def _plain(value: Any) -> Any:
    """numpy scalars and arrays to plain Python (lists, floats, ints)."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def dumps_json(doc: Any, *, where: str = "document") -> str:
    """Deterministic JSON text in the BOP toolkit's layout: one top-level key per line.

    Keys keep their insertion order (BOP image ids are written in numeric order, which ``sort_keys``
    would break: "10" < "2"). Floats use Python's shortest round-trip repr. NaN and infinity are
    rejected with a :class:`DataError` naming the offending entry.
    """
    doc = _plain(doc)
    _check_finite(doc, where)
    compact = {"separators": (", ", ": "), "allow_nan": False, "ensure_ascii": True}
    if isinstance(doc, dict):
        if not doc:
            return "{}\n"
        lines = [f"  {json.dumps(str(k))}: {json.dumps(v, **compact)}" for k, v in doc.items()]
        return "{\n" + ",\n".join(lines) + "\n}\n"
    return json.dumps(doc, **compact) + "\n"


def write_json_atomic(path: str | Path, doc: Any) -> None:
    """:func:`dumps_json` then :func:`write_bytes_atomic`."""
    path = Path(path)
    write_bytes_atomic(path, dumps_json(doc, where=path.name).encode("ascii"))


def read_json(path: str | Path) -> Any:
    """Parse a JSON file strictly (``kosnet.schema.loads``: no NaN literals, no duplicate keys).

    Raises:
        DataError: naming the file when it is missing, unreadable or not valid JSON.
    """
    from kosnet.schema.jsonio import loads

    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise DataError(f"{path}: expected a JSON file, found none", field=str(path)) from None
    except OSError as err:
        raise DataError(f"{path}: cannot read ({err.strerror or err})", field=str(path)) from None
    try:
        return loads(data, str(path))
    except KosnetError as err:
        raise DataError(
            str(err).replace(": invalid JSON", ": expected valid JSON, found an error", 1), field=str(path)
        ) from None


def encode_png(image: np.ndarray) -> bytes:
    """PNG bytes of an HxW (uint8 / uint16) or HxWx3 RGB uint8 image, with fixed settings."""
    img = np.ascontiguousarray(image)
    if img.ndim == 3:
        img = np.ascontiguousarray(img[:, :, ::-1])  # OpenCV writes BGR
    ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, PNG_COMPRESSION])
    if not ok:
        raise DataError(
            f"png: cannot encode an image of shape {img.shape} and dtype {img.dtype}", field="png"
        )
    return buf.tobytes()


def read_image(path: str | Path, *, color: bool = True) -> np.ndarray:
    """Read an image file.

    Args:
        path: a PNG, JPEG or TIFF file.
        color: True: HxWx3 uint8 RGB (gray images are replicated to three channels); False: the stored
            array unchanged (uint16 depth, uint8 masks).

    Raises:
        DataError: naming the file when it is missing or cannot be decoded.
    """
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: expected an image file, found none", field=str(path))
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DataError(f"{path}: expected a readable image, found undecodable data", field=str(path))
    if not color:
        return img
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    if img.ndim == 2:
        return np.repeat(img[:, :, None], 3, axis=2)
    if img.shape[2] == 4:
        img = img[:, :, :3]
    return np.ascontiguousarray(img[:, :, ::-1])
