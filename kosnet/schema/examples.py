"""Small valid documents, for docs, tests and examples (the values are plausible, not a real image)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from kosnet.schema.detections import DETECTIONS_SCHEMA, Detection

__all__ = ["example_detection_doc", "example_detection", "example_view_doc", "example_fused_doc"]


def _bump(count: int, lo: float, hi: float, mean: float, std: float, circular: bool) -> list[float]:
    centers = lo + (np.arange(count) + 0.5) * (hi - lo) / count
    d = centers - mean
    if circular:
        d = (d + math.pi) % (2.0 * math.pi) - math.pi
    # Round to 6 digits so that the example reads well in docs; still a valid histogram.
    return [round(float(v), 6) for v in np.exp(-0.5 * (d / std) ** 2)]


def example_detection_doc(
    *,
    object_name: str = "mug",
    north: bool = True,
    pose_prior: bool = True,
    azimuth_rad: float = 1.0,
) -> dict[str, Any]:
    """One valid detection object (a mug about 0.6 m in front of a 640x480 camera)."""
    std = math.radians(6.0)
    doc: dict[str, Any] = {
        "object": object_name,
        "score": 0.93,
        "center_px": [321.4, 250.2],
        "center_cov_px2": [[2.1, 0.1], [0.1, 1.9]],
    }
    if north:
        doc["north_px"] = [318.0, 210.7]
        doc["north_cov_px2"] = [[4.0, 0.0], [0.0, 4.0]]
    doc["radius_px"] = 41.2
    doc["radius_std_px"] = 1.3
    doc["elevation_hist"] = _bump(36, -math.pi / 2, math.pi / 2, 0.4, std, False)
    doc["azimuth_hist"] = _bump(72, 0.0, 2.0 * math.pi, azimuth_rad, std, True)
    doc["inplane_x_hist"] = _bump(72, 0.0, 2.0 * math.pi, 2.0, std, True)
    if pose_prior:
        c, s = math.cos(0.3), math.sin(0.3)
        doc["cam_from_object"] = [[c, -s, 0.0, 0.003], [s, c, 0.0, 0.017], [0.0, 0.0, 1.0, 0.6], [0, 0, 0, 1]]
        doc["pose_covariance"] = np.diag([0.01, 0.01, 0.02, 1e-5, 1e-5, 4e-4]).tolist()
    return doc


def example_detection(**kwargs: Any) -> Detection:
    """:func:`example_detection_doc` parsed into a :class:`Detection`."""
    return Detection.from_json(example_detection_doc(**kwargs))


def example_view_doc(n_detections: int = 1, **kwargs: Any) -> dict[str, Any]:
    """A valid kos-detections/1 document with ``n_detections`` detections."""
    return {
        "schema": DETECTIONS_SCHEMA,
        "camera": {"fx": 600.0, "fy": 600.0, "cx": 319.5, "cy": 239.5, "width": 640, "height": 480},
        "world_from_camera": np.eye(4).tolist(),
        "detections": [example_detection_doc(**kwargs) for _ in range(n_detections)],
    }


def example_fused_doc(
    *, object_name: str = "mug", n_views: int = 2, t: float | None = None
) -> dict[str, Any]:
    """A valid kos-fused/1 document."""
    yaw = np.exp(-0.5 * ((np.arange(72) - 0.0 + 36) % 72 - 36) ** 2 / 4.0)
    yaw = yaw / yaw.sum()
    doc: dict[str, Any] = {
        "schema": "kos-fused/1",
        "object": object_name,
        "world_from_object": [
            [1.0, 0.0, 0.0, 0.1],
            [0.0, 1.0, 0.0, -0.05],
            [0.0, 0.0, 1.0, 0.7],
            [0, 0, 0, 1],
        ],
        "covariance": np.diag([1e-3, 1e-3, 4e-3, 1e-5, 1e-5, 1e-4]).tolist(),
        "yaw_posterior": yaw.tolist(),
        "views": [{"nll": 3.5 + i, "inlier": True} for i in range(n_views)],
        "iterations": 7,
        "time_s": 0.012,
    }
    if t is not None:
        doc["t"] = t
    return doc
