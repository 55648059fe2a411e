"""The kos-detections/1 document (DESIGN section 6): :class:`Detection`, :class:`View` and their parsers.

One document describes one image: the camera, its pose in the world and the detections in it.
A multi-view input is a JSON list of such documents (:func:`parse_views`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from kosnet.errors import CameraError, KosnetError, SchemaError, field_error
from kosnet.geometry.camera import CameraIntrinsics
from kosnet.schema._util import fields_equal, frozen, matrix_json
from kosnet.schema.validation import (
    MAX_ABS_PX,
    _big_int,
    _Raw,
    _validate_rigid,
    as_array,
    as_number,
    as_str,
    join_field,
    prefixed,
    validate_covariance,
    validate_histogram,
)

__all__ = [
    "DETECTIONS_SCHEMA",
    "Detection",
    "View",
    "parse_camera",
    "parse_detections",
    "parse_views",
]

DETECTIONS_SCHEMA = "kos-detections/1"

MIN_RADIUS_PX = 1e-3
MIN_FOCAL_PX = 1.0
MAX_FOCAL_PX = 1e7
MIN_STD_PX = 1e-6

_REQUIRED = (
    "object",
    "score",
    "center_px",
    "center_cov_px2",
    "radius_px",
    "radius_std_px",
    "elevation_hist",
    "azimuth_hist",
    "inplane_x_hist",
)
_OPTIONAL = ("north_px", "north_cov_px2", "cam_from_object", "pose_covariance")
_NOTHING = _Raw("nothing")
_CAMERA_KEYS = {
    "fx": "a finite positive number",
    "fy": "a finite positive number",
    "cx": "a finite number",
    "cy": "a finite number",
    "width": "a positive integer",
    "height": "a positive integer",
}


def _pixels(value: Any, field: str) -> np.ndarray:
    p = as_array(value, field, (2,))
    if np.max(np.abs(p)) > MAX_ABS_PX:
        raise field_error(SchemaError, field, f"pixel coordinates within +-{MAX_ABS_PX:g}", p.tolist())
    return p


def _pixel_cov(value: Any, field: str) -> np.ndarray:
    return validate_covariance(value, field, 2, max_eigenvalue=MAX_ABS_PX**2)


@dataclass(frozen=True, eq=False, kw_only=True)
class Detection:
    """One detected object instance in one image, with its distributions (DESIGN section 6).

    All arrays are float64 and read-only. Pixels follow OpenCV (the centre of the top-left pixel is
    (0, 0)); poses are ``cam_from_object`` 4x4 in metres; the 6x6 ``pose_covariance`` is in GTSAM's
    tangent convention ([omega, v], right perturbation of ``cam_from_object``).

    Attributes:
        object: the object's name (``"mug"``).
        score: detection confidence in [0, 1].
        center_px: (2,) projected object centre, pixels.
        center_cov_px2: (2, 2) symmetric positive-definite covariance of ``center_px``, px^2.
        radius_px: bounding-circle radius, pixels, in [1e-3, 1e6].
        radius_std_px: its standard deviation, pixels, in [1e-6, 1e6].
        elevation_hist: (n_el,) elevation histogram, non-negative, any scale, n_el >= 4.
        azimuth_hist: (n_az,) azimuth histogram (circular).
        inplane_x_hist: (n_ip,) in-plane-x histogram (circular).
        north_px: (2,) projected north point, or None; given together with ``north_cov_px2``.
        north_cov_px2: (2, 2) its covariance, px^2, or None.
        cam_from_object: (4, 4) rigid MAP pose, or None.
        pose_covariance: (6, 6) covariance of ``cam_from_object``, or None; needs ``cam_from_object``.

    Raises:
        SchemaError: naming the first invalid field (``PoseError`` for a non-rigid ``cam_from_object``).

    Example:
        >>> from kosnet.schema.examples import example_detection
        >>> det = example_detection()
        >>> det.center_px.shape, det.azimuth_hist.shape
        ((2,), (72,))
    """

    object: str
    score: float
    center_px: np.ndarray
    center_cov_px2: np.ndarray
    radius_px: float
    radius_std_px: float
    elevation_hist: np.ndarray
    azimuth_hist: np.ndarray
    inplane_x_hist: np.ndarray
    north_px: np.ndarray | None = None
    north_cov_px2: np.ndarray | None = None
    cam_from_object: np.ndarray | None = None
    pose_covariance: np.ndarray | None = None

    def __post_init__(self) -> None:
        put = object.__setattr__
        put(self, "object", as_str(self.object, "object"))
        if "#" in self.object:
            # "#" numbers the instances of fused estimates (mug, mug#2, ...): a class named mug#2
            # would collide with the second mug.
            raise field_error(SchemaError, "object", "an object name without '#'", self.object)
        put(self, "score", as_number(self.score, "score", lo=0.0, hi=1.0))
        put(self, "center_px", frozen(_pixels(self.center_px, "center_px")))
        put(self, "center_cov_px2", frozen(_pixel_cov(self.center_cov_px2, "center_cov_px2")))
        put(
            self,
            "radius_px",
            as_number(
                self.radius_px,
                "radius_px",
                lo=MIN_RADIUS_PX,
                hi=MAX_ABS_PX,
                expected=f"a radius in pixels in [{MIN_RADIUS_PX:g}, {MAX_ABS_PX:g}]",
            ),
        )
        put(
            self,
            "radius_std_px",
            as_number(
                self.radius_std_px,
                "radius_std_px",
                lo=MIN_STD_PX,
                hi=MAX_ABS_PX,
                expected=f"a standard deviation in pixels in [{MIN_STD_PX:g}, {MAX_ABS_PX:g}]",
            ),
        )
        for name in ("elevation_hist", "azimuth_hist", "inplane_x_hist"):
            put(self, name, frozen(validate_histogram(getattr(self, name), name)))
        if (self.north_px is None) != (self.north_cov_px2 is None):
            missing = "north_cov_px2" if self.north_cov_px2 is None else "north_px"
            raise field_error(SchemaError, missing, "north_px and north_cov_px2 given together", _NOTHING)
        if self.north_px is not None:
            put(self, "north_px", frozen(_pixels(self.north_px, "north_px")))
            put(self, "north_cov_px2", frozen(_pixel_cov(self.north_cov_px2, "north_cov_px2")))
        if self.cam_from_object is not None:
            put(self, "cam_from_object", frozen(_validate_rigid(self.cam_from_object, "cam_from_object")))
            if not self.cam_from_object[2, 3] > 0.0:
                raise field_error(
                    SchemaError,
                    "cam_from_object",
                    "the object in front of the camera (t_z > 0 m)",
                    float(self.cam_from_object[2, 3]),
                )
        if self.pose_covariance is not None:
            if self.cam_from_object is None:
                raise field_error(
                    SchemaError, "cam_from_object", "a pose to go with pose_covariance", _NOTHING
                )
            put(
                self,
                "pose_covariance",
                frozen(validate_covariance(self.pose_covariance, "pose_covariance", 6)),
            )

    __eq__ = fields_equal

    @property
    def has_north(self) -> bool:
        """Whether the north point (and its covariance) is present."""
        return self.north_px is not None

    @property
    def has_pose_prior(self) -> bool:
        """Whether the Gaussian pose approximation (pose and covariance) is present."""
        return self.pose_covariance is not None

    def to_json(self) -> dict[str, Any]:
        """The detection as plain JSON (lists and floats); optional fields only when present."""
        doc: dict[str, Any] = {
            "object": self.object,
            "score": self.score,
            "center_px": matrix_json(self.center_px),
            "center_cov_px2": matrix_json(self.center_cov_px2),
        }
        if self.north_px is not None:
            doc["north_px"] = matrix_json(self.north_px)
            doc["north_cov_px2"] = matrix_json(self.north_cov_px2)
        doc["radius_px"] = self.radius_px
        doc["radius_std_px"] = self.radius_std_px
        doc["elevation_hist"] = matrix_json(self.elevation_hist)
        doc["azimuth_hist"] = matrix_json(self.azimuth_hist)
        doc["inplane_x_hist"] = matrix_json(self.inplane_x_hist)
        if self.cam_from_object is not None:
            doc["cam_from_object"] = matrix_json(self.cam_from_object)
        if self.pose_covariance is not None:
            doc["pose_covariance"] = matrix_json(self.pose_covariance)
        return doc

    @classmethod
    def from_json(cls, doc: Any, field: str = "detection") -> Detection:
        """Parse one detection object; errors name ``field`` + the key (``detections[0].score``).

        A ``null`` optional key is the same as an absent one; unknown keys are ignored.
        """
        if not isinstance(doc, dict):
            raise field_error(SchemaError, field, "a detection object", doc)
        kwargs: dict[str, Any] = {}
        for key in _REQUIRED:
            if doc.get(key) is None:
                raise field_error(
                    SchemaError, join_field(field, key), "a value (required)", doc.get(key, _NOTHING)
                )
            kwargs[key] = doc[key]
        for key in _OPTIONAL:
            if doc.get(key) is not None:
                kwargs[key] = doc[key]
        try:
            return cls(**kwargs)
        except KosnetError as err:
            raise prefixed(err, field) from None


def _identity() -> np.ndarray:
    return np.eye(4)


@dataclass(frozen=True, eq=False, kw_only=True)
class View:
    """One image: its camera, the camera's pose in the world and its detections (kos-detections/1).

    Attributes:
        camera: the intrinsics (OpenCV convention).
        world_from_camera: (4, 4) rigid pose of the camera in the world frame, metres; identity by
            default. Read-only float64, the values as given (validated to |R^T R - I| <= 1e-6).
        detections: the detections in this image (possibly none).

    Example:
        >>> from kosnet.schema.examples import example_view_doc
        >>> view = parse_detections(example_view_doc())
        >>> view.to_json() == example_view_doc()
        True
    """

    camera: CameraIntrinsics
    world_from_camera: np.ndarray = dataclasses.field(default_factory=_identity)
    detections: tuple[Detection, ...] = ()

    def __post_init__(self) -> None:
        if not isinstance(self.camera, CameraIntrinsics):
            raise field_error(SchemaError, "camera", "a CameraIntrinsics", self.camera)
        wfc = _identity() if self.world_from_camera is None else self.world_from_camera
        object.__setattr__(self, "world_from_camera", frozen(_validate_rigid(wfc, "world_from_camera")))
        if isinstance(self.detections, (str, bytes, dict)) or not isinstance(self.detections, Sequence):
            raise field_error(SchemaError, "detections", "a sequence of Detection", self.detections)
        dets = tuple(self.detections)
        for i, det in enumerate(dets):
            if not isinstance(det, Detection):
                raise field_error(SchemaError, f"detections[{i}]", "a Detection", det)
        object.__setattr__(self, "detections", dets)

    __eq__ = fields_equal

    def to_json(self) -> dict[str, Any]:
        """The kos-detections/1 document (``world_from_camera`` always written)."""
        return {
            "schema": DETECTIONS_SCHEMA,
            "camera": self.camera.to_json(),
            "world_from_camera": matrix_json(self.world_from_camera),
            "detections": [d.to_json() for d in self.detections],
        }

    @classmethod
    def from_json(cls, doc: Any, field: str = "") -> View:
        """Same as :func:`parse_detections`."""
        return parse_detections(doc, field=field)


def parse_camera(doc: Any, field: str = "camera") -> CameraIntrinsics:
    """Parse a camera object ``{"fx", "fy", "cx", "cy", "width", "height"}`` strictly.

    Unlike a plain ``CameraIntrinsics(...)``, strings and booleans are rejected as numbers.

    Args:
        doc: the parsed JSON object.
        field: the path of the object in its document (``""`` for a CAM.json file).

    Raises:
        CameraError: naming the field (``camera.fx: expected a finite positive number, found -1.0``).
    """
    if not isinstance(doc, dict):
        raise field_error(CameraError, field or "camera", "an object with fx, fy, cx, cy, width, height", doc)
    for key, expected in _CAMERA_KEYS.items():
        if key not in doc:
            raise field_error(CameraError, join_field(field, key), f"{expected} (required)", _NOTHING)
        value = doc[key]
        if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
            raise field_error(CameraError, join_field(field, key), expected, value)
        if isinstance(value, int) and abs(value) > 2**53:
            raise field_error(CameraError, join_field(field, key), expected, _big_int(value))
    try:
        camera = CameraIntrinsics.from_json(doc, "camera")
    except CameraError as err:
        raise prefixed(err, field, strip="camera") from None
    # Sanity bounds beyond CameraIntrinsics' own checks, so that no projection downstream overflows.
    for key in ("fx", "fy"):
        if not MIN_FOCAL_PX <= getattr(camera, key) <= MAX_FOCAL_PX:
            raise field_error(
                CameraError,
                join_field(field, key),
                f"a focal length in [{MIN_FOCAL_PX:g}, {MAX_FOCAL_PX:g}] px",
                doc[key],
            )
    for key in ("cx", "cy"):
        if abs(getattr(camera, key)) > MAX_ABS_PX:
            raise field_error(
                CameraError, join_field(field, key), f"a principal point within +-{MAX_ABS_PX:g} px", doc[key]
            )
    return camera


def parse_detections(doc: Any, *, field: str = "") -> View:
    """Parse and validate one kos-detections/1 document.

    Args:
        doc: the parsed JSON object (``json.load`` output).
        field: a path prefix for messages (``"views[2]"`` inside a list).

    Returns:
        The :class:`View`.

    Raises:
        SchemaError: wrong schema string, wrong types, missing keys, NaN/inf, bad histograms or
            covariances; ``CameraError`` for the camera; ``PoseError`` for a non-rigid pose. The
            message starts with the field's path: ``detections[2].center_cov_px2: expected ...``.
    """
    where = field or "document"
    if not isinstance(doc, dict):
        raise field_error(SchemaError, where, f"a {DETECTIONS_SCHEMA} document (a JSON object)", doc)
    schema = doc.get("schema", _NOTHING)
    if schema != DETECTIONS_SCHEMA or not isinstance(schema, str):
        raise field_error(SchemaError, join_field(field, "schema"), repr(DETECTIONS_SCHEMA), schema)
    if doc.get("camera") is None:
        raise field_error(
            CameraError,
            join_field(field, "camera"),
            "a camera object (required)",
            doc.get("camera", _NOTHING),
        )
    camera = parse_camera(doc["camera"], join_field(field, "camera"))
    raw_dets = doc.get("detections", _NOTHING)
    if not isinstance(raw_dets, list):
        raise field_error(SchemaError, join_field(field, "detections"), "a list of detections", raw_dets)
    dets = [Detection.from_json(d, join_field(field, f"detections[{i}]")) for i, d in enumerate(raw_dets)]
    try:
        return View(camera=camera, world_from_camera=doc.get("world_from_camera"), detections=dets)
    except KosnetError as err:
        raise prefixed(err, field) from None


def parse_views(doc_or_list: Any, *, field: str = "views") -> list[View]:
    """Parse a multi-view input: a JSON list of kos-detections/1 documents, or one document.

    Elements that are already :class:`View` objects are passed through. Errors name the element:
    ``views[1].detections[0].score: ...``. An empty list gives an empty list.

    Args:
        doc_or_list: a list of documents (or Views), or a single document.
        field: the name of the list in messages.
    """
    if isinstance(doc_or_list, View):
        return [doc_or_list]
    if isinstance(doc_or_list, dict):
        return [parse_detections(doc_or_list)]
    if not isinstance(doc_or_list, (list, tuple)):
        raise field_error(
            SchemaError, field, f"a list of {DETECTIONS_SCHEMA} documents (or one document)", doc_or_list
        )
    return [
        item if isinstance(item, View) else parse_detections(item, field=f"{field}[{i}]")
        for i, item in enumerate(doc_or_list)
    ]
