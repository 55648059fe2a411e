"""Association of detections of the same object across views, by 3D consistency.

Each detection fixes its object's centre in 3D: along the centre pixel's ray, at the distance that
the bounding-circle radius implies (DESIGN section 4), with a covariance that is narrow across the
ray (the centre's pixel noise) and long along it (the radius noise), plus a floor of a quarter of the
object's bounding radius for model error. Detections are clustered greedily, best score first: a
detection joins the nearest cluster (Mahalanobis distance under ``gate``) that has no detection from
its view yet, or starts a new one. Clusters are named by size: ``mug``, ``mug#2``, ...
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

__all__ = ["DetectionRef", "Cluster", "centre_position", "associate", "instance_names", "CHI2_3DOF_999"]

CHI2_3DOF_999 = 16.266
"""99.9% quantile of the chi-square distribution with 3 degrees of freedom."""


@dataclass(frozen=True)
class DetectionRef:
    """One detection and its 3D centre estimate.

    Attributes:
        view: index of the view (input document). index: index of the detection in it.
        score: detection confidence. position: (3,) world centre, metres. covariance: (3, 3), m^2.
    """

    view: int
    index: int
    score: float
    position: np.ndarray
    covariance: np.ndarray


@dataclass
class Cluster:
    """Detections believed to be one physical instance, at most one per view."""

    members: list[DetectionRef] = field(default_factory=list)
    information: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))
    info_vector: np.ndarray = field(default_factory=lambda: np.zeros(3))

    @property
    def views(self) -> set[int]:
        """The views that contribute a detection."""
        return {m.view for m in self.members}

    @property
    def position(self) -> np.ndarray:
        """(3,) information-weighted mean of the members' centres (a triangulation)."""
        return np.linalg.solve(self.information, self.info_vector)

    @property
    def covariance(self) -> np.ndarray:
        """(3, 3) covariance of :attr:`position`."""
        return np.linalg.inv(self.information)

    def add(self, ref: DetectionRef) -> None:
        """Add a member and update the fused centre."""
        info = np.linalg.inv(ref.covariance)
        self.members.append(ref)
        self.information = self.information + info
        self.info_vector = self.info_vector + info @ ref.position


def centre_position(
    center_px: np.ndarray,
    center_cov_px2: np.ndarray,
    radius_px: float,
    radius_std_px: float,
    camera: object,
    world_from_camera: np.ndarray,
    bounding_radius: float,
    floor_fraction: float = 0.25,
) -> tuple[np.ndarray, np.ndarray]:
    """World position (3,) and covariance (3, 3) of an object's centre from one detection.

    The distance is R_s sqrt(1 + (f / radius_px)^2); its standard deviation is |dd/drho| sigma_rho with
    dd/drho = -d f^2 / (rho (rho^2 + f^2)).
    """
    fx, fy, cx, cy = camera.fx, camera.fy, camera.cx, camera.cy  # type: ignore[attr-defined]
    f = math.sqrt(fx * fy)
    ray = np.array([(center_px[0] - cx) / fx, (center_px[1] - cy) / fy, 1.0])
    r = ray / np.linalg.norm(ray)
    rho = float(radius_px)
    d = bounding_radius * math.sqrt(1.0 + (f / rho) ** 2)
    sigma_d = d * f * f * float(radius_std_px) / (rho * (rho * rho + f * f))
    sigma_lat = d * math.sqrt(float(np.max(np.linalg.eigvalsh(center_cov_px2)))) / f
    rr = np.outer(r, r)
    cov_cam = (
        sigma_lat**2 * (np.eye(3) - rr)
        + sigma_d**2 * rr
        + (floor_fraction * bounding_radius) ** 2 * np.eye(3)
    )
    W = np.asarray(world_from_camera, dtype=np.float64)
    return W[:3, :3] @ (d * r) + W[:3, 3], W[:3, :3] @ cov_cam @ W[:3, :3].T


def associate(refs: Sequence[DetectionRef], gate: float = CHI2_3DOF_999) -> list[Cluster]:
    """Cluster detections of one object into instances (greedy, best score first).

    Args:
        refs: the object's detections over all views.
        gate: Mahalanobis-squared threshold for joining a cluster.

    Returns:
        Clusters ordered by number of views (then total score, then first view). ``fusion.fuse``
        names the instances after solving, by their inlier support, not by this order.
    """
    order = sorted(refs, key=lambda d: (-d.score, d.view, d.index))
    clusters: list[Cluster] = []
    for ref in order:
        best, best_d2 = None, gate
        for cl in clusters:
            if ref.view in cl.views:
                continue
            diff = ref.position - cl.position
            S = ref.covariance + cl.covariance
            d2 = float(diff @ np.linalg.solve(S, diff))
            if d2 < best_d2:
                best, best_d2 = cl, d2
        if best is None:
            best = Cluster()
            clusters.append(best)
        best.add(ref)
    for cl in clusters:
        cl.members.sort(key=lambda d: (d.view, d.index))
    clusters.sort(
        key=lambda c: (
            -len(c.members),
            -sum(m.score for m in c.members),
            c.members[0].view,
            c.members[0].index,
        )
    )
    return clusters


def instance_names(name: str, count: int) -> list[str]:
    """``[name, name#2, name#3, ...]``."""
    return [name if i == 0 else f"{name}#{i + 1}" for i in range(count)]
