"""Fuzzed malformed documents: each gives a clear error naming a field, never a crash or a NaN.

Hypothesis builds batches of mutated multi-view inputs; each batch runs in one child process (so a
segfault inside GTSAM shows as a failed batch, not a dead test run, without a Python start per case).
"""

import copy
import json
import math
import subprocess
import sys
import textwrap

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fusion.simulate import simulate_scene
from kosnet.objects import load_object

BASE = simulate_scene(load_object("mug"), 2, np.random.default_rng(0)).views

VIEW_PATHS = [
    ("schema",),
    ("camera",),
    ("camera", "fx"),
    ("camera", "cy"),
    ("camera", "width"),
    ("world_from_camera",),
    ("world_from_camera", 0, 0),
    ("world_from_camera", 3),
    ("detections",),
]
DET_KEYS = [
    "object",
    "score",
    "center_px",
    "center_cov_px2",
    "north_px",
    "north_cov_px2",
    "radius_px",
    "radius_std_px",
    "elevation_hist",
    "azimuth_hist",
    "inplane_x_hist",
    "cam_from_object",
    "pose_covariance",
]
DET_PATHS = [(k,) for k in DET_KEYS] + [
    ("center_px", 1),
    ("center_cov_px2", 0, 1),
    ("center_cov_px2", 1, 1),
    ("north_cov_px2", 0, 0),
    ("azimuth_hist", 5),
    ("elevation_hist", 0),
    ("inplane_x_hist", 71),
    ("cam_from_object", 2, 3),
    ("cam_from_object", 0, 0),
    ("pose_covariance", 0, 0),
    ("pose_covariance", 2, 4),
]
VALUES = [
    math.nan,
    math.inf,
    -math.inf,
    -1.0,
    0.0,
    1e-300,
    1e308,
    10**400,
    "x",
    None,
    True,
    [],
    {},
    [1.0, 2.0],
    [[1.0, 0.0], [0.0, -1.0]],
    [0.0] * 72,
    [-1.0] * 36,
    [[0.0] * 6] * 6,
    "kos-detections/2",
]

mutation = st.tuples(
    st.integers(0, len(BASE) - 1),
    st.booleans(),  # detection-level?
    st.integers(0, 10**6),  # path choice
    st.one_of(st.sampled_from(VALUES), st.floats(allow_nan=True, allow_infinity=True)),
    st.sampled_from(["set", "set", "set", "delete", "scale"]),
)
case = st.tuples(st.lists(mutation, min_size=1, max_size=3), st.sampled_from(["histogram", "gaussian"]))


def _apply(views, mut):
    v, det_level, choice, value, op = mut
    node = views[v]
    if det_level:
        dets = node.get("detections")
        if not isinstance(dets, list) or not dets or not isinstance(dets[0], dict):
            return
        node = dets[0]
        path = DET_PATHS[choice % len(DET_PATHS)]
    else:
        path = VIEW_PATHS[choice % len(VIEW_PATHS)]
    for key in path[:-1]:
        try:
            node = node[key]
        except (KeyError, IndexError, TypeError):
            return
    key = path[-1]
    try:
        if op == "delete" and isinstance(node, dict):
            node.pop(key, None)
        elif op == "scale" and isinstance(node[key], list):
            node[key] = [x * -1.0 if isinstance(x, float) else x for x in node[key]]
        else:
            node[key] = value
    except (KeyError, IndexError, TypeError):
        return


CHILD = textwrap.dedent(
    """
    import json, sys, numpy as np
    from fusion import fuse
    from kosnet.errors import KosnetError
    out = []
    for views, lik in json.loads(sys.stdin.read()):
        try:
            res = fuse(views, likelihood=lik)
        except KosnetError as err:
            out.append(["error", type(err).__name__, str(err), isinstance(err, ValueError)])
            continue
        except Exception as err:  # anything else is a bug
            out.append(["unexpected", type(err).__name__, repr(err), False])
            continue
        arrays = [a for e in res.values() for a in (e.covariance, e.world_from_object, e.yaw_posterior)]
        finite = all(np.all(np.isfinite(a)) for a in arrays)
        out.append(["ok", "", str(sorted(res)), bool(finite)])
    print(json.dumps(out))
    """
)


def _run_batch(cases):
    payload = json.dumps(cases, allow_nan=True)
    proc = subprocess.run(
        [sys.executable, "-c", CHILD], input=payload, capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, f"child crashed (status {proc.returncode}): {proc.stderr[-2000:]}"
    return json.loads(proc.stdout)


@settings(
    max_examples=4, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large]
)
@given(st.lists(case, min_size=30, max_size=30))
def test_fuzzed_documents_give_clear_errors(batch):
    cases = []
    for muts, lik in batch:
        views = copy.deepcopy(BASE)
        for m in muts:
            _apply(views, m)
        cases.append([views, lik])
    results = _run_batch(cases)
    assert len(results) == len(cases)
    for (kind, name, message, flag), (views, _) in zip(results, cases, strict=True):
        assert kind != "unexpected", f"{name}: {message}"
        if kind == "error":
            assert flag, f"{name} is not a ValueError"
            head = message.split(":", 1)[0]
            assert head.startswith(("views", "likelihood")) or "views[" in message, message
            assert "\\n" not in message and len(message) < 400, message
        else:
            assert flag, f"non-finite estimate for {views}"


EXTREMES = [
    (("world_from_camera", 0, 3), 1e8),
    (("detections", 0, "radius_px"), 1e-3),
    (("detections", 0, "radius_px"), 1e6),
    (("detections", 0, "center_px"), [1e6, -1e6]),
    (("detections", 0, "center_cov_px2"), [[1e12, 0.0], [0.0, 1e12]]),
    (("detections", 0, "radius_std_px"), 1e-6),
    (("detections", 0, "north_px"), [1e6, 1e6]),
    (("detections", 0, "north_cov_px2"), [[1e-10, 0.0], [0.0, 1e-10]]),
    (("detections", 0, "azimuth_hist"), [1e-300] * 72),
    (("detections", 0, "azimuth_hist"), [1e300] * 72),
    (("detections", 0, "elevation_hist"), [0.0] * 35 + [1.0]),
    (("detections", 0, "pose_covariance"), (np.eye(6) * 1e-11).tolist()),
    (("detections", 0, "pose_covariance"), (np.eye(6) * 1e30).tolist()),
    (("camera", "cx"), -1e5),
]


def test_extreme_but_valid_values_fuse_or_fail_cleanly():
    cases = []
    for path, value in EXTREMES:
        for lik in ("histogram", "gaussian"):
            views = copy.deepcopy(BASE)
            for v in views:  # every view at once: no sane view to lean on
                node = v
                for key in path[:-1]:
                    node = node[key]
                node[path[-1]] = copy.deepcopy(value)
            cases.append([views, lik])
    for (kind, name, message, flag), (path, value) in zip(
        _run_batch(cases), [e for e in EXTREMES for _ in range(2)], strict=False
    ):
        assert kind != "unexpected", f"{path}={value!r}: {name}: {message}"
        assert flag, f"{path}={value!r}: {message}"
