"""Belief-map training targets at the network's output stride (DESIGN section 5, paper III-B).

Pure numpy, vectorised over instances and output cells; no torch.

Coordinates. Input pixels follow OpenCV (the centre of the top-left pixel is (0, 0)). Output cell (i, j)
(row i, column j) covers input pixels [j s, (j + 1) s) x [i s, (i + 1) s) for stride s, so its centre is
the input point (j s + (s - 1) / 2, i s + (s - 1) / 2), and an input point (u, v) has the output cell
coordinates ((u + 0.5) / s - 0.5, (v + 0.5) / s - 0.5) (:func:`to_output_cells`). Every map below is
evaluated at integer cell coordinates, so a blob at (u, v) peaks at the cell nearest to that point.

Maps for one object (channel layout of docs/dev/team-contracts.md; :func:`kosnet_targets`):

- ``keypoints`` (K, h, w): a Gaussian of ``keypoint_sigma_cells`` (1.0 output cell, i.e. 8 input pixels at
  stride 8) at each projected keypoint, peak 1, max over instances. K = 2 (centre, north) or 7 (plus the
  +x, -x, +y, -y, -z box crossings).
- ``links`` (2 (K - 1), h, w): for each non-centre keypoint, the (x, y) unit vector from the keypoint
  towards the centre, in the cells within ``link_band_cells`` (1.0) of the segment keypoint-centre
  (DOPE-style affinity fields); where segments of two instances overlap, the nearer one wins; zero
  elsewhere (and zero when the keypoint projects onto the centre).
- ``circle`` (1, h, w): a ring of radius ``radius_px / s`` cells around the centre, Gaussian in the
  radial distance with ``circle_sigma_cells`` (0.75), peak 1, max over instances.
- ``elevation`` (36, h, w), ``azimuth`` (72, h, w), ``inplane_x`` (72, h, w): V[k, y, x] = G_c(y, x) g(k),
  G_c the instance's centre Gaussian and g = :func:`~kosnet.geometry.gaussian_histogram` of the true angle
  with the label's standard deviation floored at half a bin (2.5 deg), maximum 1; max over instances. A
  spread at the uniform cap (span / sqrt(12): a declared continuous symmetry, an undefined angle) gives
  g = 1 everywhere.

DOPE (:func:`dope_targets`): ``beliefs`` (9, h, w), Gaussians at the 8 cuboid corners (team-contracts
order) and the cuboid centroid; ``affinities`` (16, h, w), the link field from each corner to the centroid.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from kosnet.errors import KosnetError, field_error
from kosnet.geometry.bins import AZIMUTH_BINS, ELEVATION_BINS, INPLANE_BINS, AngleBins, gaussian_histogram
from kosnet.geometry.camera import CameraIntrinsics
from kosnet.geometry.kos import KOSParams, kos_from_pose

__all__ = [
    "ARCH_KEYPOINTS",
    "SPIKE_STD_RAD",
    "UNIFORM_STD_RAD",
    "TargetConfig",
    "InstanceTarget",
    "to_output_cells",
    "output_shape",
    "keypoint_maps",
    "link_fields",
    "circle_map",
    "angle_volume",
    "label_stds",
    "uniform_std",
    "kosnet_targets",
    "dope_targets",
]

ARCH_KEYPOINTS = {"kosnet-kp2": 2, "kosnet-kp7": 7, "dope": 9}
"""Keypoints per object of each architecture (DOPE: 8 cuboid corners and the centroid)."""

SPIKE_STD_RAD = math.radians(3.0)
"""The constant angle standard deviation of "spike mode" (paper IV-D)."""

UNIFORM_STD_RAD = 1.0e3
"""A standard deviation that stands for "undetermined" (a flat histogram); any spread at or above
:func:`uniform_std` of the angle's bins (the cap of ``kosnet.uncertainty.angle_stds``) is flat too."""


@dataclass(frozen=True)
class TargetConfig:
    """Target geometry. Distances are in output cells (one cell = ``stride`` input pixels).

    Attributes:
        stride: output stride of the network (8).
        keypoint_sigma_cells: standard deviation of keypoint (and DOPE belief) Gaussians.
        link_band_cells: half-width of the band around a keypoint-centre segment that holds link vectors.
        circle_sigma_cells: radial standard deviation of the bounding-circle ring.
        min_std_bins: floor of an angle's standard deviation, in bins (0.5: half a bin, 2.5 deg).
        elevation_bins, azimuth_bins, inplane_bins: the angle bins (36, 72, 72 by default).
    """

    stride: int = 8
    keypoint_sigma_cells: float = 1.0
    link_band_cells: float = 1.0
    circle_sigma_cells: float = 0.75
    min_std_bins: float = 0.5
    elevation_bins: AngleBins = field(default=ELEVATION_BINS)
    azimuth_bins: AngleBins = field(default=AZIMUTH_BINS)
    inplane_bins: AngleBins = field(default=INPLANE_BINS)

    def __post_init__(self) -> None:
        if int(self.stride) != self.stride or self.stride < 1:
            raise field_error(KosnetError, "stride", "a positive integer", self.stride)
        for name in ("keypoint_sigma_cells", "link_band_cells", "circle_sigma_cells", "min_std_bins"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise field_error(KosnetError, name, "a positive number", v)


def label_stds(
    angle_stds: Mapping[str, Any] | None,
    uncertainty: str,
    *,
    obj: Any = None,
    cam_from_obj: np.ndarray | None = None,
) -> dict[str, float]:
    """The standard deviations (radians) of the three target angles.

    Args:
        angle_stds: a finite-difference label (``kosnet.uncertainty.angle_stds``: keys ``azimuth``,
            ``elevation``, ``inplane_x``, symmetry applied); required when ``uncertainty == "fd"``.
        uncertainty: ``"fd"`` (the label) or ``"spike"`` (3 deg, paper IV-D, from
            ``kosnet.uncertainty.spike_stds``: a declared continuous symmetry about z and the angles that
            are undefined at ``cam_from_obj`` get the uniform cap, as in FD labels).
        obj, cam_from_obj: spike mode: the object and its pose.

    Returns:
        ``{"elevation", "azimuth", "inplane_x"}`` in radians. A spread at the uniform cap (the standard
        deviation of a uniform angle over its range) gives a flat histogram.
    """
    if uncertainty == "spike":
        from kosnet.uncertainty import spike_stds

        angle_stds = spike_stds(obj, cam_from_obj)
    elif uncertainty != "fd":
        raise field_error(KosnetError, "uncertainty", "'fd' or 'spike'", uncertainty)
    if angle_stds is None:
        raise KosnetError(
            "uncertainty: expected finite-difference labels (scene_kos.json angle_stds) for 'fd', found "
            "none; use uncertainty='spike' for datasets without KOS labels",
            field="uncertainty",
        )
    out = {}
    for key in ("elevation", "azimuth", "inplane_x"):
        v = float(angle_stds[key])
        out[key] = v if math.isfinite(v) and v > 0 else UNIFORM_STD_RAD
    return out


def uniform_std(bins: AngleBins) -> float:
    """The standard deviation of a uniform angle over the bins' range: span / sqrt(12)."""
    return bins.span / math.sqrt(12.0)


@dataclass(frozen=True)
class InstanceTarget:
    """What the targets need of one instance, in the (network input) image.

    Attributes:
        keypoints_px: (K, 2) projected keypoints, row 0 the centre; NaN rows are behind the camera.
        radius_px: bounding-circle radius in pixels.
        elevation, azimuth, inplane_x: the KOS angles (radians).
        stds: standard deviations of those angles (radians), see :func:`label_stds`.
        cuboid_px: (9, 2) the 8 cuboid corners and the cuboid centroid (DOPE), or None.
    """

    keypoints_px: np.ndarray
    radius_px: float
    elevation: float
    azimuth: float
    inplane_x: float
    stds: Mapping[str, float]
    cuboid_px: np.ndarray | None = None

    @classmethod
    def from_pose(
        cls,
        cam_from_obj: np.ndarray,
        camera: CameraIntrinsics,
        obj: Any,
        *,
        keypoint_count: int = 2,
        stds: Mapping[str, float] | None = None,
        kos: KOSParams | None = None,
    ) -> InstanceTarget:
        """Project an object at ``cam_from_obj`` (metres) through ``camera``.

        Raises:
            GeometryError: the pose has no KOS form (object behind the camera or around it).
        """
        kos = kos_from_pose(cam_from_obj, camera, obj) if kos is None else kos
        count = 2 if keypoint_count == 9 else keypoint_count
        kp = _project(obj.keypoints(count), cam_from_obj, camera)
        corners = np.asarray(obj.cuboid_corners(), dtype=np.float64)
        cuboid = _project(np.vstack([corners, corners.mean(axis=0)]), cam_from_obj, camera)
        stds = (
            dict(stds) if stds is not None else label_stds(None, "spike", obj=obj, cam_from_obj=cam_from_obj)
        )
        return cls(
            kp,
            float(kos.radius_px),
            float(kos.elevation),
            float(kos.azimuth),
            float(kos.inplane_x),
            stds,
            cuboid,
        )


def _project(points_obj: np.ndarray, cam_from_obj: np.ndarray, camera: CameraIntrinsics) -> np.ndarray:
    p = np.asarray(points_obj, dtype=np.float64) @ cam_from_obj[:3, :3].T + cam_from_obj[:3, 3]
    out = np.full((len(p), 2), np.nan)
    front = p[:, 2] > 1e-6
    out[front] = camera.project(p[front])
    return out


# ------------------------------------------------------------------------------------------ grids
def to_output_cells(uv_px: np.ndarray, stride: int) -> np.ndarray:
    """Input pixel coordinates (..., 2) to output cell coordinates: (u + 0.5) / stride - 0.5."""
    return (np.asarray(uv_px, dtype=np.float64) + 0.5) / float(stride) - 0.5


def output_shape(input_hw: tuple[int, int], stride: int) -> tuple[int, int]:
    """(h, w) of the output maps of an (H, W) input: H / stride, W / stride (must divide)."""
    H, W = input_hw
    if H % stride or W % stride:
        raise field_error(KosnetError, "input_size", f"multiples of the stride {stride}", (W, H))
    return H // stride, W // stride


def _as_points(points_px: np.ndarray) -> np.ndarray:
    p = np.asarray(points_px, dtype=np.float64)
    if p.ndim == 2:
        p = p[None]
    if p.ndim != 3 or p.shape[-1] != 2:
        raise field_error(KosnetError, "points_px", "an (N, K, 2) array", p.shape)
    return p


def _gaussians(points_px: np.ndarray, out_hw: tuple[int, int], stride: int, sigma: float) -> np.ndarray:
    """(N, K, h, w) separable Gaussians, peak 1 at each point; NaN points give zeros."""
    h, w = out_hw
    c = to_output_cells(points_px, stride)  # (N, K, 2)
    xs = np.arange(w, dtype=np.float64)
    ys = np.arange(h, dtype=np.float64)
    gx = np.exp(-0.5 * ((xs[None, None, :] - c[..., 0:1]) / sigma) ** 2)  # (N, K, w)
    gy = np.exp(-0.5 * ((ys[None, None, :] - c[..., 1:2]) / sigma) ** 2)  # (N, K, h)
    g = gy[..., :, None] * gx[..., None, :]
    return np.nan_to_num(g, nan=0.0)


def keypoint_maps(
    points_px: np.ndarray, out_hw: tuple[int, int], config: TargetConfig = TargetConfig()
) -> np.ndarray:
    """Keypoint belief maps.

    Args:
        points_px: (N, K, 2) input-pixel keypoints of N instances (NaN rows are skipped).
        out_hw: (h, w) output size.

    Returns:
        (K, h, w) float32, peak 1 at each keypoint, max over instances.
    """
    p = _as_points(points_px)
    if p.shape[0] == 0:
        return np.zeros((p.shape[1], *out_hw), dtype=np.float32)
    return _gaussians(p, out_hw, config.stride, config.keypoint_sigma_cells).max(axis=0).astype(np.float32)


def link_fields(
    points_px: np.ndarray,
    out_hw: tuple[int, int],
    config: TargetConfig = TargetConfig(),
    *,
    target_index: int = 0,
) -> np.ndarray:
    """Unit vectors from each keypoint towards keypoint ``target_index`` near their segment.

    Args:
        points_px: (N, K, 2) input-pixel keypoints; ``target_index`` is the centre (0; DOPE: the centroid, 8).
        out_hw: (h, w).

    Returns:
        (2 (K - 1), h, w) float32: for each keypoint other than the target, in order, (x, y) channels.
    """
    p = _as_points(points_px)
    N, K = p.shape[:2]
    h, w = out_hw
    others = [k for k in range(K) if k != target_index]
    out = np.zeros((len(others), 2, h, w), dtype=np.float32)
    if N == 0 or not others:
        return out.reshape(-1, h, w)
    c = to_output_cells(p, config.stride)
    a = c[:, others, :]  # (N, M, 2) keypoints
    b = c[:, target_index : target_index + 1, :]  # (N, 1, 2) centre
    ab = b - a
    length = np.linalg.norm(ab, axis=-1)  # (N, M)
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    P = np.stack([xs, ys], axis=-1)  # (h, w, 2)
    ap = P[None, None] - a[:, :, None, None, :]  # (N, M, h, w, 2)
    denom = np.maximum(length**2, 1e-12)[:, :, None, None]
    t = np.clip((ap * ab[:, :, None, None, :]).sum(-1) / denom, 0.0, 1.0)
    closest = a[:, :, None, None, :] + t[..., None] * ab[:, :, None, None, :]
    dist = np.linalg.norm(P[None, None] - closest, axis=-1)  # (N, M, h, w)
    dist = np.where(np.isnan(dist), np.inf, dist)
    nearest = np.argmin(dist, axis=0)  # (M, h, w)
    dmin = np.take_along_axis(dist, nearest[None], axis=0)[0]
    with np.errstate(invalid="ignore", divide="ignore"):
        unit = np.where(length[..., None] > 1e-6, ab / length[..., None], 0.0)  # (N, M, 2)
    unit = np.nan_to_num(unit, nan=0.0)
    m_idx = np.arange(len(others))[:, None, None]
    vec = unit[nearest, m_idx]  # (M, h, w, 2)
    inside = dmin <= config.link_band_cells
    out[:, 0] = np.where(inside, vec[..., 0], 0.0)
    out[:, 1] = np.where(inside, vec[..., 1], 0.0)
    return out.reshape(-1, h, w)


def circle_map(
    center_px: np.ndarray,
    radius_px: np.ndarray,
    out_hw: tuple[int, int],
    config: TargetConfig = TargetConfig(),
) -> np.ndarray:
    """Bounding-circle rings.

    Args:
        center_px: (N, 2) centres, input pixels.
        radius_px: (N,) radii, input pixels.

    Returns:
        (h, w) float32: exp(-(|p - c| - r / stride)^2 / (2 sigma^2)), max over instances.
    """
    h, w = out_hw
    c = to_output_cells(np.asarray(center_px, dtype=np.float64).reshape(-1, 2), config.stride)
    r = np.asarray(radius_px, dtype=np.float64).reshape(-1) / config.stride
    if len(c) == 0:
        return np.zeros(out_hw, dtype=np.float32)
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    d = np.hypot(xs[None] - c[:, 0, None, None], ys[None] - c[:, 1, None, None])
    ring = np.exp(-0.5 * ((d - r[:, None, None]) / config.circle_sigma_cells) ** 2)
    return np.nan_to_num(ring, nan=0.0).max(axis=0).astype(np.float32)


def angle_volume(center_maps: np.ndarray, histograms: np.ndarray) -> np.ndarray:
    """V[k, y, x] = max_n G_n(y, x) g_n(k).

    Args:
        center_maps: (N, h, w) each instance's centre Gaussian.
        histograms: (N, B) each instance's angle histogram (max 1).

    Returns:
        (B, h, w) float32.
    """
    G = np.asarray(center_maps, dtype=np.float64)
    g = np.asarray(histograms, dtype=np.float64)
    if G.shape[0] == 0:
        return np.zeros((g.shape[-1] if g.ndim == 2 else 0, *G.shape[1:]), dtype=np.float32)
    return (g[:, :, None, None] * G[:, None]).max(axis=0).astype(np.float32)


def _histograms(instances: Sequence[InstanceTarget], config: TargetConfig) -> dict[str, np.ndarray]:
    out = {}
    for key, bins in (
        ("elevation", config.elevation_bins),
        ("azimuth", config.azimuth_bins),
        ("inplane_x", config.inplane_bins),
    ):
        floor = config.min_std_bins * bins.width
        flat = uniform_std(bins) * (1.0 - 1e-6)
        out[key] = np.array(
            [
                np.ones(bins.count)
                if float(t.stds[key]) >= flat
                else gaussian_histogram(bins, getattr(t, key), float(t.stds[key]), min_std_rad=floor)
                for t in instances
            ]
        ).reshape(len(instances), bins.count)
    return out


def kosnet_targets(
    instances: Sequence[InstanceTarget],
    out_hw: tuple[int, int],
    keypoint_count: int = 2,
    config: TargetConfig = TargetConfig(),
) -> dict[str, np.ndarray]:
    """All KOSNet targets of one object (all its instances in the image).

    Args:
        instances: the object's instances (keypoints of ``keypoint_count`` rows).
        out_hw: (h, w) output size.
        keypoint_count: 2 (KP2) or 7 (KP7).

    Returns:
        float32 maps ``keypoints`` (K, h, w), ``links`` (2 (K - 1), h, w), ``circle`` (1, h, w),
        ``elevation`` (36, h, w), ``azimuth`` (72, h, w), ``inplane_x`` (72, h, w).
    """
    K = keypoint_count
    h, w = out_hw
    pts = np.array([t.keypoints_px[:K] for t in instances], dtype=np.float64).reshape(len(instances), K, 2)
    out = {
        "keypoints": keypoint_maps(pts, out_hw, config),
        "links": link_fields(pts, out_hw, config, target_index=0),
    }
    centers = pts[:, 0, :]
    radii = np.array([t.radius_px for t in instances], dtype=np.float64)
    out["circle"] = circle_map(centers, radii, out_hw, config)[None]
    G = _gaussians(centers[:, None, :], out_hw, config.stride, config.keypoint_sigma_cells)[:, 0]
    for key, hists in _histograms(instances, config).items():
        out[key] = angle_volume(G, hists) if len(instances) else np.zeros((hists.shape[1], h, w), np.float32)
    return out


def dope_targets(
    instances: Sequence[InstanceTarget], out_hw: tuple[int, int], config: TargetConfig = TargetConfig()
) -> dict[str, np.ndarray]:
    """DOPE targets of one object: ``beliefs`` (9, h, w) and ``affinities`` (16, h, w), float32."""
    cub = [t.cuboid_px for t in instances]
    if any(c is None for c in cub):
        raise KosnetError("dope_targets: expected instances with cuboid_px", field="cuboid_px")
    pts = np.array(cub, dtype=np.float64).reshape(len(instances), 9, 2)
    return {
        "beliefs": keypoint_maps(pts, out_hw, config),
        "affinities": link_fields(pts, out_hw, config, target_index=8),
    }
