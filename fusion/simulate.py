"""Synthetic kos-detections/1 documents from ground truth, with noise drawn as they state it.

The detections are what a well-calibrated network would output (issue 8's test levels by default):
the centre, radius and north point are the true projections plus Gaussian noise of the stated
standard deviation (and the stated covariance is that one); each angle histogram is
``gaussian_histogram`` at the stated spread around the true angle plus noise of that spread. Two
ambiguities are modelled the way the paper describes them:

- a hidden handle (``handle_arc_rad``): every yaw of the object in an arc containing the truth looks
  the same, so the azimuth and in-plane-x histograms are the union (max) over that arc of the
  per-yaw Gaussians: a flat band;
- a continuous symmetry about z: the azimuth and in-plane-x histograms are flat.

Each detection also carries its Gaussian pose approximation (``cam_from_object`` and
``pose_covariance``), as a decoder would build it from the belief spreads: the pose of the
histograms' circular means and the Laplace covariance (J^T W J + P)^-1 of the KOS measurements with
the histograms' spreads (a flat arc of width a has spread a / sqrt(12)).

Used by the tests, the benchmarks and the examples; pure numpy, seeded by a ``numpy.random.Generator``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fusion.kos_batch import inplane_z_from_north, kos_batch
from fusion.lie import rot_z_batch
from kosnet.geometry import (
    CameraIntrinsics,
    KOSParams,
    gaussian_histogram,
    kos_from_pose,
    kos_jacobian,
    pose_from_kos,
)
from kosnet.geometry.bins import circular_bins, elevation_bins
from kosnet.geometry.se3 import exp_se3, inverse, rot_z
from kosnet.schema import DETECTIONS_SCHEMA

__all__ = [
    "NoiseLevels",
    "look_at",
    "ring_cameras",
    "random_rotation",
    "inplane_z_from_north",
    "simulate_detection",
    "simulate_view",
    "SyntheticScene",
    "simulate_scene",
    "DEFAULT_CAMERA",
    "SyntheticSequence",
    "handle_arc",
    "simulate_sequence",
]

DEFAULT_CAMERA = CameraIntrinsics(600.0, 600.0, 319.5, 239.5, 640, 480)
_UNIFORM_STD = math.pi / math.sqrt(3.0)  # spread of an angle uniform on the circle


@dataclass(frozen=True)
class NoiseLevels:
    """Standard deviations of the synthetic measurements (issue 8's test levels by default).

    Attributes:
        center_px, radius_px, north_px: pixels. angle_rad: elevation, azimuth and in-plane.
    """

    center_px: float = 1.5
    radius_px: float = 1.0
    north_px: float = 2.0
    angle_rad: float = math.radians(4.0)


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A uniformly random 3x3 rotation."""
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray = (0.0, 0.0, 1.0)) -> np.ndarray:
    """``world_from_camera`` of an OpenCV camera (x right, y down, z forward) at ``eye`` facing ``target``.

    ``up`` is the world direction that appears upwards in the image.
    """
    eye = np.asarray(eye, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - eye
    z /= np.linalg.norm(z)
    up = np.asarray(up, dtype=np.float64)
    y = -(up - (up @ z) * z)
    if np.linalg.norm(y) < 1e-9:
        y = np.cross(z, [1.0, 0.0, 0.0])
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], axis=1)
    T[:3, 3] = eye
    return T


def ring_cameras(
    target: np.ndarray,
    count: int,
    rng: np.random.Generator,
    *,
    distance_m: tuple[float, float] = (0.45, 0.8),
    elevation_rad: tuple[float, float] = (math.radians(15.0), math.radians(60.0)),
    start_rad: float | None = None,
) -> list[np.ndarray]:
    """``count`` cameras spread around ``target`` (world z up), each looking at it."""
    start = rng.uniform(0.0, 2.0 * math.pi) if start_rad is None else start_rad
    out = []
    for k in range(count):
        az = start + 2.0 * math.pi * k / count + rng.uniform(-0.3, 0.3)
        el = rng.uniform(*elevation_rad)
        d = rng.uniform(*distance_m)
        eye = np.asarray(target) + d * np.array(
            [math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)]
        )
        out.append(look_at(eye, target))
    return out


def _circular_mean_std(hist: np.ndarray, centers: np.ndarray) -> tuple[float, float]:
    w = hist / hist.sum()
    c, s = float(w @ np.cos(centers)), float(w @ np.sin(centers))
    mean = math.atan2(s, c) % (2.0 * math.pi)
    d = (centers - mean + math.pi) % (2.0 * math.pi) - math.pi
    return mean, math.sqrt(float(w @ d**2))


def _histogram_union(bins: Any, means: np.ndarray, std: float) -> np.ndarray:
    """max over ``means`` of ``gaussian_histogram(bins, mean, std)`` (circular bins), vectorised."""
    m = np.atleast_1d(np.asarray(means, dtype=np.float64))[:, None]
    diff = (bins.centers[None, :] - m + math.pi) % (2.0 * math.pi) - math.pi
    g = sum(np.exp(-0.5 * ((diff + k * bins.span) / std) ** 2) for k in (-1, 0, 1))
    g = g / g.max(axis=1, keepdims=True)
    return g.max(axis=0)


def simulate_detection(
    cam_from_obj: np.ndarray,
    camera: CameraIntrinsics,
    obj: Any,
    rng: np.random.Generator,
    *,
    noise: NoiseLevels = NoiseLevels(),
    handle_arc_rad: tuple[float, float] | None = None,
    symmetric: bool | None = None,
    north: bool = True,
    pose_prior: bool = True,
    score: float = 0.9,
    noise_scale: float = 1.0,
    bin_counts: tuple[int, int, int] = (36, 72, 72),
) -> dict[str, Any]:
    """One kos-detections/1 detection object for the object at ``cam_from_obj``.

    Args:
        cam_from_obj: (4, 4) the true pose, metres.
        camera: intrinsics. obj: an ``ObjectModel`` (name, bounding_radius, north_point, symmetry).
        rng: the random generator.
        noise: measurement standard deviations (also written as the stated uncertainty).
        handle_arc_rad: (lo, hi) yaw offsets (radians, lo <= 0 <= hi) over which the object looks the
            same: the poses ``cam_from_obj @ Rz(psi)``; None when the handle is visible.
        symmetric: flat azimuth and in-plane histograms; default: the object's continuous z symmetry.
        north: include the north point. pose_prior: include the Gaussian pose approximation.
        score: detection confidence.
        noise_scale: multiplies the drawn noise (0: exact measurements that still state ``noise``).
        bin_counts: histogram lengths (elevation, azimuth, in-plane-x); the default is the network's.
    """
    sym = obj.symmetry.is_continuous_z if symmetric is None else symmetric
    k = float(noise_scale)
    el_bins, az_bins, ip_bins = (
        elevation_bins(bin_counts[0]),
        circular_bins(bin_counts[1]),
        circular_bins(bin_counts[2]),
    )
    kos = kos_from_pose(cam_from_obj, camera, obj)
    sig_a = noise.angle_rad
    center = kos.center_px + k * rng.normal(0.0, noise.center_px, 2)
    radius = max(kos.radius_px + k * rng.normal(0.0, noise.radius_px), 1.0)
    north_px = kos.north_px + k * rng.normal(0.0, noise.north_px, 2)
    el = float(np.clip(kos.elevation + k * rng.normal(0.0, sig_a), -math.pi / 2, math.pi / 2))
    n_az, n_ip = k * rng.normal(0.0, sig_a, 2)
    el_hist = gaussian_histogram(el_bins, el, sig_a)
    if sym:
        az_hist = np.ones(az_bins.count)
        ip_hist = np.ones(ip_bins.count)
    elif handle_arc_rad is not None:
        lo, hi = handle_arc_rad
        psis = np.linspace(lo, hi, max(2, int(math.degrees(hi - lo)) + 1))
        az = kos.azimuth - psis + n_az  # rotating the object by Rz(psi) moves the azimuth by -psi
        arc_poses = cam_from_obj[None] @ rot_z_batch(psis)
        ip = (
            kos_batch(
                arc_poses, camera.fx, camera.fy, camera.cx, camera.cy, obj.bounding_radius, obj.north_point
            ).inplane_x
            + n_ip
        )
        az_hist = _histogram_union(az_bins, az, sig_a)
        ip_hist = _histogram_union(ip_bins, ip, sig_a)
    else:
        az_hist = gaussian_histogram(az_bins, kos.azimuth + n_az, sig_a)
        ip_hist = gaussian_histogram(ip_bins, kos.inplane_x + n_ip, sig_a)
    det: dict[str, Any] = {
        "object": obj.name,
        "score": float(score),
        "center_px": center.tolist(),
        "center_cov_px2": (np.eye(2) * noise.center_px**2).tolist(),
    }
    if north:
        det["north_px"] = north_px.tolist()
        det["north_cov_px2"] = (np.eye(2) * noise.north_px**2).tolist()
    det["radius_px"] = float(radius)
    det["radius_std_px"] = float(noise.radius_px)
    det["elevation_hist"] = el_hist.tolist()
    det["azimuth_hist"] = az_hist.tolist()
    det["inplane_x_hist"] = ip_hist.tolist()
    if pose_prior:
        mean, cov = _gaussian_approximation(
            center, radius, north_px if north else None, el, az_hist, ip_hist, camera, obj, noise, sym
        )
        det["cam_from_object"] = mean.tolist()
        det["pose_covariance"] = cov.tolist()
    return det


def _gaussian_approximation(
    center: np.ndarray,
    radius: float,
    north_px: np.ndarray | None,
    elevation: float,
    az_hist: np.ndarray,
    ip_hist: np.ndarray,
    camera: CameraIntrinsics,
    obj: Any,
    noise: NoiseLevels,
    symmetric: bool,
) -> tuple[np.ndarray, np.ndarray]:
    """The decoder-style Gaussian: pose of the circular means, Laplace covariance of the spreads."""
    az, az_std = _circular_mean_std(az_hist, circular_bins(len(az_hist)).centers)
    ip, ip_std = _circular_mean_std(ip_hist, circular_bins(len(ip_hist)).centers)
    floor = noise.angle_rad
    az_std = max(az_std, floor) if not symmetric else _UNIFORM_STD
    ip_std = max(ip_std, floor) if not symmetric else _UNIFORM_STD
    iz = inplane_z_from_north(center, north_px, camera) if north_px is not None else 0.0
    params = KOSParams(
        center_px=np.asarray(center),
        north_px=np.zeros(2) if north_px is None else np.asarray(north_px),
        radius_px=radius,
        distance=0.0,
        azimuth=az,
        elevation=elevation,
        inplane_x=ip,
        inplane_z=iz,
    )
    use = "z" if (symmetric and north_px is not None) else ("x" if north_px is None else "auto")
    pose = pose_from_kos(params, camera, obj, inplane=use)
    rows = [0, 1, 2, 3, 4, 5]
    meas = [center[0], center[1], radius, az, elevation, ip]
    sig = [noise.center_px, noise.center_px, noise.radius_px, az_std, floor, ip_std]
    if north_px is not None:
        rows += [7, 8]
        meas += [north_px[0], north_px[1]]
        sig += [noise.north_px, noise.north_px]
    sig_a = np.asarray(sig)
    prior = np.diag([1e-4] * 3 + [1e-2] * 3)
    # Gauss-Newton on the Gaussian measurement model: the MAP of all the measurements, not of the
    # subset pose_from_kos reads, so that mean and covariance agree.
    for _ in range(10):
        k = kos_from_pose(pose, camera, obj)
        pred = np.array(
            [
                k.center_px[0],
                k.center_px[1],
                k.radius_px,
                k.azimuth,
                k.elevation,
                k.inplane_x,
                k.inplane_z,
                k.north_px[0],
                k.north_px[1],
            ]
        )
        res = pred[rows] - np.asarray(meas)
        for j in (3, 5):  # wrapped angles
            res[j] = (res[j] + math.pi) % (2.0 * math.pi) - math.pi
        Jw = kos_jacobian(pose, camera, obj)[rows] / sig_a[:, None]
        step = -np.linalg.solve(Jw.T @ Jw + prior, Jw.T @ (res / sig_a))
        pose = pose @ exp_se3(step)
        if np.max(np.abs(step)) < 1e-10:
            break
    Jw = kos_jacobian(pose, camera, obj)[rows] / sig_a[:, None]
    cov = np.linalg.inv(Jw.T @ Jw + prior)
    return pose, 0.5 * (cov + cov.T)


def simulate_view(
    world_from_camera: np.ndarray,
    instances: Sequence[tuple[Any, np.ndarray]],
    rng: np.random.Generator,
    *,
    camera: CameraIntrinsics = DEFAULT_CAMERA,
    **detection_kwargs: Any,
) -> dict[str, Any]:
    """A kos-detections/1 document of the ``(object, world_from_object)`` instances seen by one camera.

    ``detection_kwargs`` go to :func:`simulate_detection`; a value given as a list is taken per
    instance.
    """
    cam_from_world = inverse(world_from_camera)
    dets = []
    for i, (obj, wfo) in enumerate(instances):
        kw = {k: (v[i] if isinstance(v, list) else v) for k, v in detection_kwargs.items()}
        dets.append(simulate_detection(cam_from_world @ wfo, camera, obj, rng, **kw))
    return {
        "schema": DETECTIONS_SCHEMA,
        "camera": camera.to_json(),
        "world_from_camera": np.asarray(world_from_camera).tolist(),
        "detections": dets,
    }


@dataclass
class SyntheticScene:
    """A static multi-view scene and its ground truth.

    Attributes:
        views: kos-detections/1 documents, one per camera.
        truth: instance name (``"mug"``, ``"mug#2"``) -> true ``world_from_object``.
        world_from_camera: the cameras' poses.
        hidden: per view, whether the handle was hidden (flat arc).
        outlier: per view, whether its detection was replaced by a wrong one.
    """

    views: list[dict[str, Any]]
    truth: dict[str, np.ndarray]
    world_from_camera: list[np.ndarray]
    hidden: list[bool] = field(default_factory=list)
    outlier: list[bool] = field(default_factory=list)


def simulate_scene(
    obj: Any,
    n_views: int,
    rng: np.random.Generator,
    *,
    hidden_views: Sequence[int] = (),
    outlier_views: Sequence[int] = (),
    arc_half_width_rad: float = math.radians(60.0),
    noise: NoiseLevels = NoiseLevels(),
    north: bool = True,
    camera: CameraIntrinsics = DEFAULT_CAMERA,
    noise_scale: float = 1.0,
    bin_counts: tuple[int, int, int] = (36, 72, 72),
) -> SyntheticScene:
    """One object at a random pose seen by ``n_views`` cameras around it.

    Args:
        obj: the ``ObjectModel``. n_views: number of cameras. rng: random generator.
        hidden_views: views whose detection has a hidden handle: a flat yaw arc of +-arc_half_width
            whose centre is offset from the truth by up to 5/6 of the half-width (it contains the truth).
        outlier_views: views whose detection is of the object rotated by 90-180 deg about a random
            axis (a confidently wrong orientation at the right place).
        noise: measurement noise; north: include north points; camera: intrinsics for every view.
        noise_scale: multiplies the drawn noise (0: exact measurements).
        bin_counts: histogram lengths (elevation, azimuth, in-plane-x).
    """
    R = random_rotation(rng)
    wfo = np.eye(4)
    wfo[:3, :3] = R
    wfo[:3, 3] = rng.uniform(-0.05, 0.05, 3)
    cams = ring_cameras(wfo[:3, 3], n_views, rng)
    views, hidden, outlier = [], [], []
    for v, wfc in enumerate(cams):
        arc = None
        if v in hidden_views:
            off = rng.uniform(-5.0 / 6.0, 5.0 / 6.0) * arc_half_width_rad
            arc = (off - arc_half_width_rad, off + arc_half_width_rad)
        pose = wfo
        if v in outlier_views:
            axis = rng.normal(size=3)
            axis /= np.linalg.norm(axis)
            pose = wfo @ exp_se3(np.concatenate([axis * rng.uniform(math.pi / 2, math.pi), np.zeros(3)]))
        views.append(
            simulate_view(
                wfc,
                [(obj, pose)],
                rng,
                camera=camera,
                noise=noise,
                handle_arc_rad=arc,
                north=north,
                noise_scale=noise_scale,
                bin_counts=bin_counts,
            )
        )
        hidden.append(arc is not None)
        outlier.append(v in outlier_views)
    return SyntheticScene(views, {obj.name: wfo}, cams, hidden, outlier)


@dataclass
class SyntheticSequence:
    """A moving-object sequence and its ground truth.

    Attributes:
        frames: one ``{"t": seconds, "views": [kos-detections/1 documents]}`` per frame (a sequence
            line before ``json.dumps``).
        truth: per frame, instance name -> true ``world_from_object``.
        world_from_camera: the (static) cameras.
        hidden: per frame and camera, whether the handle was hidden (None: not detected).
    """

    frames: list[dict[str, Any]]
    truth: list[dict[str, np.ndarray]]
    world_from_camera: list[np.ndarray]
    hidden: list[list[bool | None]] = field(default_factory=list)

    @property
    def times(self) -> np.ndarray:
        """(F,) frame times, seconds."""
        return np.array([f["t"] for f in self.frames])


HANDLE_HIDDEN_HALF_WIDTH_RAD = math.radians(60.0)
"""A mug's handle (along +y, azimuth 90 deg) is hidden from viewpoints within this of azimuth 270 deg."""


def handle_arc(
    cam_from_obj: np.ndarray, half_width_rad: float = HANDLE_HIDDEN_HALF_WIDTH_RAD
) -> tuple[float, float] | None:
    """The yaw arc over which a mug looks the same, or None when its handle is visible.

    The handle is hidden when the viewpoint azimuth is within ``half_width`` of 270 deg (behind the
    body); every yaw offset psi that keeps it hidden, azimuth - psi in that range, looks the same.
    """
    t = cam_from_obj[:3, 3]
    v = -cam_from_obj[:3, :3].T @ (t / np.linalg.norm(t))
    az = math.atan2(v[1], v[0]) % (2.0 * math.pi)
    off = (az - 1.5 * math.pi + math.pi) % (2.0 * math.pi) - math.pi
    if abs(off) >= half_width_rad or math.hypot(v[0], v[1]) < 0.3:
        return None
    return (off - half_width_rad, off + half_width_rad)


def simulate_sequence(
    obj: Any,
    n_frames: int,
    rng: np.random.Generator,
    *,
    n_cameras: int = 2,
    fps: float = 30.0,
    gap_frames: Sequence[tuple[int, int]] = ((60, 80),),
    speed_m_s: float = 0.05,
    yaw_rate_rad_s: float = math.radians(20.0),
    start_yaw_rad: float | None = None,
    geometric_handle: bool = True,
    outlier_frames: Sequence[int] = (),
    noise: NoiseLevels = NoiseLevels(),
    camera: CameraIntrinsics = DEFAULT_CAMERA,
    camera_azimuths_rad: Sequence[float] | None = None,
    pose_prior: bool = False,
    upright: bool = False,
    companions: Sequence[tuple[Any, Sequence[float]]] = (),
) -> SyntheticSequence:
    """An object moving smoothly in front of static cameras, seen at ``fps``.

    The centre drifts on a smooth Lissajous path at about ``speed_m_s``; the object turns about its own
    axis at ``yaw_rate_rad_s`` and wobbles a few degrees. Frames in the half-open ranges ``gap_frames``
    have no detections (an occlusion); frames in ``outlier_frames`` carry a detection with a grossly
    wrong orientation in the first camera. For a mug, ``geometric_handle`` hides the handle (a flat yaw
    arc, :func:`handle_arc`) whenever a camera looks at the back of the body. ``pose_prior`` adds each
    detection's Gaussian pose approximation (slower; needed for ``likelihood="gaussian"``). ``upright``
    keeps the object's axis on world z (then its yaw is ``start_yaw_rad + yaw_rate_rad_s t``, and a
    camera at world azimuth a sees it from object azimuth a - yaw). ``companions`` are further
    ``(object, offset_m)`` instances that move with the first one, ``offset_m`` (3,) away in the world,
    turned by 180 deg; in ``truth`` a second instance of the same object is ``"mug#2"``, and so on.
    """
    dt = 1.0 / fps
    R0 = random_rotation(rng)
    up = R0[:, 2] if R0[2, 2] > 0 else -R0[:, 2]
    # Keep the axis near vertical so that cameras around see the body side-on.
    tilt = np.cross([0.0, 0.0, 1.0], up)
    angle = 0.0 if upright else min(0.3, math.asin(min(1.0, float(np.linalg.norm(tilt)))))
    R_up = exp_se3(np.concatenate([tilt / max(np.linalg.norm(tilt), 1e-12) * angle, np.zeros(3)]))[:3, :3]
    yaw0 = rng.uniform(0.0, 2.0 * math.pi) if start_yaw_rad is None else start_yaw_rad
    centre0 = rng.uniform(-0.03, 0.03, 3)
    if camera_azimuths_rad is None:
        cams = ring_cameras(centre0, n_cameras, rng, elevation_rad=(math.radians(15.0), math.radians(40.0)))
    else:
        cams = []
        for az in camera_azimuths_rad:
            eye = centre0 + 0.6 * np.array(
                [math.cos(0.4) * math.cos(az), math.cos(0.4) * math.sin(az), math.sin(0.4)]
            )
            cams.append(look_at(eye, centre0))
    phase = rng.uniform(0.0, 2.0 * math.pi, 3)
    amp = speed_m_s / (2.0 * math.pi * np.array([0.11, 0.07, 0.05]))
    gaps = [range(a, b) for a, b in gap_frames]
    frames, truth, hidden = [], [], []
    for k in range(n_frames):
        t = k * dt
        centre = centre0 + amp * np.sin(2.0 * math.pi * np.array([0.11, 0.07, 0.05]) * t + phase)
        wobble = (0.0 if upright else math.radians(3.0)) * np.array(
            [math.sin(0.9 * t), math.cos(0.7 * t), 0.0]
        )
        R = (
            R_up
            @ exp_se3(np.concatenate([wobble, np.zeros(3)]))[:3, :3]
            @ rot_z(yaw0 + yaw_rate_rad_s * t)[:3, :3]
        )
        X = np.eye(4)
        X[:3, :3] = R
        X[:3, 3] = centre
        instances = [(obj, X)]
        for comp, offset in companions:
            Xc = X @ rot_z(math.pi)
            Xc[:3, 3] = centre + np.asarray(offset, dtype=np.float64)
            instances.append((comp, Xc))
        names: dict[str, int] = {}
        frame_truth = {}
        for o, pose in instances:
            names[o.name] = names.get(o.name, 0) + 1
            frame_truth[o.name if names[o.name] == 1 else f"{o.name}#{names[o.name]}"] = pose
        truth.append(frame_truth)
        if any(k in g for g in gaps):
            frames.append({"t": t, "views": []})
            hidden.append([None] * len(cams))
            continue
        docs, hid = [], []
        for c, W in enumerate(cams):
            shown, arcs = [], []
            for i, (o, pose) in enumerate(instances):
                arc = handle_arc(inverse(W) @ pose) if (geometric_handle and o.name == "mug") else None
                if k in outlier_frames and c == 0 and i == 0:
                    pose = pose @ exp_se3(np.array([0.0, 2.0, 1.0, 0.0, 0.0, 0.0]))
                shown.append((o, pose))
                arcs.append(arc)
            docs.append(
                simulate_view(
                    W, shown, rng, camera=camera, noise=noise, handle_arc_rad=arcs, pose_prior=pose_prior
                )
            )
            hid.append(arcs[0] is not None)
        frames.append({"t": t, "views": docs})
        hidden.append(hid)
    return SyntheticSequence(frames, truth, cams, hidden)
