"""kos-fused/1: round trip, the optional ``t``, and malformed fields."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kosnet.errors import PoseError, SchemaError
from kosnet.schema import FusedEstimate, ViewFit, dumps, loads, parse_fused
from kosnet.schema.examples import example_fused_doc
from tests.schema.test_detections import DELETE, NOT_ROT, mutate


def test_round_trip_and_t_only_when_set():
    doc = example_fused_doc()
    est = parse_fused(doc)
    assert "t" not in est.to_json() and est.t is None
    assert est.to_json() == doc
    assert parse_fused(loads(dumps(est))) == est
    with_t = parse_fused(example_fused_doc(t=12.5))
    assert with_t.to_json()["t"] == 12.5
    assert with_t.to_json()["schema"] == "kos-fused/1" and with_t.to_json()["object"] == "mug"


def test_python_api():
    doc = example_fused_doc(object_name="mug#2", n_views=3)
    est = FusedEstimate(
        object="mug#2",
        world_from_object=np.array(doc["world_from_object"]),
        covariance=np.array(doc["covariance"]),
        yaw_posterior=np.array(doc["yaw_posterior"]),
        views=[ViewFit(3.5, True), ViewFit(4.5, True), ViewFit(5.5, True)],
        iterations=7,
        time_s=0.012,
    )
    assert est == parse_fused(doc)
    assert isinstance(est.views, list) and est.views[0] == ViewFit(3.5, True)
    with pytest.raises(SchemaError, match=r"^views\[0\]: expected a ViewFit"):
        FusedEstimate(**{**est.__dict__, "views": [{"nll": 1.0, "inlier": True}]})


NAN = math.nan
CASES = [
    (("schema",), "kos-detections/1", SchemaError, "schema"),
    (("schema",), DELETE, SchemaError, "schema"),
    (("object",), "", SchemaError, "object"),
    (("object",), DELETE, SchemaError, "object"),
    (("world_from_object",), NOT_ROT, PoseError, "world_from_object"),
    (("world_from_object", 0, 3), NAN, SchemaError, "world_from_object[0][3]"),
    (("covariance",), np.eye(6)[:5].tolist(), SchemaError, "covariance"),
    (("covariance",), np.zeros((6, 6)).tolist(), SchemaError, "covariance"),
    (("yaw_posterior",), [1.0 / 36] * 36, SchemaError, "yaw_posterior"),
    (("yaw_posterior",), [1.0] * 72, SchemaError, "yaw_posterior"),
    (("yaw_posterior", 0), -0.01, SchemaError, "yaw_posterior"),
    (("yaw_posterior", 1), NAN, SchemaError, "yaw_posterior[1]"),
    (("views",), {}, SchemaError, "views"),
    (("views", 1), 3.0, SchemaError, "views[1]"),
    (("views", 1, "inlier"), 1, SchemaError, "views[1].inlier"),
    (("views", 1, "inlier"), DELETE, SchemaError, "views[1].inlier"),
    (("views", 0, "nll"), NAN, SchemaError, "views[0].nll"),
    (("views", 0, "nll"), "3.5", SchemaError, "views[0].nll"),
    (("iterations",), -1, SchemaError, "iterations"),
    (("iterations",), 2.5, SchemaError, "iterations"),
    (("iterations",), True, SchemaError, "iterations"),
    (("time_s",), -0.1, SchemaError, "time_s"),
    (("time_s",), DELETE, SchemaError, "time_s"),
    (("t",), math.inf, SchemaError, "t"),
    (("t",), "12", SchemaError, "t"),
]


@pytest.mark.parametrize(
    ("path", "value", "cls", "field"), CASES, ids=[f"{c[3]}-{i}" for i, c in enumerate(CASES)]
)
def test_malformed_field_is_named(path, value, cls, field):
    doc = mutate(example_fused_doc(t=1.0), path, value)
    with pytest.raises(cls) as info:
        parse_fused(doc)
    assert info.value.field == field
    assert str(info.value).startswith(f"{field}: expected ")


def test_prefix_and_top_level_type():
    with pytest.raises(SchemaError, match=r"^document: expected a kos-fused/1 document"):
        parse_fused([example_fused_doc()])
    bad = mutate(example_fused_doc(), ("time_s",), -1.0)
    with pytest.raises(SchemaError, match=r"^out\[4\]\.time_s: "):
        parse_fused(bad, field="out[4]")
