"""The shared validators (used by fusion and decode too)."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from kosnet.errors import CameraError, SchemaError
from kosnet.schema import validate_covariance, validate_histogram
from kosnet.schema.validation import as_array, as_bool, as_int, as_number, as_str, join_field, prefixed


def test_validate_covariance_accepts_and_symmetrises():
    S = validate_covariance(np.array([[4.0, 1.0], [1.0 + 1e-12, 3.0]]), "c", 2)
    assert S.dtype == np.float64 and S[0, 1] == S[1, 0]
    pose = np.diag([1e-6, 1e-6, 1e-6, 1e-8, 1e-8, 1e-8])
    np.testing.assert_array_equal(validate_covariance(pose, "p", 6), pose)


@pytest.mark.parametrize(
    "matrix",
    [
        [[1.0, 2.0], [2.0, 1.0]],  # indefinite
        [[1.0, 1.0], [1.0, 1.0]],  # singular
        [[1.0, 0.0], [0.0, 1e-13]],  # below the floor 1e-12 * max(1, trace)
        [[1e6, 0.0], [0.0, 1e-7]],  # floor scales with the trace
        [[1.0, 0.1], [0.2, 1.0]],  # not symmetric
        [[1.0, 0.0], [0.0, math.nan]],
        [[1.0, 0.0], [0.0, math.inf]],
        [[1e308, 0.0], [0.0, 1e308]],  # trace overflows
        np.eye(3),
        [[True, False], [False, True]],
        "eye",
    ],
)
def test_validate_covariance_rejects(matrix):
    with pytest.raises(SchemaError) as info:
        validate_covariance(matrix, "m.cov", 2)
    assert info.value.field.startswith("m.cov")


def test_validate_covariance_error_class_and_bound():
    with pytest.raises(CameraError):
        validate_covariance([[1.0, 2.0], [2.0, 1.0]], "c", 2, cls=CameraError)
    with pytest.raises(SchemaError, match="eigenvalues <= 10"):
        validate_covariance([[20.0, 0.0], [0.0, 1.0]], "c", 2, max_eigenvalue=10.0)


def test_validate_histogram():
    h = validate_histogram([0, 1, 2, 0], "h")
    assert h.dtype == np.float64 and h.tolist() == [0.0, 1.0, 2.0, 0.0]
    assert validate_histogram(np.ones(72, dtype=np.float32), "h").shape == (72,)
    with pytest.raises(SchemaError, match=r"^h: expected 72 bins, found 36 bins"):
        validate_histogram(np.ones(36), "h", length=72)
    with pytest.raises(SchemaError, match=r"^h: expected at least 4 bins"):
        validate_histogram([1.0, 1.0], "h")
    with pytest.raises(
        SchemaError, match=r"^h: expected a list of finite numbers, found an array of dtype bool"
    ):
        validate_histogram(np.ones(8, dtype=bool), "h")
    with pytest.raises(SchemaError, match=r"^h: expected a list of finite numbers, found an array of shape"):
        validate_histogram(np.ones((8, 2)), "h")


def test_scalar_validators():
    assert as_number(3, "x") == 3.0 and isinstance(as_number(3, "x"), float)
    assert as_number(np.float32(0.5), "x", lo=0.0, hi=1.0) == 0.5
    for bad in (True, "1", None, [1.0], math.nan, -math.inf, 10**400):
        with pytest.raises(SchemaError, match=r"^x: expected a finite number"):
            as_number(bad, "x")
    with pytest.raises(SchemaError, match=r"^x: expected a finite number > 0"):
        as_number(0.0, "x", lo=0.0, lo_open=True)
    assert as_int(4.0, "n") == 4 and as_int(np.int64(3), "n", lo=0) == 3
    for bad in (4.5, True, "4", math.inf, -1):
        with pytest.raises(SchemaError):
            as_int(bad, "n", lo=0)
    assert as_bool(False, "b") is False
    with pytest.raises(SchemaError, match=r"^b: expected true or false, found 1"):
        as_bool(1, "b")
    assert as_str("mug#2", "o") == "mug#2"
    for bad in ("", "   ", "a\x00b", "x" * 300, 5, None):
        with pytest.raises(SchemaError):
            as_str(bad, "o")


def test_as_array_names_the_element():
    with pytest.raises(SchemaError, match=r"^m\[1\]\[0\]: expected a finite number, found 'x'"):
        as_array([[1, 2], ["x", 3]], "m", (2, 2))
    with pytest.raises(SchemaError, match=r"^m\[1\]: expected a list of 2 finite numbers, found \[3\]"):
        as_array([[1, 2], [3]], "m", (2, 2))
    out = as_array((1, 2.5), "v", (2,))
    assert out.tolist() == [1.0, 2.5] and out.flags.writeable


def test_join_and_prefixed():
    assert join_field("", "a") == "a"
    assert join_field("views[1]", "camera.fx") == "views[1].camera.fx"
    assert join_field("views", "[1]") == "views[1]"
    err = SchemaError("camera.fx: expected x, found y", field="camera.fx")
    moved = prefixed(err, "views[2]")
    assert type(moved) is SchemaError and moved.field == "views[2].camera.fx"
    assert str(moved) == "views[2].camera.fx: expected x, found y"
    assert str(prefixed(err, "", strip="camera")) == "fx: expected x, found y"


def test_schema_and_metrics_import_nothing_heavy():
    code = (
        "import sys, kosnet.schema, kosnet.metrics\n"
        "heavy = ('torch', 'moderngl', 'rerun', 'matplotlib', 'gtsam')\n"
        "print(','.join(m for m in heavy if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""
