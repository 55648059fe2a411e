"""Typed documents and their strict JSON: detections (kos-detections/1), fused estimates
(kos-fused/1), sequences (JSON Lines), camera and pose files (DESIGN section 6).

Torch-free: ``fusion`` depends on this package and must run without torch, moderngl or rerun.
Every malformed field raises a :class:`~kosnet.errors.KosnetError` subclass (``SchemaError``;
``CameraError`` for cameras; ``PoseError`` for non-rigid poses) whose message starts with the field's
full path, e.g. ``detections[2].center_cov_px2: expected a symmetric positive-definite 2x2 matrix,
found ...``.

Example:
    >>> from kosnet.schema import parse_detections
    >>> from kosnet.schema.examples import example_view_doc
    >>> view = parse_detections(example_view_doc())
    >>> view.detections[0].object
    'mug'
"""

from kosnet.schema.detections import (
    DETECTIONS_SCHEMA,
    Detection,
    View,
    parse_camera,
    parse_detections,
    parse_views,
)
from kosnet.schema.files import pose_file_json, read_camera_file, read_pose_file, read_views_file
from kosnet.schema.fused import FUSED_SCHEMA, YAW_BINS, FusedEstimate, ViewFit, parse_fused
from kosnet.schema.jsonio import dumps, loads, read_json, to_jsonable, write_bytes_atomic, write_json_atomic
from kosnet.schema.sequence import SequenceFrame, iter_sequence, parse_sequence_line, read_sequence
from kosnet.schema.validation import validate_covariance, validate_histogram

__all__ = [
    "DETECTIONS_SCHEMA",
    "FUSED_SCHEMA",
    "YAW_BINS",
    "Detection",
    "View",
    "ViewFit",
    "FusedEstimate",
    "SequenceFrame",
    "parse_camera",
    "parse_detections",
    "parse_views",
    "parse_fused",
    "parse_sequence_line",
    "iter_sequence",
    "read_sequence",
    "read_camera_file",
    "read_pose_file",
    "read_views_file",
    "pose_file_json",
    "validate_covariance",
    "validate_histogram",
    "loads",
    "read_json",
    "to_jsonable",
    "dumps",
    "write_bytes_atomic",
    "write_json_atomic",
]
