"""Sequences (JSON Lines): frames, line numbers in messages, increasing time, unreadable files."""

from __future__ import annotations

import json

import pytest

from kosnet.errors import CameraError, SchemaError
from kosnet.schema import SequenceFrame, dumps, iter_sequence, parse_sequence_line, read_sequence
from kosnet.schema.examples import example_view_doc


def line(t, n_views=2, **kw):
    return json.dumps({"t": t, "views": [example_view_doc(**kw) for _ in range(n_views)]})


def test_parse_line_and_round_trip():
    frame = parse_sequence_line(line(0.5) + "\n", 1)
    assert isinstance(frame, SequenceFrame) and frame.t == 0.5 and len(frame.views) == 2
    assert parse_sequence_line(dumps(frame), 7) == frame
    empty = parse_sequence_line('{"t": 1, "views": []}', 2)
    assert empty.views == [] and empty.t == 1.0


def test_errors_name_the_line_and_the_field():
    doc = json.loads(line(0.5))
    doc["views"][1]["detections"][0]["azimuth_hist"][4] = -1.0
    with pytest.raises(SchemaError) as info:
        parse_sequence_line(json.dumps(doc), 3)
    assert str(info.value).startswith(
        "line 3: views[1].detections[0].azimuth_hist[4]: expected a non-negative"
    )
    assert info.value.field == "views[1].detections[0].azimuth_hist[4]"

    doc = json.loads(line(0.5))
    doc["views"][0]["camera"]["fx"] = "x"
    with pytest.raises(CameraError, match=r"^line 9: views\[0\]\.camera\.fx: expected"):
        parse_sequence_line(json.dumps(doc), 9)


@pytest.mark.parametrize(
    ("text", "start"),
    [
        ("", "line 4: expected a JSON object, found an empty line"),
        ("   \n", "line 4: expected a JSON object, found an empty line"),
        ('{"t": 1, "views": [', "line 4: invalid JSON at line 1 column"),
        ("[1, 2]", "line 4: frame: expected an object"),
        ('{"views": []}', "line 4: t: expected a time"),
        ('{"t": NaN, "views": []}', "line 4: invalid JSON: non-standard constant NaN"),
        ('{"t": 1e999, "views": []}', "line 4: t: expected a finite number"),
        ('{"t": true, "views": []}', "line 4: t: expected a finite number"),
        ('{"t": 1}', "line 4: views: expected a list"),
        ('{"t": 1, "views": {}}', "line 4: views: expected a list"),
        ('{"t": 1, "views": [3]}', "line 4: views[0]: expected a kos-detections/1 document"),
        ('{"t": 1, "t": 2, "views": []}', "line 4: invalid JSON: duplicate key 't'"),
    ],
)
def test_malformed_lines(text, start):
    with pytest.raises(SchemaError) as info:
        parse_sequence_line(text, 4)
    assert str(info.value).startswith(start), str(info.value)


def test_read_sequence_file(tmp_path):
    path = tmp_path / "seq.jsonl"
    path.write_text(line(0.0) + "\n\n" + line(0.1, n_views=1) + "\r\n" + line(0.25) + "\n", encoding="utf-8")
    frames = read_sequence(path)
    assert [f.t for f in frames] == [0.0, 0.1, 0.25]
    assert [len(f.views) for f in frames] == [2, 1, 2]


def test_read_sequence_reports_the_bad_line_with_the_file(tmp_path):
    path = tmp_path / "seq.jsonl"
    doc = json.loads(line(0.2))
    doc["views"][0]["detections"][0]["radius_px"] = -3.0
    path.write_text("\n".join([line(0.0), line(0.1), json.dumps(doc)]) + "\n", encoding="utf-8")
    seen = []
    with pytest.raises(SchemaError) as info:
        for frame in iter_sequence(path):
            seen.append(frame.t)
    assert seen == [0.0, 0.1]
    assert str(info.value).startswith(f"{path}: line 3: views[0].detections[0].radius_px: expected")


def test_time_must_increase(tmp_path):
    path = tmp_path / "seq.jsonl"
    path.write_text("\n".join([line(0.0), line(0.5), line(0.5)]) + "\n", encoding="utf-8")
    with pytest.raises(
        SchemaError, match=r"line 3: t: expected a time after the previous frame's 0.5, found 0.5"
    ):
        read_sequence(path)


def test_unreadable_and_binary_files(tmp_path):
    with pytest.raises(SchemaError, match=r"missing\.jsonl: cannot read"):
        read_sequence(tmp_path / "missing.jsonl")
    with pytest.raises(SchemaError, match=r"cannot read"):
        read_sequence(tmp_path)
    binary = tmp_path / "bin.jsonl"
    binary.write_bytes(line(0.0).encode() + b"\n\xff\xfe\x00garbage\n")
    with pytest.raises(SchemaError, match=r"bin\.jsonl: line 2: expected UTF-8 text"):
        read_sequence(binary)
