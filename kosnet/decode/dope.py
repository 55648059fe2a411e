"""The DOPE baseline's decoding: cuboid-corner and centroid beliefs, affinity association, then PnP."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from kosnet.decode.peaks import cell_to_pixel, find_peaks, sample_bilinear
from kosnet.errors import KosnetError, field_error
from kosnet.geometry import CameraIntrinsics
from kosnet.objects import ObjectModel

__all__ = ["DopeDetection", "decode_dope"]


@dataclass(frozen=True)
class DopeDetection:
    """A DOPE pose: ``cam_from_object`` (4x4, metres), the centroid pixel, score and corners used."""

    object: str
    score: float
    cam_from_object: np.ndarray
    center_px: np.ndarray
    n_points: int
    reprojection_error_px: float


def _head(maps: Mapping[str, np.ndarray], head: str, per_object: int, n_obj: int) -> np.ndarray:
    """One DOPE head, checked: present, (per_object * n_obj, h, w) and finite."""
    if head not in maps:
        raise KosnetError(
            f"maps.{head}: expected the head (a DOPE output), found only {sorted(maps)}", field=f"maps.{head}"
        )
    vol = np.asarray(maps[head])
    if vol.ndim != 3 or vol.shape[0] != per_object * n_obj:
        expected = f"(C, h, w) with C = {per_object} x {n_obj} objects"
        raise field_error(KosnetError, f"maps.{head}", expected, f"shape {vol.shape}")
    if not np.all(np.isfinite(vol)):
        raise KosnetError(
            f"maps.{head}: expected finite belief maps, found NaN or infinity", field=f"maps.{head}"
        )
    return vol


def decode_dope(
    maps: Mapping[str, np.ndarray],
    objects: Sequence[ObjectModel],
    camera: CameraIntrinsics,
    *,
    stride: int = 8,
    threshold: float = 0.15,
    corner_threshold: float = 0.05,
    max_detections: int = 8,
) -> list[DopeDetection]:
    """Decode DOPE maps: ``beliefs`` (n_obj*9, h, w: 8 corners then the centroid) and ``affinities``
    (n_obj*16, h, w: per corner the unit vector towards the centroid).

    Each corner peak is assigned to the centroid its affinity vector points at (DOPE's rule: smallest
    angle, within the corner's distance), and every centroid with at least 4 corners gets a pose from
    ``cv2.solvePnP`` on the 8 cuboid corners plus the centroid (EPnP, then iterative refinement).
    """
    beliefs_all = _head(maps, "beliefs", 9, len(objects))
    aff_all = _head(maps, "affinities", 16, len(objects))
    out: list[DopeDetection] = []
    for j, obj in enumerate(objects):
        beliefs = beliefs_all[9 * j : 9 * (j + 1)]
        aff = aff_all[16 * j : 16 * (j + 1)]
        centroids = find_peaks(beliefs[8], threshold=threshold, max_peaks=max_detections)
        if not centroids:
            continue
        cxy = np.array([[c.x, c.y] for c in centroids])
        assigned: list[dict[int, tuple[float, np.ndarray]]] = [{} for _ in centroids]
        for k in range(8):
            # Corners are weaker and more ambiguous than centroids (DOPE itself thresholds them low).
            peaks = find_peaks(
                beliefs[k], threshold=corner_threshold, max_peaks=4 * max_detections, nms_cells=1
            )
            for pk in peaks:
                v = sample_bilinear(aff[2 * k : 2 * k + 2], pk.x, pk.y)
                to_c = cxy - [pk.x, pk.y]
                dist = np.linalg.norm(to_c, axis=1)
                cosang = (to_c @ v) / np.maximum(dist * max(np.linalg.norm(v), 1e-6), 1e-9)
                best = int(np.argmax(cosang))
                if cosang[best] < 0.5 and dist[best] > 1.0:
                    continue
                prev = assigned[best].get(k)
                if prev is None or pk.value > prev[0]:
                    assigned[best][k] = (pk.value, np.array([pk.x, pk.y]))
        corners = obj.cuboid_corners()
        for c, pk, corner_map in zip(cxy, centroids, assigned, strict=True):
            if len(corner_map) < 4:
                continue
            obj_pts = [corners.mean(axis=0)] + [corners[k] for k in sorted(corner_map)]
            img_cells = [c] + [corner_map[k][1] for k in sorted(corner_map)]
            img_pts = cell_to_pixel(np.asarray(img_cells), stride).astype(np.float64)
            obj_arr = np.asarray(obj_pts, dtype=np.float64)
            ok, rvec, tvec = cv2.solvePnP(obj_arr, img_pts, camera.K, None, flags=cv2.SOLVEPNP_EPNP)
            if not ok:
                continue
            ok, rvec, tvec = cv2.solvePnP(
                obj_arr,
                img_pts,
                camera.K,
                None,
                rvec,
                tvec,
                useExtrinsicGuess=True,
                flags=cv2.SOLVEPNP_ITERATIVE,
            )
            if not ok or not np.all(np.isfinite(tvec)) or tvec[2, 0] <= 0:
                continue
            T = np.eye(4)
            T[:3, :3] = cv2.Rodrigues(rvec)[0]
            T[:3, 3] = tvec[:, 0]
            proj, _ = cv2.projectPoints(obj_arr, rvec, tvec, camera.K, None)
            err = float(np.mean(np.linalg.norm(proj[:, 0] - img_pts, axis=1)))
            out.append(DopeDetection(obj.name, float(pk.value), T, img_pts[0], len(obj_pts), err))
    return out
