"""Peaks of 2D belief maps: non-maximum suppression, sub-cell refinement, spread, bilinear sampling.

Maps are indexed (row y, column x) in output cells. Cell (x, y) covers input pixel
(x + 0.5) * stride - 0.5 at its centre (the pixel-centre convention of docs/conventions.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.ndimage import map_coordinates, maximum_filter

__all__ = ["Peak", "find_peaks", "sample_bilinear", "cell_to_pixel", "pixel_to_cell", "ideal_blob_covariance"]

WINDOW = 2
"""Half-size of the refinement window, cells (a 5x5 window)."""


@dataclass(frozen=True)
class Peak:
    """A refined peak: sub-cell position (x, y), value, and the blob's second moments (cells^2)."""

    x: float
    y: float
    value: float
    moments: np.ndarray


def cell_to_pixel(cell: np.ndarray | float, stride: int) -> np.ndarray | float:
    """Output-cell coordinate to input-pixel coordinate (pixel centres at integers)."""
    return (np.asarray(cell) + 0.5) * stride - 0.5


def pixel_to_cell(pixel: np.ndarray | float, stride: int) -> np.ndarray | float:
    """Input-pixel coordinate to output-cell coordinate."""
    return (np.asarray(pixel) + 0.5) / stride - 0.5


def _centroid(belief: np.ndarray, iy: int, ix: int) -> tuple[float, float, np.ndarray]:
    h, w = belief.shape
    y0, y1 = max(0, iy - WINDOW), min(h, iy + WINDOW + 1)
    x0, x1 = max(0, ix - WINDOW), min(w, ix + WINDOW + 1)
    patch = np.clip(belief[y0:y1, x0:x1].astype(np.float64), 0.0, None)
    # Only the upper half of the blob: it keeps neighbouring instances and background out.
    patch = np.where(patch >= 0.5 * belief[iy, ix], patch, 0.0)
    ys, xs = np.mgrid[y0:y1, x0:x1]
    total = float(patch.sum())
    if total <= 0.0:
        return float(ix), float(iy), np.eye(2) * 0.25
    mx = float((patch * xs).sum() / total)
    my = float((patch * ys).sum() / total)
    dx, dy = xs - mx, ys - my
    m = (
        np.array(
            [
                [(patch * dx * dx).sum(), (patch * dx * dy).sum()],
                [(patch * dx * dy).sum(), (patch * dy * dy).sum()],
            ]
        )
        / total
    )
    return mx, my, m


# Design matrix of a quadratic in (dx, dy) over the 3x3 neighbourhood: [1, x, y, x^2, x y, y^2].
_DX, _DY = np.meshgrid([-1.0, 0.0, 1.0], [-1.0, 0.0, 1.0])
_A = np.stack(
    [np.ones(9), _DX.ravel(), _DY.ravel(), _DX.ravel() ** 2, (_DX * _DY).ravel(), _DY.ravel() ** 2], axis=1
)
_A_PINV = np.linalg.pinv(_A)


def _refine(belief: np.ndarray, iy: int, ix: int) -> tuple[float, float, np.ndarray]:
    """Sub-cell peak and spread from a quadratic fit of the log belief on the 3x3 neighbourhood.

    A Gaussian blob has a quadratic log, so the fit recovers its mean and covariance exactly:
    log f = c - (x - mu)^T S^-1 (x - mu) / 2 gives Hessian -S^-1. Where the fit is not a maximum
    (a flat or noisy patch) or the peak touches the border, a weighted centroid is used instead.
    """
    h, w = belief.shape
    if 1 <= iy < h - 1 and 1 <= ix < w - 1:
        patch = np.clip(belief[iy - 1 : iy + 2, ix - 1 : ix + 2].astype(np.float64), 1e-6, None)
        c = _A_PINV @ np.log(patch).ravel()
        H = np.array([[2 * c[3], c[4]], [c[4], 2 * c[5]]])
        g = c[1:3]
        if np.all(np.linalg.eigvalsh(H) < -1e-6):
            cov = -np.linalg.inv(H)
            offset = cov @ g
            if np.all(np.abs(offset) <= 1.0):
                return ix + float(offset[0]), iy + float(offset[1]), cov
    return _centroid(belief, iy, ix)


def find_peaks(
    belief: np.ndarray, *, threshold: float = 0.1, max_peaks: int = 16, nms_cells: int = 2
) -> list[Peak]:
    """Local maxima above ``threshold``, strongest first, at least ``nms_cells`` apart.

    Args:
        belief: (h, w) belief map.
        threshold: minimum peak value.
        max_peaks: at most this many peaks.
        nms_cells: suppression radius in cells.

    Returns:
        Peaks with sub-cell positions (weighted centroid of the upper half of the blob in a 5x5 window)
        and second moments.
    """
    b = np.nan_to_num(np.asarray(belief, dtype=np.float64), nan=0.0, posinf=1.0, neginf=0.0)
    if b.ndim != 2:
        raise ValueError(f"belief: expected a (h, w) map, found shape {b.shape}")
    local_max = (b == maximum_filter(b, size=2 * nms_cells + 1, mode="constant", cval=-np.inf)) & (
        b > threshold
    )
    ys, xs = np.nonzero(local_max)
    order = np.argsort(-b[ys, xs], kind="stable")
    peaks: list[Peak] = []
    for i in order:
        # Greedy suppression: plateaus (a blob centred between cells) give several equal maxima.
        if any(max(abs(int(xs[i]) - round(p.x)), abs(int(ys[i]) - round(p.y))) <= nms_cells for p in peaks):
            continue
        mx, my, m = _refine(b, int(ys[i]), int(xs[i]))
        peaks.append(Peak(mx, my, float(b[ys[i], xs[i]]), m))
        if len(peaks) >= max_peaks:
            break
    return peaks


def sample_bilinear(volume: np.ndarray, x: float, y: float) -> np.ndarray:
    """Bilinear sample of a (C, h, w) volume (or (h, w) map) at sub-cell (x, y), clamped to the border."""
    v = np.asarray(volume, dtype=np.float64)
    squeeze = v.ndim == 2
    if squeeze:
        v = v[None]
    c, h, w = v.shape
    x = float(np.clip(x, 0.0, w - 1.0))
    y = float(np.clip(y, 0.0, h - 1.0))
    x0, y0 = int(np.floor(x)), int(np.floor(y))
    x1, y1 = min(x0 + 1, w - 1), min(y0 + 1, h - 1)
    fx, fy = x - x0, y - y0
    out = (
        v[:, y0, x0] * (1 - fx) * (1 - fy)
        + v[:, y0, x1] * fx * (1 - fy)
        + v[:, y1, x0] * (1 - fx) * fy
        + v[:, y1, x1] * fx * fy
    )
    return out[0] if squeeze else out


def polar_profile(
    belief: np.ndarray, x: float, y: float, radii: np.ndarray, n_angles: int = 32
) -> np.ndarray:
    """Median over angles of ``belief`` sampled on circles of the given radii (cells) around (x, y)."""
    th = np.linspace(0.0, 2.0 * np.pi, n_angles, endpoint=False)
    rr, tt = np.meshgrid(radii, th, indexing="ij")
    coords = np.stack([y + rr * np.sin(tt), x + rr * np.cos(tt)])
    vals = map_coordinates(
        np.asarray(belief, dtype=np.float64), coords.reshape(2, -1), order=1, mode="constant", cval=0.0
    )
    return np.median(vals.reshape(rr.shape), axis=1)


@lru_cache(maxsize=32)
def ideal_blob_covariance(sigma_cells: float, frac_x: float = 0.0, frac_y: float = 0.0) -> np.ndarray:
    """Second moments that :func:`find_peaks` measures on a perfect target blob of ``sigma_cells``.

    Subtracting them from a measured blob leaves the part of its spread that is uncertainty, not the
    fixed width of the training targets.
    """
    n = 2 * WINDOW + 9
    ys, xs = np.mgrid[0:n, 0:n].astype(np.float64)
    c = n // 2
    blob = np.exp(-((xs - c - frac_x) ** 2 + (ys - c - frac_y) ** 2) / (2.0 * sigma_cells**2))
    _, _, m = _refine(blob, c, c)
    return m
