"""Edge refinement of the distance: fit the rendered silhouette's size to the image's edges.

The network reads an object's distance from its bounding-circle radius, and a radius 2% off puts the
object 2% too near or too far: at 0.7 m that is 14 mm, the largest term of the shipped networks'
error (docs/results.md). Here the object is rendered at the decoded pose (the mesh is known), and its
silhouette's outline is scaled about the detected centre by factors s near 1. A scale s is the same
object at distance d / s on the same viewing ray (exact for the outline of a sphere, and to first
order in s - 1 for any shape). Each scale is scored by the mean image gradient across the scaled
outline (the absolute derivative of the blurred colour image along the outline's normal, summed over
the channels): an outline that lies on the object's edges scores highest. The chosen scale maximises

    score(s) - prior_weight * max(score) * ((s - 1) / prior_sigma)^2 / 2,

a penalty that keeps the network's own distance unless the edges say otherwise (the weight is fitted
on validation data, ``examples/fit_decode.py``). The pose's translation becomes t / s; its rotation,
centre and histograms are unchanged, the radius is recomputed from the new distance, and the pose
covariance is the network's (not narrowed: the edge score has no calibrated spread).

It needs the renderer (moderngl on EGL) and the object's mesh; an outline that leaves the image for
more than ``1 - min_inside`` of its length keeps the network's distance.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import cv2
import numpy as np
from scipy.ndimage import map_coordinates

from kosnet.errors import KosnetError, field_error
from kosnet.geometry.camera import CameraIntrinsics
from kosnet.geometry.kos import kos_from_pose
from kosnet.objects import ObjectModel
from kosnet.schema import Detection

__all__ = [
    "EdgeRefineConfig",
    "EdgeRefinement",
    "silhouette_outline",
    "edge_scores",
    "image_gradients",
    "refine_distance",
    "choose_scale",
    "rescaled",
]


MAX_PRIOR_WEIGHT = 1e6
MIN_PRIOR_SIGMA = 1e-6


@dataclass(frozen=True)
class EdgeRefineConfig:
    """The edge refinement of each detection's distance (off by default).

    Attributes:
        enabled: refine at all.
        prior_weight: how strongly the network's distance is kept (0: the edges alone decide), in
            [0, 1e6].
        prior_sigma: the relative change of scale the prior is measured in, in [1e-6, 1].
        max_change: scales are searched in [1 - max_change, 1 + max_change].
        steps: the number of scales searched (odd, so that 1 is one of them).
        supersample: the silhouette is rendered at this many times the image's resolution, for a
            sub-pixel outline.
        blur_sigma_px: Gaussian blur of the image before its gradient, pixels.
        min_inside: the share of the outline that must lie inside the image.
    """

    enabled: bool = False
    prior_weight: float = 0.05
    prior_sigma: float = 0.03
    max_change: float = 0.1
    steps: int = 81
    supersample: int = 4
    blur_sigma_px: float = 0.7
    min_inside: float = 0.7

    def __post_init__(self) -> None:
        if not isinstance(self.enabled, bool):
            raise field_error(KosnetError, "edge_refine.enabled", "true or false", self.enabled)
        # The prior's penalty is prior_weight * ((s - 1) / prior_sigma)^2 times an image-gradient score:
        # these bounds keep it finite (a weight of 1e6 already keeps the network's distance outright).
        limits = {
            "prior_weight": (0.0, MAX_PRIOR_WEIGHT, True),
            "prior_sigma": (MIN_PRIOR_SIGMA, 1.0, True),
            "max_change": (0.0, 0.5, False),
            "blur_sigma_px": (0.0, 10.0, True),
            "min_inside": (0.0, 1.0, True),
        }
        for name, (lo, hi, closed) in limits.items():
            v = getattr(self, name)
            ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            if not ok or not (v >= lo if closed else v > lo) or v > hi:
                bound = f">= {lo:g}" if closed else f"> {lo:g}"
                expected = f"a finite number {bound} and <= {hi:g}"
                raise field_error(KosnetError, f"edge_refine.{name}", expected, v)
            object.__setattr__(self, name, float(v))
        for name, lo in (("steps", 3), ("supersample", 1)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < lo or v > 1001:
                raise field_error(KosnetError, f"edge_refine.{name}", f"an integer in [{lo}, 1001]", v)
        if self.steps % 2 == 0:
            expected = "an odd number (so that 1 is searched)"
            raise field_error(KosnetError, "edge_refine.steps", expected, self.steps)

    @property
    def scales(self) -> np.ndarray:
        return np.linspace(1.0 - self.max_change, 1.0 + self.max_change, self.steps)


@dataclass(frozen=True)
class EdgeRefinement:
    """One detection's refinement: the detection with its new distance, the scale chosen (1: kept) and
    the score of each searched scale (None when the outline could not be scored)."""

    detection: Detection
    scale: float
    scales: np.ndarray
    scores: np.ndarray | None


def silhouette_outline(
    render_depth: Callable[[ObjectModel, np.ndarray, CameraIntrinsics], np.ndarray],
    obj: ObjectModel,
    cam_from_obj: np.ndarray,
    camera: CameraIntrinsics,
    supersample: int = 4,
) -> tuple[np.ndarray, np.ndarray] | None:
    """The outline of the object's silhouette at a pose: (N, 2) points in ``camera``'s pixels and their
    (N, 2) unit normals, or None when the silhouette is (nearly) empty.

    ``render_depth(obj, cam_from_obj, camera)`` returns the (H, W) depth image of the object alone
    (0 off the object); it is called with ``camera.scaled(supersample)``.
    """
    big = camera.scaled(supersample)
    mask = (np.asarray(render_depth(obj, cam_from_obj, big)) > 0).astype(np.uint8)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return None
    outline = max(contours, key=len)[:, 0, :].astype(np.float64)
    if len(outline) < 20:
        return None
    tangent = np.roll(outline, -3, axis=0) - np.roll(outline, 3, axis=0)
    normal = np.stack([tangent[:, 1], -tangent[:, 0]], axis=1)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True) + 1e-12
    # Outward: the side where the mask is empty two supersampled pixels away.
    probe = np.rint(outline + 2.0 * normal).astype(int)
    h, w = mask.shape
    ok = (probe[:, 0] >= 0) & (probe[:, 0] < w) & (probe[:, 1] >= 0) & (probe[:, 1] < h)
    if ok.any() and mask[probe[ok, 1], probe[ok, 0]].mean() > 0.5:
        normal = -normal
    # The contour runs through the silhouette's boundary pixels, half a pixel inside its edge; pixel
    # centres are at integers in both images, u = (U + 1/2) / s - 1/2.
    edge = outline + 0.5 * normal
    return (edge + 0.5) / supersample - 0.5, normal


def image_gradients(image: np.ndarray, blur_sigma_px: float = 0.7) -> tuple[np.ndarray, np.ndarray]:
    """(gx, gy): the x and y derivatives (Sobel, per pixel) of the image blurred by ``blur_sigma_px``
    (0: not blurred), each (C, H, W) with C its channels. One image's detections share them."""
    img = np.asarray(image, dtype=np.float64)
    if img.ndim == 2:
        img = img[..., None]
    if blur_sigma_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur_sigma_px).reshape(img.shape)
    gx = cv2.Sobel(img, cv2.CV_64F, 1, 0, ksize=3).reshape(img.shape) / 8.0
    gy = cv2.Sobel(img, cv2.CV_64F, 0, 1, ksize=3).reshape(img.shape) / 8.0
    return np.moveaxis(gx, -1, 0), np.moveaxis(gy, -1, 0)


def edge_scores(
    image: np.ndarray,
    center_px: np.ndarray,
    points: np.ndarray,
    normals: np.ndarray,
    scales: np.ndarray,
    blur_sigma_px: float = 0.7,
    *,
    gradients: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """The mean absolute colour gradient along ``normals`` at ``center + s (points - center)``, per scale.

    Args:
        image: (H, W, 3) uint8 (or (H, W)) image.
        center_px: (2,) the centre the outline is scaled about.
        points, normals: (N, 2) outline and unit normals (:func:`silhouette_outline`).
        scales: (S,) scale factors.
        blur_sigma_px: Gaussian blur before the gradient (0: none).
        gradients: :func:`image_gradients` of ``image`` when already computed (then ``image`` and
            ``blur_sigma_px`` are not used).
    """
    gx, gy = gradients if gradients is not None else image_gradients(image, blur_sigma_px)
    c = np.asarray(center_px, dtype=np.float64).reshape(1, 1, 2)
    s = np.asarray(scales, dtype=np.float64).reshape(-1, 1, 1)
    q = (c + s * (np.asarray(points, dtype=np.float64)[None] - c)).reshape(-1, 2)  # (S N, 2)
    rows_cols = np.stack([q[:, 1], q[:, 0]])
    across = sum(
        np.abs(
            map_coordinates(gx[ch], rows_cols, order=1, mode="nearest") * np.tile(normals[:, 0], len(s))
            + map_coordinates(gy[ch], rows_cols, order=1, mode="nearest") * np.tile(normals[:, 1], len(s))
        )
        for ch in range(gx.shape[0])
    )
    return across.reshape(len(s), -1).mean(axis=1)


def refine_distance(
    image: np.ndarray,
    camera: CameraIntrinsics,
    det: Detection,
    obj: ObjectModel,
    config: EdgeRefineConfig,
    render_depth: Callable[[ObjectModel, np.ndarray, CameraIntrinsics], np.ndarray],
    gradients: tuple[np.ndarray, np.ndarray] | None = None,
) -> EdgeRefinement:
    """Refine one detection's distance along its ray (module docstring).

    ``gradients`` (:func:`image_gradients` of ``image`` with ``config.blur_sigma_px``) saves
    recomputing them for each detection of one image.

    Raises:
        KosnetError: a detection without a pose (``cam_from_object``).
    """
    scales = config.scales
    if det.cam_from_object is None:
        raise KosnetError(
            "cam_from_object: expected the detection's pose to refine, found none", field="cam_from_object"
        )
    T = np.asarray(det.cam_from_object, dtype=np.float64)
    outline = silhouette_outline(render_depth, obj, T, camera, config.supersample)
    if outline is None:
        return EdgeRefinement(det, 1.0, scales, None)
    points, normals = outline
    inside = (
        (points[:, 0] > 1)
        & (points[:, 0] < camera.width - 2)
        & (points[:, 1] > 1)
        & (points[:, 1] < camera.height - 2)
    )
    if inside.mean() < config.min_inside:
        return EdgeRefinement(det, 1.0, scales, None)
    scores = edge_scores(
        image,
        det.center_px,
        points[inside],
        normals[inside],
        scales,
        config.blur_sigma_px,
        gradients=gradients,
    )
    s = choose_scale(scores, scales, config.prior_weight, config.prior_sigma)
    refined = rescaled(det, obj, camera, s)
    if refined is det:
        s = 1.0
    return EdgeRefinement(refined, s, scales, scores)


def choose_scale(scores: np.ndarray, scales: np.ndarray, prior_weight: float, prior_sigma: float) -> float:
    """The scale that maximises the score less the prior's penalty (module docstring)."""
    scores = np.asarray(scores, dtype=np.float64)
    penalty = prior_weight * scores.max() * ((np.asarray(scales) - 1.0) / prior_sigma) ** 2 / 2.0
    return float(scales[int(np.argmax(scores - penalty))])


def rescaled(det: Detection, obj: ObjectModel, camera: CameraIntrinsics, scale: float) -> Detection:
    """``det`` with its translation divided by ``scale`` (the same ray) and its radius recomputed; ``det``
    itself for a scale of 1, or where the new distance would put the camera inside the object."""
    if scale == 1.0 or det.cam_from_object is None:
        return det
    T2 = np.asarray(det.cam_from_object, dtype=np.float64).copy()
    T2[:3, 3] /= scale
    try:
        radius = float(kos_from_pose(T2, camera, obj).radius_px)
    except KosnetError:
        return det
    radius_std = det.radius_std_px * radius / det.radius_px
    return replace(det, cam_from_object=T2, radius_px=radius, radius_std_px=radius_std)
