"""Small document files: ``CAM.json`` (a camera object), ``POSE.json`` and multi-view ``VIEWS.json``."""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from kosnet.errors import KosnetError, SchemaError, field_error
from kosnet.geometry.camera import CameraIntrinsics
from kosnet.schema.detections import View, parse_camera, parse_views
from kosnet.schema.jsonio import read_json
from kosnet.schema.validation import _Raw, _validate_rigid

__all__ = ["read_camera_file", "read_pose_file", "read_views_file", "pose_file_json"]


def _in_file(err: KosnetError, path: str | os.PathLike[str]) -> KosnetError:
    return type(err)(f"{path}: {err}", field=err.field)


def read_camera_file(path: str | os.PathLike[str]) -> CameraIntrinsics:
    """Read a camera file: the same object as a document's ``"camera"``.

    Example file: ``{"fx": 600.0, "fy": 600.0, "cx": 319.5, "cy": 239.5, "width": 640, "height": 480}``.

    Raises:
        SchemaError: unreadable file or invalid JSON, naming the file.
        CameraError: ``CAM.json: fx: expected a finite positive number, found -1.0``.
    """
    doc = read_json(path)
    try:
        return parse_camera(doc, "")
    except KosnetError as err:
        raise _in_file(err, path) from None


def read_pose_file(path: str | os.PathLike[str]) -> np.ndarray:
    """Read a pose file ``{"cam_from_object": 4x4}`` (metres) and return the (4, 4) float64 pose.

    Raises:
        SchemaError: unreadable file, invalid JSON, missing key, wrong shape or types, NaN.
        PoseError: ``POSE.json: cam_from_object: expected a rotation block ...`` for a non-rigid matrix.
    """
    doc = read_json(path)
    try:
        if not isinstance(doc, dict):
            raise field_error(SchemaError, "document", 'an object {"cam_from_object": 4x4}', doc)
        if doc.get("cam_from_object") is None:
            raise field_error(
                SchemaError,
                "cam_from_object",
                "a 4x4 pose (required)",
                doc.get("cam_from_object", _Raw("nothing")),
            )
        return _validate_rigid(doc["cam_from_object"], "cam_from_object")
    except KosnetError as err:
        raise _in_file(err, path) from None


def pose_file_json(cam_from_object: Any) -> dict[str, Any]:
    """The POSE.json document for a pose (validated): ``{"cam_from_object": [[...], ...]}``."""
    return {"cam_from_object": _validate_rigid(cam_from_object, "cam_from_object").tolist()}


def read_views_file(path: str | os.PathLike[str]) -> list[View]:
    """Read a multi-view input (a JSON list of kos-detections/1 documents, or one document).

    Raises:
        SchemaError (or CameraError / PoseError): ``VIEWS.json: views[1].detections[0].score: ...``.
    """
    doc = read_json(path)
    try:
        return parse_views(doc)
    except KosnetError as err:
        raise _in_file(err, path) from None
