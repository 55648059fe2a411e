"""Fuzzing the JSON parsers (issue 13): mutations of valid documents give a valid object or a
KosnetError naming the field, never another exception; mutations that are certainly malformed are
always rejected (no silent acceptance).
"""

from __future__ import annotations

import copy
import json
import math

import numpy as np
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from kosnet.errors import KosnetError
from kosnet.schema import (
    FusedEstimate,
    SequenceFrame,
    View,
    loads,
    parse_detections,
    parse_fused,
    parse_sequence_line,
)
from kosnet.schema.examples import example_fused_doc, example_view_doc

BASE = example_view_doc(2)
BASE_FUSED = example_fused_doc(t=3.0)
FUZZ = settings(
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much],
)

NAN, INF = math.nan, math.inf
# Values that can never stand for a number (a numeric leaf replaced by one of these is malformed).
NOT_A_NUMBER = st.one_of(
    st.none(),
    st.booleans(),
    st.sampled_from([NAN, INF, -INF]),
    st.text(max_size=6),
    st.lists(st.floats(-5, 5), max_size=3),
    st.dictionaries(st.text(max_size=3), st.integers(), max_size=2),
)
ANY_VALUE = st.one_of(
    NOT_A_NUMBER,
    st.integers(min_value=-(10**20), max_value=10**20),
    st.sampled_from([0, -1, 1, 0.0, -0.0, 1e308, -1e308, 5e-324, 1e-300, 1e7, 10**400, -(10**400)]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.just([]),
    st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=8),
    st.lists(st.floats(0, 10), min_size=0, max_size=80),
    st.lists(st.lists(st.floats(-10, 10), max_size=5), max_size=5),
)


def _set(doc, path, value):
    node = doc
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value


def _path_text(path) -> str:
    out = ""
    for key in path:
        out += f"[{key}]" if isinstance(key, int) else (f".{key}" if out else key)
    return out


def _leaves(node, path=()):
    """Paths of every number in a document, grouped by their parent container."""
    groups: dict[tuple, list[tuple]] = {}

    def walk(n, p):
        if isinstance(n, dict):
            for k, v in n.items():
                walk(v, p + (k,))
        elif isinstance(n, list):
            for i, v in enumerate(n):
                walk(v, p + (i,))
        elif isinstance(n, (int, float)) and not isinstance(n, bool):
            groups.setdefault(p[:-1], []).append(p)

    walk(node, path)
    return [g for _, g in sorted(groups.items(), key=lambda kv: str(kv[0]))]


def _keys(node, path=()):
    """Paths of every key of every object in a document."""
    out = []
    if isinstance(node, dict):
        for k, v in node.items():
            out.append(path + (k,))
            out.extend(_keys(v, path + (k,)))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            out.extend(_keys(v, path + (i,)))
    return out


LEAF_GROUPS = _leaves(BASE)
# Keys whose deletion alone leaves a valid document.
DELETABLE = {("world_from_camera",)} | {("detections", i, "pose_covariance") for i in range(2)}
REQUIRED_KEYS = [p for p in _keys(BASE) if p not in DELETABLE]


@st.composite
def node_paths(draw, doc):
    """A random path into ``doc``: descend into containers with probability 0.75."""
    path: list = []
    node = doc
    while isinstance(node, (dict, list)) and node and draw(st.integers(0, 3)) > 0:
        key = (
            draw(st.sampled_from(sorted(node)))
            if isinstance(node, dict)
            else draw(st.integers(0, len(node) - 1))
        )
        path.append(key)
        node = node[key]
    return tuple(path)


@st.composite
def mutated(draw, base):
    """A copy of ``base`` with one to three random mutations."""
    doc = copy.deepcopy(base)
    for _ in range(draw(st.integers(1, 3))):
        path = draw(node_paths(doc))
        op = draw(st.sampled_from(["replace", "delete", "duplicate", "wrap", "scale", "extra_key"]))
        if not path:
            op = "replace"
        if op == "replace":
            value = draw(ANY_VALUE)
            if not path:
                return value
            _set(doc, path, value)
        else:
            parent = doc
            for key in path[:-1]:
                parent = parent[key]
            key = path[-1]
            current = parent[key]
            if op == "delete":
                del parent[key]
            elif op == "duplicate" and isinstance(parent, list):
                parent.insert(key, copy.deepcopy(current))
            elif op == "wrap":
                parent[key] = [current]
            elif op == "scale" and isinstance(current, float):
                parent[key] = current * draw(st.sampled_from([-1, 0, 1e300, 1e-300, 2, -1e-9]))
            elif op == "extra_key" and isinstance(current, dict):
                current[draw(st.text(max_size=5))] = draw(ANY_VALUE)
    return doc


def _check_error(err: KosnetError) -> None:
    message = str(err)
    assert message and "\n" not in message
    assert ": expected " in message or "invalid JSON" in message or "empty line" in message, message


@settings(FUZZ, max_examples=1000)
@given(mutated(BASE))
def test_parse_detections_never_crashes(doc):
    try:
        view = parse_detections(doc)
    except KosnetError as err:
        event(f"rejected: {type(err).__name__}")
        _check_error(err)
        return
    event("valid")
    assert isinstance(view, View)
    again = parse_detections(json.loads(json.dumps(view.to_json(), allow_nan=False)))
    assert again == view
    for det in view.detections:
        for arr in (
            det.center_px,
            det.center_cov_px2,
            det.azimuth_hist,
            det.elevation_hist,
            det.inplane_x_hist,
        ):
            assert np.all(np.isfinite(arr))


@settings(FUZZ, max_examples=600)
@given(st.sampled_from(LEAF_GROUPS).flatmap(st.sampled_from), NOT_A_NUMBER)
def test_a_non_number_anywhere_is_rejected_and_named(path, value):
    doc = copy.deepcopy(BASE)
    _set(doc, path, value)
    try:
        parse_detections(doc)
    except KosnetError as err:
        target = _path_text(path)
        assert err.field is not None
        assert (
            target == err.field or target.startswith(err.field + ".") or target.startswith(err.field + "[")
        ), (
            target,
            str(err),
        )
        return
    raise AssertionError(f"silently accepted {value!r} at {_path_text(path)}")


@settings(FUZZ, max_examples=200)
@given(st.sampled_from(REQUIRED_KEYS))
def test_deleting_a_required_key_is_rejected_and_named(path):
    doc = copy.deepcopy(BASE)
    parent = doc
    for key in path[:-1]:
        parent = parent[key]
    del parent[path[-1]]
    try:
        parse_detections(doc)
    except KosnetError as err:
        assert err.field == _path_text(path), (path, str(err))
        return
    raise AssertionError(f"silently accepted a document without {_path_text(path)}")


BASE_LINE = json.dumps({"t": 1.5, "views": [BASE, example_view_doc(1)]})


@st.composite
def mutated_lines(draw):
    kind = draw(st.sampled_from(["structure", "truncate", "insert", "delete", "flip"]))
    if kind == "structure":
        frame = {"t": 1.5, "views": [copy.deepcopy(BASE)]}
        frame = draw(mutated(frame))
        try:
            return json.dumps(frame)
        except (TypeError, ValueError):  # e.g. a non-string key drawn into a dict; still a test line
            return json.dumps(frame, default=str)
    text = BASE_LINE
    i = draw(st.integers(0, len(text)))
    if kind == "truncate":
        return text[:i]
    if kind == "insert":
        return text[:i] + draw(st.text(min_size=1, max_size=5)) + text[i:]
    if kind == "delete":
        return text[:i] + text[i + draw(st.integers(1, 20)) :]
    return text[:i] + draw(st.characters()) + text[i + 1 :]


@settings(FUZZ, max_examples=600)
@given(mutated_lines())
def test_parse_sequence_line_never_crashes(text):
    try:
        frame = parse_sequence_line(text, 5)
    except KosnetError as err:
        event(f"rejected: {type(err).__name__}")
        assert str(err).startswith("line 5: "), str(err)
        _check_error(err)
        return
    event("valid")
    assert isinstance(frame, SequenceFrame) and math.isfinite(frame.t)


@settings(FUZZ, max_examples=300)
@given(mutated(BASE_FUSED))
def test_parse_fused_never_crashes(doc):
    try:
        est = parse_fused(doc)
    except KosnetError as err:
        _check_error(err)
        return
    assert isinstance(est, FusedEstimate)
    assert abs(float(est.yaw_posterior.sum()) - 1.0) <= 1e-6


@settings(FUZZ, max_examples=300)
@given(st.one_of(st.text(max_size=60), st.binary(max_size=60)))
def test_loads_never_crashes(text):
    try:
        loads(text, "x")
    except KosnetError as err:
        assert str(err).startswith("x: ")
