"""The kos-fused/1 document (DESIGN section 6): :class:`FusedEstimate`, :class:`ViewFit` and
:func:`parse_fused`."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from kosnet.errors import KosnetError, SchemaError, field_error
from kosnet.schema._util import fields_equal, frozen, matrix_json
from kosnet.schema.validation import (
    _Raw,
    _validate_rigid,
    as_array,
    as_bool,
    as_int,
    as_number,
    as_str,
    join_field,
    prefixed,
    validate_covariance,
)

__all__ = ["FUSED_SCHEMA", "YAW_BINS", "ViewFit", "FusedEstimate", "parse_fused"]

FUSED_SCHEMA = "kos-fused/1"
YAW_BINS = 72
"""Bins of ``yaw_posterior``: bin k is ``world_from_object @ Rz(5k deg)``."""

_NOTHING = _Raw("nothing")


@dataclass(frozen=True)
class ViewFit:
    """How one input view fits the fused estimate.

    Attributes:
        nll: the view's negative log-likelihood at the estimate (finite; it may be negative).
        inlier: whether the robust model kept the view as an inlier.
    """

    nll: float
    inlier: bool

    def __post_init__(self) -> None:
        object.__setattr__(self, "nll", as_number(self.nll, "nll"))
        object.__setattr__(self, "inlier", as_bool(self.inlier, "inlier"))

    def to_json(self) -> dict[str, Any]:
        """``{"nll": float, "inlier": bool}``."""
        return {"nll": self.nll, "inlier": self.inlier}


@dataclass(frozen=True, eq=False, kw_only=True)
class FusedEstimate:
    """A fused pose estimate of one object instance (kos-fused/1).

    Attributes:
        object: the instance name: the object's name, ``"mug#2"`` for a second instance.
        world_from_object: (4, 4) rigid pose, metres (read-only float64, values as given).
        covariance: (6, 6) symmetric positive-definite covariance of ``world_from_object`` in GTSAM's
            tangent convention ([omega, v], right perturbation).
        yaw_posterior: (72,) posterior over rotations about the object's own z-axis, summing to 1:
            bin k is ``world_from_object @ Rz(5k deg)``; bin 0 is the estimate itself.
        views: one :class:`ViewFit` per input document, in input order.
        iterations: optimiser iterations (>= 0).
        time_s: wall time of the solve, seconds (>= 0).
        t: the frame time in seconds for tracking, or None.

    Raises:
        SchemaError: naming the first invalid field (``PoseError`` for a non-rigid pose).
    """

    object: str
    world_from_object: np.ndarray
    covariance: np.ndarray
    yaw_posterior: np.ndarray
    views: list[ViewFit]
    iterations: int
    time_s: float
    t: float | None = None

    def __post_init__(self) -> None:
        put = object.__setattr__
        put(self, "object", as_str(self.object, "object"))
        put(self, "world_from_object", frozen(_validate_rigid(self.world_from_object, "world_from_object")))
        put(self, "covariance", frozen(validate_covariance(self.covariance, "covariance", 6)))
        yaw = as_array(self.yaw_posterior, "yaw_posterior", (YAW_BINS,))
        if np.any(yaw < 0.0) or abs(float(yaw.sum()) - 1.0) > 1e-6:
            raise field_error(
                SchemaError,
                "yaw_posterior",
                f"{YAW_BINS} non-negative numbers summing to 1",
                _Raw(f"min {float(yaw.min()):.3g}, sum {float(yaw.sum()):.9g}"),
            )
        put(self, "yaw_posterior", frozen(yaw))
        if isinstance(self.views, (str, bytes, dict)) or not isinstance(self.views, Sequence):
            raise field_error(SchemaError, "views", "a list of ViewFit", self.views)
        views = list(self.views)
        for i, v in enumerate(views):
            if not isinstance(v, ViewFit):
                raise field_error(SchemaError, f"views[{i}]", "a ViewFit", v)
        put(self, "views", views)
        put(self, "iterations", as_int(self.iterations, "iterations", lo=0))
        put(self, "time_s", as_number(self.time_s, "time_s", lo=0.0))
        if self.t is not None:
            put(self, "t", as_number(self.t, "t"))

    __eq__ = fields_equal

    def to_json(self) -> dict[str, Any]:
        """The kos-fused/1 document; ``t`` only when set."""
        doc: dict[str, Any] = {
            "schema": FUSED_SCHEMA,
            "object": self.object,
            "world_from_object": matrix_json(self.world_from_object),
            "covariance": matrix_json(self.covariance),
            "yaw_posterior": matrix_json(self.yaw_posterior),
            "views": [v.to_json() for v in self.views],
            "iterations": self.iterations,
            "time_s": self.time_s,
        }
        if self.t is not None:
            doc["t"] = self.t
        return doc

    @classmethod
    def from_json(cls, doc: Any, field: str = "") -> FusedEstimate:
        """Same as :func:`parse_fused`."""
        return parse_fused(doc, field=field)


_REQUIRED = ("object", "world_from_object", "covariance", "yaw_posterior", "views", "iterations", "time_s")


def parse_fused(doc: Any, *, field: str = "") -> FusedEstimate:
    """Parse and validate one kos-fused/1 document.

    Raises:
        SchemaError: naming the field (``views[1].inlier: expected true or false, found 1``).
    """
    if not isinstance(doc, dict):
        raise field_error(SchemaError, field or "document", f"a {FUSED_SCHEMA} document (a JSON object)", doc)
    schema = doc.get("schema", _NOTHING)
    if not isinstance(schema, str) or schema != FUSED_SCHEMA:
        raise field_error(SchemaError, join_field(field, "schema"), repr(FUSED_SCHEMA), schema)
    for key in _REQUIRED:
        if doc.get(key) is None:
            raise field_error(
                SchemaError, join_field(field, key), "a value (required)", doc.get(key, _NOTHING)
            )
    raw_views = doc["views"]
    if not isinstance(raw_views, list):
        raise field_error(
            SchemaError, join_field(field, "views"), "a list of {nll, inlier} objects", raw_views
        )
    views = []
    for i, item in enumerate(raw_views):
        where = join_field(field, f"views[{i}]")
        if not isinstance(item, dict):
            raise field_error(SchemaError, where, "an object {nll, inlier}", item)
        for key in ("nll", "inlier"):
            if key not in item:
                raise field_error(SchemaError, join_field(where, key), "a value (required)", _NOTHING)
        try:
            views.append(ViewFit(item["nll"], item["inlier"]))
        except KosnetError as err:
            raise prefixed(err, where) from None
    try:
        return FusedEstimate(
            object=doc["object"],
            world_from_object=doc["world_from_object"],
            covariance=doc["covariance"],
            yaw_posterior=doc["yaw_posterior"],
            views=views,
            iterations=doc["iterations"],
            time_s=doc["time_s"],
            t=doc.get("t"),
        )
    except KosnetError as err:
        raise prefixed(err, field) from None
