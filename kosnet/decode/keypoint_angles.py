"""Angle evidence from keypoints: the north point's arm length and KP7's box-crossing points.

A detection's centre, radius and north direction fix the object's position and its in-plane-z
angle; what remains is the viewpoint (azimuth, elevation). Each detected keypoint with a known
object-frame position (``ObjectModel.keypoints(7)``) then gives a likelihood over that viewpoint:
project the point for every (azimuth, elevation) and compare with where it was seen,

    log L_j(a, e) = log(eps + exp(-m_j^2 / 2)),   m_j^2 = d_j^T C_j^-1 d_j,

with d_j the pixel residual and C_j the keypoint's covariance (its blob spread, floored at
``std_floor_px``); eps (3-sigma) keeps one misplaced keypoint from vetoing the truth.

Two uses (:mod:`kosnet.decode.kos`):

- :func:`map_viewpoint` maximises log h_az(a) + log h_el(e) + log L_north(e) over the grid of bin
  centres, then on a 0.5-degree grid around the winner: the MAP viewpoint uses the north point's arm,
  which the elevation histogram alone ignores.
- :func:`refine_azimuth` (KP7) folds the five extra crossing points (the mug's +y point is its handle
  tip) into the azimuth histogram: h'(a) = h(a) sum_e w(e) L_extra(a, e) / sum_e w(e), with
  w(e) = h_el(e) L_north(e). The north point itself is not folded in: the pose covariance and the
  fusion factors use it directly, and counting it twice would make them overconfident.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from kosnet.geometry import CameraIntrinsics
from kosnet.geometry.bins import LogDensity, circular_bins, elevation_bins
from kosnet.geometry.kos import inplane_z_from_north, poses_from_kos_z
from kosnet.objects import ObjectModel

__all__ = ["KeypointSighting", "keypoint_log_likelihood", "map_viewpoint", "refine_azimuth"]

OUTLIER_EPS = math.exp(-0.5 * 3.0**2)
"""Floor of a keypoint's likelihood relative to its peak (a 3-sigma miss)."""

ELEVATION_PRUNE = 1e-5
"""Elevation bins below this fraction of the histogram's peak are left out of :func:`refine_azimuth`'s
marginal (a bounded error; see there)."""

FINE_STEP_RAD = math.radians(0.5)
FINE_HALF_WIDTH_RAD = math.radians(5.0)


@dataclass(frozen=True)
class KeypointSighting:
    """A keypoint seen in the image.

    Attributes:
        index: its row in ``ObjectModel.keypoints(7)`` (0 centre, 1 north (+z), 2 +x, 3 -x, 4 +y, 5 -y, 6 -z).
        px: (2,) pixel position.
        cov_px2: (2, 2) covariance, px^2.
    """

    index: int
    px: np.ndarray
    cov_px2: np.ndarray


def keypoint_log_likelihood(
    R: np.ndarray,
    t: np.ndarray,
    obj: ObjectModel,
    sightings: Sequence[KeypointSighting],
    camera: CameraIntrinsics,
    std_floor_px: float = 2.0,
) -> np.ndarray:
    """Sum over ``sightings`` of the robust log-likelihood of each pose (R[i], t): (N,).

    Points that project behind the camera count as a miss (log eps).
    """
    points = obj.keypoints(7)
    total = np.zeros(R.shape[0])
    for s in sightings:
        p = R @ points[s.index] + t  # (N, 3)
        in_front = p[:, 2] > 1e-9
        uv = camera.project(np.where(in_front[:, None], p, [0.0, 0.0, 1.0]))
        w, V = np.linalg.eigh(0.5 * (s.cov_px2 + s.cov_px2.T))
        info = (V / np.maximum(w, std_floor_px**2)) @ V.T
        d = uv - s.px
        m2 = np.einsum("ni,ij,nj->n", d, info, d)
        lik = np.where(in_front, np.exp(-0.5 * m2), 0.0)
        total += np.log(OUTLIER_EPS + lik)
    return total


def _north(det, camera: CameraIntrinsics) -> tuple[float, KeypointSighting]:
    inplane_z = inplane_z_from_north(det.center_px, det.north_px, camera)
    return inplane_z, KeypointSighting(1, np.asarray(det.north_px, np.float64), np.asarray(det.north_cov_px2))


def map_viewpoint(
    det,
    camera: CameraIntrinsics,
    obj: ObjectModel,
    std_floor_px: float = 2.0,
    *,
    log_az: LogDensity | None = None,
    log_el: LogDensity | None = None,
) -> tuple[float, float]:
    """(azimuth, elevation) maximising the histograms' log-densities plus the north point's likelihood.

    Args:
        det: a detection with a north point (``north_px``, ``north_cov_px2``) and its histograms.
        std_floor_px: floor of the north point's standard deviation.
        log_az, log_el: the histograms' :class:`LogDensity`, when the caller has them already.
    """
    inplane_z, north = _north(det, camera)
    az_bins = circular_bins(det.azimuth_hist.size)
    el_bins = elevation_bins(det.elevation_hist.size)
    log_az = log_az if log_az is not None else LogDensity(det.azimuth_hist, az_bins)
    log_el = log_el if log_el is not None else LogDensity(det.elevation_hist, el_bins)

    def score(az: np.ndarray, el: np.ndarray) -> np.ndarray:
        R, t = poses_from_kos_z(det.center_px, det.radius_px, inplane_z, az, el, camera, obj)
        return (
            log_az.value(az)
            + log_el.value(el)
            + keypoint_log_likelihood(R, t, obj, [north], camera, std_floor_px)
        )

    az, el = np.meshgrid(az_bins.centers, el_bins.centers, indexing="ij")
    s = score(az.ravel(), el.ravel())
    a0, e0 = az.ravel()[int(np.argmax(s))], el.ravel()[int(np.argmax(s))]
    offsets = np.arange(-FINE_HALF_WIDTH_RAD, FINE_HALF_WIDTH_RAD + 1e-12, FINE_STEP_RAD)
    az, el = np.meshgrid(a0 + offsets, np.clip(e0 + offsets, -math.pi / 2, math.pi / 2), indexing="ij")
    s = score(az.ravel(), el.ravel())
    best = int(np.argmax(s))
    return float(az.ravel()[best] % (2 * math.pi)), float(el.ravel()[best])


def refine_azimuth(
    det,
    camera: CameraIntrinsics,
    obj: ObjectModel,
    extra: Sequence[KeypointSighting],
    std_floor_px: float = 2.0,
    temperature: float = 1.0,
) -> np.ndarray:
    """The azimuth histogram times the extra keypoints' likelihood, marginalised over elevation.

    Args:
        det: a detection with a north point and histograms (the network's).
        extra: sightings of keypoints 2..6 (see :class:`KeypointSighting`).
        temperature: the likelihood is raised to this power (in (0, 1]: 1 trusts the keypoints'
            spreads as they are; below 1 tempers a likelihood that is sharper than the keypoints'
            errors, which are not independent of the histogram's).

    Returns:
        The refined histogram, scaled to the input histogram's maximum (the network's scale).
    """
    h_az = np.asarray(det.azimuth_hist, dtype=np.float64)
    if not extra:
        return h_az.copy()
    inplane_z, north = _north(det, camera)
    az_bins = circular_bins(h_az.size)
    el_bins = elevation_bins(det.elevation_hist.size)
    h_el = np.clip(np.asarray(det.elevation_hist, dtype=np.float64), 1e-12, None)
    # Elevations whose histogram value is below ELEVATION_PRUNE of its peak are left out of both sums.
    # The north point lies on the axis, so its likelihood depends on the elevation only, and being
    # robust it is within OUTLIER_EPS of its peak everywhere: the left-out weight is below
    # 36 * ELEVATION_PRUNE / OUTLIER_EPS (0.03) of the kept weight, and the marginal changes by less
    # than that, relative. It saves most of the poses (a peaked histogram keeps a few bins).
    keep = h_el >= ELEVATION_PRUNE * h_el.max()
    az, el = np.meshgrid(az_bins.centers, el_bins.centers[keep], indexing="ij")  # (n_az, n_kept)
    R, t = poses_from_kos_z(det.center_px, det.radius_px, inplane_z, az.ravel(), el.ravel(), camera, obj)
    log_north = keypoint_log_likelihood(R, t, obj, [north], camera, std_floor_px).reshape(az.shape)
    log_extra = keypoint_log_likelihood(R, t, obj, extra, camera, std_floor_px).reshape(az.shape)
    log_w = np.log(h_el[keep])[None, :] + log_north
    log_w -= log_w.max()
    log_extra -= log_extra.max()
    w = np.exp(log_w)
    lik = (w * np.exp(log_extra)).sum(axis=1) / w.sum(axis=1)  # (n_az,)
    refined = h_az * lik**temperature
    return refined * (h_az.max() / refined.max())
