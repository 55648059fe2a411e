"""Angle bins and smooth log-densities over them.

Elevation: 36 bins over [-90, 90] deg, bin k centred at -87.5 + 5k deg (not circular).
Azimuth and in-plane: 72 bins over [0, 360) deg, bin k centred at 2.5 + 5k deg (circular).
Counts are configurable; a histogram's length sets its bin count.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.interpolate import CubicSpline

from kosnet.errors import KosnetError, field_error

__all__ = [
    "AngleBins",
    "ELEVATION_BINS",
    "AZIMUTH_BINS",
    "INPLANE_BINS",
    "elevation_bins",
    "circular_bins",
    "gaussian_histogram",
    "LogDensity",
    "wrap_to_pi",
    "DENSITY_FLOOR",
]

DENSITY_FLOOR = 1e-3
"""Default floor of a histogram's density, relative to its mean density (1 / range).

It bounds the negative log-likelihood of any angle (an angle the network calls impossible costs at
most -log(1e-3) ~ 6.9 nats more than an average one), which keeps a wrong histogram from dominating a
fusion, and it keeps log densities finite."""


def wrap_to_pi(angle: np.ndarray | float) -> np.ndarray | float:
    """Wrap angles to [-pi, pi)."""
    return (np.asarray(angle) + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True)
class AngleBins:
    """Uniform bins over [lo_rad, hi_rad); circular bins wrap around.

    Attributes:
        count: number of bins.
        lo_rad, hi_rad: range in radians.
        circular: whether hi wraps onto lo (azimuth, in-plane) or not (elevation).
    """

    count: int
    lo_rad: float
    hi_rad: float
    circular: bool

    def __post_init__(self) -> None:
        if int(self.count) != self.count or self.count < 2:
            raise field_error(KosnetError, "bins.count", "an integer >= 2", self.count)
        if not self.hi_rad > self.lo_rad:
            raise field_error(KosnetError, "bins.hi_rad", f"> lo_rad = {self.lo_rad}", self.hi_rad)

    @property
    def span(self) -> float:
        """hi - lo in radians."""
        return self.hi_rad - self.lo_rad

    @property
    def width(self) -> float:
        """Bin width in radians."""
        return self.span / self.count

    @cached_property
    def centers(self) -> np.ndarray:
        """(count,) bin centres in radians."""
        return self.lo_rad + (np.arange(self.count) + 0.5) * self.width

    def wrap(self, value: np.ndarray | float) -> np.ndarray | float:
        """Circular: wrap into [lo, hi). Not circular: clip into [lo, hi]."""
        x = np.asarray(value, dtype=np.float64)
        if self.circular:
            out = self.lo_rad + np.mod(x - self.lo_rad, self.span)
            out = np.where(out >= self.hi_rad, self.lo_rad, out)
        else:
            out = np.clip(x, self.lo_rad, self.hi_rad)
        return out if out.ndim else float(out)

    def index(self, value: np.ndarray | float) -> np.ndarray | int:
        """The bin containing each value (wrapped or clipped into range)."""
        x = np.asarray(self.wrap(value))
        k = np.floor((x - self.lo_rad) / self.width).astype(np.int64)
        k = np.mod(k, self.count) if self.circular else np.clip(k, 0, self.count - 1)
        return k if k.ndim else int(k)

    def delta(self, a: np.ndarray | float, b: np.ndarray | float) -> np.ndarray:
        """a - b, wrapped to [-span/2, span/2) when circular (a half turn comes out as -span/2)."""
        diff = np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)
        if self.circular:
            diff = (diff + self.span / 2.0) % self.span - self.span / 2.0
        return diff

    def with_count(self, count: int) -> AngleBins:
        """The same range with another bin count."""
        return AngleBins(count, self.lo_rad, self.hi_rad, self.circular)


def elevation_bins(count: int = 36) -> AngleBins:
    """Elevation bins over [-pi/2, pi/2] (not circular)."""
    return AngleBins(count, -math.pi / 2.0, math.pi / 2.0, False)


def circular_bins(count: int = 72) -> AngleBins:
    """Azimuth / in-plane bins over [0, 2 pi) (circular)."""
    return AngleBins(count, 0.0, 2.0 * math.pi, True)


ELEVATION_BINS = elevation_bins(36)
AZIMUTH_BINS = circular_bins(72)
INPLANE_BINS = circular_bins(72)


def gaussian_histogram(
    bins: AngleBins, mean_rad: float, std_rad: float, *, min_std_rad: float = 0.0
) -> np.ndarray:
    """A Gaussian over the bin centres (wrapped when circular), scaled so that its maximum is 1.

    Args:
        bins: the bins.
        mean_rad: the mean angle.
        std_rad: standard deviation; floored at ``min_std_rad`` (targets use half a bin).

    Returns:
        (count,) float64 in (0, 1]. A huge std gives a flat histogram of ones.
    """
    std = max(float(std_rad), float(min_std_rad))
    if not math.isfinite(std) or std <= 0.0:
        raise field_error(KosnetError, "std_rad", "a positive standard deviation", std_rad)
    if not math.isfinite(float(mean_rad)):
        raise field_error(KosnetError, "mean_rad", "a finite angle", mean_rad)
    if bins.circular:
        # Sum the nearest wraps so that very wide Gaussians stay smooth across the seam.
        diff = bins.delta(bins.centers, mean_rad)
        g = sum(np.exp(-0.5 * ((diff + k * bins.span) / std) ** 2) for k in (-1, 0, 1))
    else:
        g = np.exp(-0.5 * ((bins.centers - mean_rad) / std) ** 2)
    peak = float(np.max(g))
    if peak <= 0.0:
        # Narrow Gaussian far from every centre (only possible for a non-circular mean out of range).
        g = np.zeros(bins.count)
        g[bins.index(mean_rad)] = 1.0
        return g
    return np.asarray(g / peak)


class LogDensity:
    """A C1-smooth log-density over an angle, interpolated from a histogram.

    The histogram (any non-negative scale) is normalised to a density per radian, floored at
    ``floor`` times the mean density, and its logarithm is interpolated with a cubic spline through the
    bin centres: periodic for circular bins; otherwise through the data mirrored about both range ends
    (so that the slope at -90 and +90 deg is zero).
    The result is renormalised so that exp(log_density) integrates to 1 over the range. Never linear:
    a piecewise-linear log-density has kinks at the bin centres, which make Gauss-Newton covariances
    overconfident (PITFALLS).

    Args:
        hist: (count,) non-negative, finite, not all zero.
        bins: bins whose count equals ``len(hist)``.
        floor: minimum density relative to the mean density.
    """

    def __init__(self, hist: np.ndarray, bins: AngleBins, floor: float = DENSITY_FLOOR) -> None:
        h = np.asarray(hist, dtype=np.float64).reshape(-1)
        if h.shape[0] != bins.count:
            raise field_error(KosnetError, "hist", f"{bins.count} values", h.shape[0])
        if not np.all(np.isfinite(h)) or np.any(h < 0.0) or float(h.sum()) <= 0.0:
            raise field_error(KosnetError, "hist", "finite, non-negative values, not all zero", h.tolist())
        self.bins = bins
        density = h / (h.sum() * bins.width)
        mean_density = 1.0 / bins.span
        log_p = np.log(np.maximum(density, floor * mean_density))
        x = bins.centers
        if bins.circular:
            self._spline = CubicSpline(
                np.append(x, x[0] + bins.span), np.append(log_p, log_p[0]), bc_type="periodic"
            )
        else:
            # Mirror the data about both range ends: the interpolant is then even about -90 and +90 deg,
            # so its slope there is zero. A natural spline keeps a slope at the ends, which puts spurious
            # maxima on the poles of a flat-ish histogram and a cone-shaped cost at them.
            xm = np.concatenate([2 * bins.lo_rad - x[::-1], x, 2 * bins.hi_rad - x[::-1]])
            ym = np.concatenate([log_p[::-1], log_p, log_p[::-1]])
            self._spline = CubicSpline(xm, ym, bc_type="natural")
        # Renormalise exp(spline) over the full range (Simpson on a fine grid).
        grid = np.linspace(bins.lo_rad, bins.hi_rad, 16 * bins.count + 1)
        vals = np.exp(self._spline(self._fold(grid)))
        dx = grid[1] - grid[0]
        integral = dx / 3.0 * (vals[0] + vals[-1] + 4.0 * vals[1:-1:2].sum() + 2.0 * vals[2:-1:2].sum())
        self._log_norm = math.log(integral)
        self._deriv = self._spline.derivative()

    def _fold(self, x: np.ndarray) -> np.ndarray:
        b = self.bins
        if b.circular:
            # Fold into the spline's domain [c0, c0 + span).
            c0 = b.centers[0]
            return c0 + np.mod(x - c0, b.span)
        return np.clip(x, b.lo_rad, b.hi_rad)

    def value(self, angle: np.ndarray | float) -> np.ndarray:
        """log p(angle), nats per radian; vectorised."""
        x = self._fold(np.asarray(angle, dtype=np.float64))
        return self._spline(x) - self._log_norm

    def derivative(self, angle: np.ndarray | float) -> np.ndarray:
        """d log p / d angle (zero outside the range for non-circular bins, where the angle is clipped)."""
        a = np.asarray(angle, dtype=np.float64)
        d = self._deriv(self._fold(a))
        if not self.bins.circular:
            d = np.where((a < self.bins.lo_rad) | (a > self.bins.hi_rad), 0.0, d)
        return d

    def value_and_derivative(self, angle: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """(log p, d log p / d angle)."""
        return self.value(angle), self.derivative(angle)

    @cached_property
    def peak(self) -> tuple[float, float]:
        """(angle, log p) of the exact global maximum of the interpolant (not a grid maximum)."""
        b = self.bins
        candidates = list(self._deriv.roots(extrapolate=False))
        if b.circular:
            candidates = [c for c in candidates if math.isfinite(c)]
        else:
            candidates = [c for c in candidates if b.lo_rad <= c <= b.hi_rad] + [b.lo_rad, b.hi_rad]
        candidates += list(b.centers)
        xs = np.asarray(candidates, dtype=np.float64)
        vals = self.value(xs)
        k = int(np.argmax(vals))
        return float(b.wrap(xs[k])), float(vals[k])

    def modes(self, max_modes: int = 4, min_separation_rad: float | None = None) -> list[float]:
        """Local maxima of the interpolant, best first (for multi-hypothesis initialisation)."""
        b = self.bins
        roots = self._deriv.roots(extrapolate=False)
        xs = np.asarray([c for c in roots if math.isfinite(c)], dtype=np.float64)
        if xs.size:
            second = self._spline.derivative(2)(xs)
            xs = xs[second < 0.0]
        if not b.circular:
            xs = np.concatenate([xs[(xs >= b.lo_rad) & (xs <= b.hi_rad)], [b.lo_rad, b.hi_rad]])
        if xs.size == 0:
            return [self.peak[0]]
        order = np.argsort(-self.value(xs))
        sep = b.width if min_separation_rad is None else min_separation_rad
        out: list[float] = []
        for i in order:
            x = float(b.wrap(xs[i]))
            if all(abs(float(b.delta(x, y))) >= sep for y in out):
                out.append(x)
            if len(out) >= max_modes:
                break
        return out
