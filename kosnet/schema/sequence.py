"""Sequences for tracking: JSON Lines, one ``{"t": seconds, "views": [kos-detections/1 documents]}``
per line."""

from __future__ import annotations

import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from kosnet.errors import KosnetError, SchemaError, field_error
from kosnet.schema.detections import View, parse_views
from kosnet.schema.jsonio import loads
from kosnet.schema.validation import _Raw, as_number

__all__ = ["SequenceFrame", "parse_sequence_line", "iter_sequence", "read_sequence"]


@dataclass(frozen=True)
class SequenceFrame:
    """One frame of a sequence.

    Attributes:
        t: the frame time, seconds (finite; strictly increasing along a file).
        views: the views captured at ``t`` (possibly none).
    """

    t: float
    views: list[View]

    def __post_init__(self) -> None:
        object.__setattr__(self, "t", as_number(self.t, "t"))
        if isinstance(self.views, (str, bytes, dict)) or not isinstance(self.views, Sequence):
            raise field_error(SchemaError, "views", "a list of View", self.views)
        views = list(self.views)
        for i, v in enumerate(views):
            if not isinstance(v, View):
                raise field_error(SchemaError, f"views[{i}]", "a View", v)
        object.__setattr__(self, "views", views)

    def to_json(self) -> dict[str, Any]:
        """``{"t": t, "views": [documents]}``: one line of a sequence file (before ``dumps``)."""
        return {"t": self.t, "views": [v.to_json() for v in self.views]}


def _with_line(err: KosnetError, lineno: int) -> KosnetError:
    out = type(err)(f"line {lineno}: {err}", field=err.field)
    return out


def _parse_frame(doc: Any) -> SequenceFrame:
    if not isinstance(doc, dict):
        raise field_error(SchemaError, "frame", 'an object {"t": seconds, "views": [...]}', doc)
    if doc.get("t") is None:
        raise field_error(SchemaError, "t", "a time in seconds (required)", doc.get("t", _Raw("nothing")))
    t = as_number(doc["t"], "t")
    if "views" not in doc:
        raise field_error(SchemaError, "views", "a list of kos-detections/1 documents", _Raw("nothing"))
    if not isinstance(doc["views"], list):
        raise field_error(SchemaError, "views", "a list of kos-detections/1 documents", doc["views"])
    return SequenceFrame(t, parse_views(doc["views"], field="views"))


def parse_sequence_line(line: str, lineno: int) -> SequenceFrame:
    """Parse one line of a sequence file.

    Args:
        line: the line's text (a trailing newline is fine).
        lineno: its 1-based line number, for messages.

    Raises:
        SchemaError: ``line 3: views[0].detections[0].azimuth_hist: expected ...`` (CameraError or
            PoseError for cameras and poses, with the same prefix); invalid JSON and blank lines too.
    """
    where = f"line {lineno}"
    if not isinstance(line, str):
        raise field_error(SchemaError, where, "a line of text", line)
    if not line.strip():
        raise SchemaError(f"{where}: expected a JSON object, found an empty line", field=where)
    doc = loads(line, where)
    try:
        return _parse_frame(doc)
    except KosnetError as err:
        raise _with_line(err, lineno) from None


def iter_sequence(path: str | os.PathLike[str]) -> Iterator[SequenceFrame]:
    """Yield the frames of a JSON Lines sequence file, one at a time (blank lines are skipped).

    Raises:
        SchemaError: ``seq.jsonl: line 4: ...`` for the first bad line (frames before it have been
            yielded), an unreadable file, or a time that does not increase.
    """
    name = str(path)
    previous: float | None = None
    try:
        fh = open(path, "rb")  # noqa: SIM115 - closed in finally
    except OSError as err:
        raise SchemaError(f"{name}: cannot read: {err.strerror or err}", field=name) from None
    try:
        lineno = 0
        while True:
            try:
                raw = fh.readline()
            except OSError as err:
                raise SchemaError(f"{name}: cannot read: {err.strerror or err}", field=name) from None
            if not raw:
                return
            lineno += 1
            # Decode line by line (binary split on b"\n") so that a decoding error names its line.
            try:
                line = raw.decode("utf-8")
            except UnicodeDecodeError as err:
                raise SchemaError(
                    f"{name}: line {lineno}: expected UTF-8 text, found {err.reason}", field=name
                ) from None
            if not line.strip():
                continue
            try:
                frame = parse_sequence_line(line, lineno)
            except KosnetError as err:
                raise type(err)(f"{name}: {err}", field=err.field) from None
            if previous is not None and not frame.t > previous:
                raise SchemaError(
                    f"{name}: line {lineno}: t: expected a time after the previous frame's {previous!r}, "
                    f"found {frame.t!r}",
                    field="t",
                )
            previous = frame.t
            yield frame
    finally:
        fh.close()


def read_sequence(path: str | os.PathLike[str]) -> list[SequenceFrame]:
    """All frames of a JSON Lines sequence file (see :func:`iter_sequence`)."""
    return list(iter_sequence(Path(path)))
