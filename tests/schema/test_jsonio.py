"""Strict JSON reading, numpy-aware dumps, atomic writes that never half-write or write NaN."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from kosnet.errors import SchemaError
from kosnet.schema import dumps, loads, read_json, to_jsonable, write_json_atomic
from kosnet.schema.examples import example_view_doc


@pytest.mark.parametrize(
    ("text", "start"),
    [
        ("{", "f.json: invalid JSON at line 1 column 2"),
        ('{"a": 1,\n "b": }', "f.json: invalid JSON at line 2 column 7"),
        ("[NaN]", "f.json: invalid JSON: non-standard constant NaN"),
        ("[-Infinity]", "f.json: invalid JSON: non-standard constant -Infinity"),
        ('{"a": 1, "a": 2}', "f.json: invalid JSON: duplicate key 'a'"),
        ("[" * 100000 + "]" * 100000, "f.json: invalid JSON"),
        ("1" * 5000, "f.json: invalid JSON"),
    ],
)
def test_loads_rejects(text, start):
    with pytest.raises(SchemaError) as info:
        loads(text, "f.json")
    assert str(info.value).startswith(start), str(info.value)


def test_loads_bytes_and_non_utf8():
    assert loads(b'{"a": [1, 2.5]}') == {"a": [1, 2.5]}
    with pytest.raises(SchemaError, match=r"^x: expected UTF-8 JSON text"):
        loads(b'{"a": "\xff"}', "x")


def test_read_json_names_the_file(tmp_path):
    with pytest.raises(SchemaError, match=r"nope\.json: cannot read: No such file"):
        read_json(tmp_path / "nope.json")
    with pytest.raises(SchemaError, match=r"^--camera: cannot read"):
        read_json(tmp_path / "nope.json", "--camera")
    bad = tmp_path / "bad.json"
    bad.write_text('{"fx": 1,,}')
    with pytest.raises(SchemaError, match=r"bad\.json: invalid JSON at line 1 column 10"):
        read_json(bad)
    good = tmp_path / "good.json"
    good.write_text(json.dumps(example_view_doc()))
    assert read_json(good) == example_view_doc()


def test_to_jsonable_converts_numpy_and_names_nan():
    obj = {"a": np.arange(3), "b": np.float32(0.5), "c": (np.int64(2), np.bool_(True)), "d": np.eye(2)}
    assert to_jsonable(obj) == {"a": [0, 1, 2], "b": 0.5, "c": [2, True], "d": [[1.0, 0.0], [0.0, 1.0]]}
    with pytest.raises(SchemaError, match=r"^detections\[0\]\.score: expected a finite number, found nan"):
        dumps({"detections": [{"score": float("nan")}]})
    with pytest.raises(SchemaError, match=r"^m\[1\]\[0\]: expected a finite number, found inf"):
        dumps({"m": np.array([[0.0, 1.0], [np.inf, 0.0]])})
    with pytest.raises(SchemaError, match=r"^k: expected string keys"):
        dumps({"k": {1: 2}})
    with pytest.raises(SchemaError, match=r"^value: expected a JSON value, found set"):
        dumps({1, 2})


def test_dumps_round_trips_floats_exactly():
    x = np.array([0.1 + 0.2, 1e-300, 2.0**-1074, 123456789.123456789])
    assert np.array_equal(np.array(loads(dumps(x))), x)


def test_write_json_atomic_writes_and_replaces(tmp_path):
    path = tmp_path / "out.json"
    write_json_atomic(path, {"a": np.arange(2)})
    assert json.loads(path.read_text()) == {"a": [0, 1]}
    assert path.read_text().endswith("\n")
    write_json_atomic(path, {"a": 2}, indent=None)
    assert path.read_text() == '{"a": 2}\n'
    assert sorted(os.listdir(tmp_path)) == ["out.json"]


def test_write_json_atomic_refuses_nan_and_keeps_the_old_file(tmp_path):
    path = tmp_path / "out.json"
    write_json_atomic(path, {"a": 1})
    with pytest.raises(SchemaError, match=r"out\.json: a\[1\]: expected a finite number, found nan"):
        write_json_atomic(path, {"a": [1.0, float("nan")]})
    assert json.loads(path.read_text()) == {"a": 1}
    assert sorted(os.listdir(tmp_path)) == ["out.json"]


def test_write_error_leaves_old_file_and_no_temporary(tmp_path, monkeypatch):
    path = tmp_path / "out.json"
    write_json_atomic(path, {"a": 1})

    def full_disk(fd):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "fsync", full_disk)
    with pytest.raises(OSError, match="No space left"):
        write_json_atomic(path, {"a": 2})
    monkeypatch.undo()
    assert json.loads(path.read_text()) == {"a": 1}
    assert sorted(os.listdir(tmp_path)) == ["out.json"]
