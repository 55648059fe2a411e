"""KOSNet belief maps -> detections with distributions -> MAP poses and Gaussian pose approximations.

Everything here is numpy: the maps of one image, as (C, h, w) arrays per head, in the network-input
image (output stride 8). :func:`decode_kosnet` returns :class:`kosnet.schema.Detection` objects in the
network-input camera; :func:`to_original_camera` maps them back to the camera of the original image.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np

from kosnet.decode.keypoint_angles import KeypointSighting, map_viewpoint, refine_azimuth
from kosnet.decode.peaks import (
    cell_to_pixel,
    find_peaks,
    ideal_blob_covariance,
    polar_profile,
    sample_bilinear,
)
from kosnet.decode.zoom import crop_to_original
from kosnet.errors import KosnetError, field_error
from kosnet.geometry import CameraIntrinsics, KOSParams, kos_jacobian, pose_from_kos
from kosnet.geometry.bins import LogDensity, circular_bins, elevation_bins
from kosnet.geometry.kos import inplane_z_from_north
from kosnet.geometry.se3 import validate_pose
from kosnet.objects import ObjectModel
from kosnet.schema import Detection

__all__ = [
    "DecodeConfig",
    "decode_kosnet",
    "gaussian_pose",
    "map_pose",
    "histogram_mean_std",
    "to_original_camera",
]

UNIFORM_STD_CIRCULAR = 2.0 * math.pi / math.sqrt(12.0)
UNIFORM_STD_ELEVATION = math.pi / math.sqrt(12.0)


@dataclass(frozen=True)
class DecodeConfig:
    """Decoder settings (cells are output cells of the network, stride 8).

    Attributes:
        stride: output stride of the network, pixels per cell.
        center_threshold: minimum centre belief for a detection.
        north_threshold: minimum north belief for a north point.
        max_detections: per object and image.
        nms_cells: suppression radius of centre peaks (1: objects two cells apart are both found; 2
            lost 6 of 325 validation instances of the shipped KP7 network, side by side, and found no
            false detection fewer).
        keypoint_sigma_cells: the fixed sigma of the keypoint target blobs (subtracted from measured spreads).
        ring_sigma_cells: the radial sigma of the bounding-circle target ring.
        min_center_std_px: floor of the centre's standard deviation, pixels.
        min_radius_std_px: floor of the radius's standard deviation, pixels.
        min_angle_std_rad: floor of an angle's standard deviation (half a bin: the targets' floor).
        hist_floor: added to every histogram value, so that a histogram is never all zero.
        radius_scale: every decoded bounding-circle radius is multiplied by this (> 0): a per-network
            calibration of the circle head, fitted on validation data as the median ratio of true to
            decoded radius (:meth:`kosnet.decode.evaluation.EvalResult.radius_scale_fit`). The depth
            is inversely proportional to the radius, so a radius read 1% long puts the object 1% too
            near.
        use_north_arm: the MAP viewpoint also weighs the north point's arm length (docs/decoding.md).
        use_crossings: KP7's box crossings refine the azimuth histogram (docs/decoding.md). Off by
            default (a network's crossing points may be unreliable; at 2,200 steps the shipped KP7
            network's made its histograms overconfident); the shipped ``kosnet-kp7-small`` sidecar
            turns them on with the temperature fitted on validation data.
        crossing_temperature: the crossings' likelihood is raised to this power, in (0, 1]
            (:func:`~kosnet.decode.keypoint_angles.refine_azimuth`); fitted for the lowest azimuth NLL
            (``examples/fit_decode.py``).
    """

    stride: int = 8
    center_threshold: float = 0.15
    north_threshold: float = 0.1
    max_detections: int = 8
    nms_cells: int = 1
    keypoint_sigma_cells: float = 1.0
    ring_sigma_cells: float = 0.75
    min_center_std_px: float = 0.75
    min_radius_std_px: float = 0.5
    min_angle_std_rad: float = math.radians(2.5)
    hist_floor: float = 1e-6
    radius_scale: float = 1.0
    use_north_arm: bool = True
    use_crossings: bool = False
    crossing_temperature: float = 1.0

    def __post_init__(self) -> None:
        k = self.radius_scale
        if not isinstance(k, (int, float)) or not math.isfinite(k) or k <= 0:
            raise field_error(KosnetError, "decode.radius_scale", "a finite number > 0", k)
        t = self.crossing_temperature
        if isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t) or not 0 < t <= 1:
            raise field_error(KosnetError, "decode.crossing_temperature", "a number in (0, 1]", t)


def histogram_mean_std(hist: np.ndarray, circular: bool, lo: float, hi: float) -> tuple[float, float]:
    """Mean and standard deviation (radians) of a histogram over [lo, hi) (circular: about its peak).

    The histogram is read as a piecewise-constant density (each bin's mass spread evenly over the bin),
    so the variance is that of the bin centres plus width^2 / 12. This is a deliberate floor: a
    network's one-bin spike is not a zero spread but "somewhere in this 5-degree bin" (std 1.44 deg).
    For a Gaussian sampled at the bin centres (the training targets, DESIGN section 5) it reads the
    spread slightly wide: 2.7-3.0 deg for a 2.5-degree target, 5.2 for 5, 10.1 for 10.
    """
    h = np.clip(np.asarray(hist, dtype=np.float64), 0.0, None)
    n = h.size
    width = (hi - lo) / n
    centers = lo + (np.arange(n) + 0.5) * width
    p = h / h.sum()
    if circular:
        k = int(np.argmax(h))
        d = (centers - centers[k] + math.pi) % (2.0 * math.pi) - math.pi
        mean_d = float(p @ d)
        var = float(p @ (d - mean_d) ** 2) + width**2 / 12.0
        return (centers[k] + mean_d) % (2.0 * math.pi), math.sqrt(var)
    mean = float(p @ centers)
    var = float(p @ (centers - mean) ** 2) + width**2 / 12.0
    return mean, math.sqrt(var)


def _spread_cov(moments: np.ndarray, sigma_cells: float, stride: int, min_std_px: float) -> np.ndarray:
    """Blob second moments minus the target's own width, in px^2, eigenvalues floored."""
    excess = (np.asarray(moments) - ideal_blob_covariance(float(sigma_cells))) * stride**2
    w, V = np.linalg.eigh(0.5 * (excess + excess.T))
    w = np.maximum(w, min_std_px**2)
    return (V * w) @ V.T


def _radius(circle: np.ndarray, x: float, y: float, cfg: DecodeConfig) -> tuple[float, float] | None:
    h, w = circle.shape
    radii = np.arange(0.5, max(h, w), 0.25)
    prof = polar_profile(circle, x, y, radii)
    k = int(np.argmax(prof))
    if prof[k] <= 0.05:
        return None
    if 0 < k < len(prof) - 1:
        a, b, c = prof[k - 1], prof[k], prof[k + 1]
        den = a - 2 * b + c
        shift = 0.5 * (a - c) / den if den < 0 else 0.0
    else:
        shift = 0.0
    r_cells = float(radii[k] + 0.25 * np.clip(shift, -1.0, 1.0))
    # Spread: the second moment of the profile's upper half, less the ring's own width.
    sel = prof >= 0.5 * prof[k]
    near = sel & (np.abs(radii - r_cells) < 4 * cfg.ring_sigma_cells + 1.0)
    wts = prof[near]
    var = float(wts @ (radii[near] - r_cells) ** 2 / wts.sum()) if wts.sum() > 0 else 0.0
    ideal = _ideal_ring_var(cfg.ring_sigma_cells)
    std_px = math.sqrt(max(var - ideal, 0.0)) * cfg.stride
    r_cells = _fit_ring(circle, x, y, r_cells, cfg.ring_sigma_cells)
    k = cfg.radius_scale
    return k * r_cells * cfg.stride, k * max(std_px, cfg.min_radius_std_px)


RING_WIDTHS = (1.0, 1.25, 1.5, 2.0, 2.5, 3.0)
"""Ring widths tried by :func:`_fit_ring`, in units of the target's ``ring_sigma_cells``."""


def _fit_ring(circle: np.ndarray, x: float, y: float, r0: float, sigma: float) -> float:
    """The ring radius (cells) whose template best matches the map near ``r0`` (normalised correlation).

    Templates are rings exp(-(rho - r)^2 / 2 s^2) sampled on the cell grid, with the target's own width
    s = sigma and wider ones (a network that is unsure of the radius blurs its ring). By Cauchy-Schwarz
    the correlation peaks where the template matches the map's shape, so an exact ring of any of those
    widths gives its radius back. The profile peak alone is biased by the coarse grid (about -2% at 2-5
    cells), and a template of the wrong width by the ring's growing circumference (outwards for a blurred
    ring). Cells beyond 1.5 r0 + 3 s (other instances' rings) are left out.
    """
    h, w = circle.shape
    ys, xs = np.mgrid[0:h, 0:w]
    rho_all = np.hypot(xs - x, ys - y)
    m_all = np.clip(circle, 0.0, None)
    radii = r0 * np.linspace(0.7, 1.3, 61)
    best = (-np.inf, r0)
    for s in sigma * np.array(RING_WIDTHS):
        near = rho_all <= 1.5 * r0 + 3.0 * s
        rho, m = rho_all[near], m_all[near]
        if m.sum() <= 0.0:
            continue
        K = np.exp(-((rho[None, :] - radii[:, None]) ** 2) / (2.0 * s * s))
        score = (K @ m) / np.sqrt((K * K).sum(axis=1) * (m @ m))
        k = int(np.argmax(score))
        r = float(radii[k])
        if 0 < k < radii.size - 1:  # parabola through the three best
            a, b, c = score[k - 1], score[k], score[k + 1]
            den = a - 2 * b + c
            if den < 0:
                r += 0.5 * (a - c) / den * float(radii[1] - radii[0])
        if score[k] > best[0]:
            best = (float(score[k]), r)
    return best[1]


def _ideal_ring_var(sigma: float) -> float:
    radii = np.arange(-6 * sigma, 6 * sigma + 1e-9, 0.25)
    prof = np.exp(-(radii**2) / (2 * sigma**2))
    sel = prof >= 0.5
    return float(prof[sel] @ radii[sel] ** 2 / prof[sel].sum())


def map_pose(
    det: Detection, camera: CameraIntrinsics, obj: ObjectModel, *, north_arm: bool = True
) -> tuple[np.ndarray, str]:
    """The MAP pose of a detection and the in-plane angle it used (``"z"`` from the north point, or ``"x"``).

    The north point wins when its direction is better determined than the in-plane-x histogram:
    its angular std, north_std / |north - centre|, is below the histogram's std. For an object with
    continuous symmetry about z it always wins (when it is off the centre): azimuth and in-plane-x are
    then free, and only the north point says where the axis points in the image.

    With the north point in use, azimuth and elevation maximise the histograms' log-densities plus the
    north point's likelihood (:func:`~kosnet.decode.keypoint_angles.map_viewpoint`: its arm length
    measures the elevation), unless ``north_arm`` is False; otherwise they are the histograms' peaks.
    """
    el_bins = elevation_bins(det.elevation_hist.size)
    az_bins = circular_bins(det.azimuth_hist.size)
    ip_bins = circular_bins(det.inplane_x_hist.size)
    log_el, log_az = LogDensity(det.elevation_hist, el_bins), LogDensity(det.azimuth_hist, az_bins)
    elevation, azimuth = log_el.peak[0], log_az.peak[0]
    inplane_x = LogDensity(det.inplane_x_hist, ip_bins).peak[0]
    _, ip_std = histogram_mean_std(det.inplane_x_hist, True, 0.0, 2 * math.pi)
    use = "x"
    inplane_z = 0.0
    if det.north_px is not None and det.north_cov_px2 is not None:
        arm = float(np.linalg.norm(det.north_px - det.center_px))
        north_std = math.sqrt(float(np.max(np.linalg.eigvalsh(det.north_cov_px2))))
        # A symmetric object's in-plane-x histogram is flat by construction (rotation about its axis is
        # free), so only the north point orients its axis in the image: use it whenever it is off the centre.
        symmetric = obj.symmetry.is_continuous_z and arm > 0.5
        if symmetric or (arm > 2.0 * north_std and north_std / arm < ip_std):
            use = "z"
            inplane_z = inplane_z_from_north(det.center_px, det.north_px, camera)
            if north_arm:
                azimuth, elevation = map_viewpoint(det, camera, obj, log_az=log_az, log_el=log_el)
    params = KOSParams(
        center_px=np.asarray(det.center_px, dtype=np.float64),
        north_px=np.asarray(det.north_px if det.north_px is not None else det.center_px, dtype=np.float64),
        radius_px=float(det.radius_px),
        distance=0.0,
        azimuth=azimuth,
        elevation=elevation,
        inplane_x=inplane_x,
        inplane_z=inplane_z,
    )
    return pose_from_kos(params, camera, obj, inplane=use), use


def gaussian_pose(
    det: Detection,
    camera: CameraIntrinsics,
    obj: ObjectModel,
    *,
    prior_rot_std_rad: float = math.pi,
    prior_trans_std_m: float = 1.0,
    north_arm: bool = True,
    at: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The Gaussian pose approximation of a detection: (cam_from_object, 6x6 covariance).

    The covariance is (J^T W J + P)^-1 with J the KOS Jacobian rows that were measured (centre, radius,
    azimuth, elevation, and either the north point or in-plane-x, never both: they measure the same
    in-plane rotation), W their inverse variances (angles from the histograms' spreads) and P a weak
    prior (``prior_rot_std_rad``, ``prior_trans_std_m``) that keeps unobservable directions finite.
    J is taken at the MAP pose of :func:`map_pose`, or at ``at`` (a cam_from_object from elsewhere,
    such as DOPE's PnP pose), which is then the pose returned.
    """
    T, use = map_pose(det, camera, obj, north_arm=north_arm)
    if at is not None:
        T = validate_pose(at, "at")
    J = kos_jacobian(T, camera, obj)
    _, el_std = histogram_mean_std(det.elevation_hist, False, -math.pi / 2, math.pi / 2)
    _, az_std = histogram_mean_std(det.azimuth_hist, True, 0.0, 2 * math.pi)
    _, ip_std = histogram_mean_std(det.inplane_x_hist, True, 0.0, 2 * math.pi)
    rows = [J[0:2], J[2:3], J[3:4], J[4:5]]
    covs = [
        det.center_cov_px2,
        np.array([[det.radius_std_px**2]]),
        np.array([[az_std**2]]),
        np.array([[el_std**2]]),
    ]
    if use == "z":
        rows.append(J[7:9])
        covs.append(det.north_cov_px2)
    else:
        rows.append(J[5:6])
        covs.append(np.array([[ip_std**2]]))
    info = np.diag([prior_rot_std_rad**-2] * 3 + [prior_trans_std_m**-2] * 3)
    for Jr, C in zip(rows, covs, strict=True):
        info += Jr.T @ np.linalg.solve(C, Jr)
    cov = np.linalg.inv(info)
    cov = 0.5 * (cov + cov.T)
    # Extreme but valid geometry (a principal point far outside the image: very oblique rays) can
    # make the translation's variances ~1e-13 next to rotation variances ~1, which the detection
    # schema refuses as not positive definite; eigenvalues are floored at 1e-10 of the trace (a
    # normal detection's smallest, about (1 cm)^2 against a trace below 10, is untouched).
    lam, vec = np.linalg.eigh(cov)
    floor = 1e-10 * max(1.0, float(np.sum(lam)))
    if lam[0] < floor:
        cov = (vec * np.maximum(lam, floor)) @ vec.T
        cov = 0.5 * (cov + cov.T)
    return T, cov


def _block(maps: Mapping[str, np.ndarray], head: str, j: int, n_obj: int) -> np.ndarray:
    if head not in maps:
        raise KosnetError(
            f"maps.{head}: expected the head (a KOSNet output), found only {sorted(maps)}",
            field=f"maps.{head}",
        )
    vol = np.asarray(maps[head])
    if vol.ndim != 3 or vol.shape[0] % n_obj:
        raise KosnetError(f"maps.{head}: expected (C, h, w) with C a multiple of {n_obj}, found {vol.shape}")
    c = vol.shape[0] // n_obj
    block = vol[j * c : (j + 1) * c]
    if not np.all(np.isfinite(block)):  # each object's own channels, as it is decoded (``only`` skips some)
        # A diverged or broken network: its peaks (inf) or their absence (NaN) would mean nothing.
        raise KosnetError(
            f"maps.{head}: expected finite belief maps, found NaN or infinity", field=f"maps.{head}"
        )
    return block


def _associate(
    peaks: Sequence, link_xy: np.ndarray, pk, radius_px: float, cfg: DecodeConfig
) -> tuple[np.ndarray, np.ndarray] | None:
    """The peak among ``peaks`` that belongs to the centre ``pk``: (pixel, covariance px^2), or None.

    Candidates lie within 1.5 radii (+1 cell) of the centre; each scores its belief times the
    agreement of its link vector (pointing from the keypoint to its centre) with the actual direction.
    """
    s = cfg.stride
    best, found = 0.0, None
    for nk in peaks:
        d = np.array([pk.x - nk.x, pk.y - nk.y])
        dist = float(np.linalg.norm(d))
        if dist > 1.5 * radius_px / s + 1.0:
            continue
        if dist < 1.0:
            agree = 1.0  # on the centre (looking along the axis): the link is undefined there
        else:
            link = sample_bilinear(link_xy, nk.x, nk.y)
            agree = max(0.0, float(link @ d) / (dist * max(float(np.linalg.norm(link)), 1e-6)))
        score = nk.value * agree
        if score > best:
            best = score
            found = nk
    if found is None:
        return None
    px = np.array([cell_to_pixel(found.x, s), cell_to_pixel(found.y, s)])
    return px, _spread_cov(found.moments, cfg.keypoint_sigma_cells, s, cfg.min_center_std_px)


def decode_kosnet(
    maps: Mapping[str, np.ndarray],
    objects: Sequence[ObjectModel],
    camera: CameraIntrinsics,
    config: DecodeConfig = DecodeConfig(),
    *,
    with_pose: bool = True,
    only: Collection[str] | None = None,
    nearest_px: np.ndarray | None = None,
) -> list[Detection]:
    """Decode one image's KOSNet maps into detections (network-input camera).

    Args:
        maps: ``keypoints`` (n_obj*K, h, w), ``links`` (n_obj*2(K-1), h, w), ``circle`` (n_obj, h, w),
            ``elevation`` (n_obj*36, h, w), ``azimuth`` and ``inplane_x`` (n_obj*72, h, w).
        objects: one model per channel block, in the network's order.
        camera: intrinsics of the network-input image (after letterboxing).
        config: thresholds and target widths.
        with_pose: also attach the MAP pose and its Gaussian covariance (``cam_from_object``,
            ``pose_covariance``).
        only: decode only these objects' channels (all by default).
        nearest_px: return, per object, only the detection whose centre is nearest this (2,) pixel
            (the others are not decoded: a second look wants the object in its middle).

    Returns:
        Detections, strongest first per object. An image with no centre peak gives an empty list.
    """
    n_obj = len(objects)
    out: list[Detection] = []
    s = config.stride
    for j, obj in enumerate(objects):
        if only is not None and obj.name not in only:
            continue
        kp = _block(maps, "keypoints", j, n_obj)
        links = _block(maps, "links", j, n_obj)
        circle = _block(maps, "circle", j, n_obj)[0]
        el_vol = _block(maps, "elevation", j, n_obj)
        az_vol = _block(maps, "azimuth", j, n_obj)
        ip_vol = _block(maps, "inplane_x", j, n_obj)
        centres = find_peaks(
            kp[0],
            threshold=config.center_threshold,
            max_peaks=config.max_detections,
            nms_cells=config.nms_cells,
        )
        norths = (
            find_peaks(
                kp[1], threshold=config.north_threshold, max_peaks=4 * config.max_detections, nms_cells=1
            )
            if kp.shape[0] > 1
            else []
        )
        # KP7: the box crossings (+x, -x, +y, -y, -z), read only when they are used. A continuous
        # symmetry about z leaves only -z defined.
        extra_channels = [6] if obj.symmetry.is_continuous_z else [2, 3, 4, 5, 6]
        extra_peaks = {
            c: find_peaks(
                kp[c], threshold=config.north_threshold, max_peaks=4 * config.max_detections, nms_cells=1
            )
            for c in (extra_channels if kp.shape[0] == 7 and config.use_crossings else [])
        }
        if nearest_px is not None:
            u, v = np.asarray(nearest_px, dtype=np.float64)
            centres = sorted(
                centres, key=lambda pk: math.hypot(cell_to_pixel(pk.x, s) - u, cell_to_pixel(pk.y, s) - v)
            )
        found_before = len(out)
        for pk in centres:
            if nearest_px is not None and len(out) > found_before:
                break
            center_px = np.array([cell_to_pixel(pk.x, s), cell_to_pixel(pk.y, s)], dtype=np.float64)
            center_cov = _spread_cov(pk.moments, config.keypoint_sigma_cells, s, config.min_center_std_px)
            radius = _radius(circle, pk.x, pk.y, config)
            if radius is None:
                continue
            radius_px, radius_std = radius
            north = _associate(norths, links[0:2], pk, radius_px, config)
            north_px, north_cov = (None, None) if north is None else north
            hists = [
                np.clip(sample_bilinear(v, pk.x, pk.y), 0.0, None) + config.hist_floor
                for v in (el_vol, az_vol, ip_vol)
            ]
            extra: list[KeypointSighting] = []
            if north is not None:
                for c, peaks in extra_peaks.items():
                    seen = _associate(peaks, links[2 * (c - 1) : 2 * c], pk, radius_px, config)
                    if seen is not None:
                        extra.append(KeypointSighting(c, *seen))
            det = Detection(
                object=obj.name,
                score=float(np.clip(pk.value, 0.0, 1.0)),
                center_px=center_px,
                center_cov_px2=center_cov,
                radius_px=float(radius_px),
                radius_std_px=float(radius_std),
                elevation_hist=hists[0],
                azimuth_hist=hists[1],
                inplane_x_hist=hists[2],
                north_px=north_px,
                north_cov_px2=north_cov,
            )
            if extra:
                refined = refine_azimuth(det, camera, obj, extra, temperature=config.crossing_temperature)
                det = replace(det, azimuth_hist=refined)
            if with_pose:
                try:
                    T, cov = gaussian_pose(det, camera, obj, north_arm=config.use_north_arm)
                except KosnetError:
                    continue  # a peak whose pose is impossible (inside the sphere): not a detection
                det = replace(det, cam_from_object=T, pose_covariance=cov)
            out.append(det)
    return out


def to_original_camera(
    det: Detection,
    scale: float | tuple[float, float],
    pad: tuple[int, int],
    original: CameraIntrinsics,
    obj: ObjectModel | None = None,
    *,
    north_arm: bool = True,
) -> Detection:
    """Map a detection from the letterboxed network input back to the original image.

    Pixels map as u = (u_in - pad + 0.5) / s - 0.5 per axis; covariances scale by 1 / s^2. ``scale`` is
    one s for both axes or (s_x, s_y): the letterbox resizes to whole pixels, so its exact per-axis
    scales are ``boxed.fx / original.fx`` and ``boxed.fy / original.fy`` (the nominal scale that
    :meth:`CameraIntrinsics.letterboxed` returns puts the far corner up to half a network-input pixel
    off, 1.0 px of a 1280 x 721 image, when the size does not divide). The pose and its covariance
    do not change (both cameras see the same rays), unless ``obj`` is given: then they are recomputed
    by :func:`gaussian_pose` (with ``north_arm``) from the mapped pixels.
    """

    sx, sy = (scale, scale) if np.isscalar(scale) else (float(scale[0]), float(scale[1]))
    # The letterbox is a crop: u_in = s (u + 0.5) - 0.5 + pad.
    ox, oy = 0.5 * sx - 0.5 + float(pad[0]), 0.5 * sy - 0.5 + float(pad[1])
    out = crop_to_original(det, np.array([[sx, 0.0, ox], [0.0, sy, oy]]))
    if obj is not None and det.cam_from_object is not None:
        T, C = gaussian_pose(out, original, obj, north_arm=north_arm)
        return replace(out, cam_from_object=T, pose_covariance=C)
    return replace(out, cam_from_object=det.cam_from_object, pose_covariance=det.pose_covariance)
