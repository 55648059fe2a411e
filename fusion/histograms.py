"""Histogram likelihood terms: a C1 log-density over an angle and its square-root residual.

:class:`AngleTerm` holds the interpolant of :class:`kosnet.geometry.bins.LogDensity` (the histogram
normalised to a density per radian, floored, its logarithm interpolated by a cubic spline through the
bin centres, periodic for circular bins, renormalised to integrate to 1 over the range), built from
cached spline matrices and evaluated with plain array indexing (tens of us to build, a few us to
evaluate, against about 0.5 ms for ``LogDensity`` with scipy). For circular bins the two agree to
1e-9 (a test pins it).

Elevation differs on purpose: ``LogDensity`` uses a natural spline, whose slope at +-90 deg is not
zero. Elevation is a polar coordinate, el = +-(pi/2 - |theta|) with theta the tilt away from the pole,
so a non-zero slope there makes the cost a cone in theta at the pole: its Gauss-Newton curvature
diverges (a 3-view test case had NEES ~2000) and Levenberg-Marquardt crawls. Here the elevation
histogram is reflected at both poles (the spline is periodic over the mirrored sequence, period
2 x 180 deg), which gives zero slope at +-90 deg: the density is smooth on the sphere. Away from the
last bin at each end the two interpolants agree closely.

The residual of an angle term is the sign trick of PITFALLS ("Histogram likelihoods"):

    g(x) = -log p(x),   g_min = g(x*) the exact minimum (x* the exact peak of the spline),
    r(x) = s(x) * sqrt(2 (g(x) - g_min)),   0.5 r^2 = g(x) - g_min,

with s(x) = +1 on the arc from x* forwards to the density's global minimum x_low and -1 on the rest
(for elevation, s = sign(x - x*)). r is C1 at x* (there dr/dx = sqrt(g''(x*)), the finite limit of
g'/r) and jumps only at x_low, where the density is lowest, so a solver is never pulled across it.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from kosnet.errors import SchemaError, field_error
from kosnet.geometry.bins import DENSITY_FLOOR, AngleBins

__all__ = ["AngleTerm", "AngleTermStack", "FLAT_TOLERANCE"]

FLAT_TOLERANCE = 1e-9
"""A histogram whose log density varies by less than this (nats) is flat: its term is inactive."""

_PEAK_LINEAR_RAD = 1e-6
"""Within this offset of the peak the residual is its linearisation sqrt(g''(x*)) * offset."""
_TINY_RESIDUAL = 1e-7


@functools.lru_cache(maxsize=32)
def _second_derivative_operator(count: int) -> np.ndarray:
    """G with M = G @ y: a periodic cubic spline's second derivatives at ``count`` knots (h = 1)."""
    n = count
    A = np.zeros((n, n))
    D = np.zeros((n, n))
    for i in range(n):
        A[i, (i - 1) % n] += 1.0
        A[i, i] += 4.0
        A[i, (i + 1) % n] += 1.0
        D[i, (i - 1) % n] += 6.0
        D[i, i] -= 12.0
        D[i, (i + 1) % n] += 6.0
    G = np.linalg.solve(A, D)
    G.setflags(write=False)
    return G


def _period(bins: AngleBins) -> float:
    return bins.span if bins.circular else 2.0 * bins.span


def _locate(bins: AngleBins, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Interval index and offset from its first knot for angles x (clipped when not circular)."""
    w = bins.width
    n_intervals = bins.count if bins.circular else 2 * bins.count
    if not bins.circular:
        x = np.minimum(np.maximum(x, bins.lo_rad), bins.hi_rad)
    u = (x - float(bins.centers[0])) % _period(bins)
    i = np.minimum((u // w).astype(np.int64), n_intervals - 1)
    return i, u - i * w


@functools.lru_cache(maxsize=32)
def _simpson_grid(bins: AngleBins) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Interval index, [t^3, t^2, t, 1] and Simpson weights of LogDensity's normalisation grid."""
    grid = np.linspace(bins.lo_rad, bins.hi_rad, 16 * bins.count + 1)
    idx, t = _locate(bins, grid)
    powers = np.stack([t**3, t**2, t, np.ones_like(t)], axis=1)
    dx = grid[1] - grid[0]
    simpson = np.full(grid.shape, 2.0)
    simpson[1:-1:2] = 4.0
    simpson[0] = simpson[-1] = 1.0
    simpson *= dx / 3.0
    for a in (idx, powers, simpson):
        a.setflags(write=False)
    return idx, powers, simpson


@dataclass(frozen=True, eq=False)
class AngleTerm:
    """A C1-smooth log-density over one angle, with the square-root residual used by the factors.

    Attributes:
        bins: the angle bins (count = histogram length).
        coef: (K, 4) cubic coefficients per knot interval, ``p(t) = c0 t^3 + c1 t^2 + c2 t + c3`` with
            t the offset from the interval's first knot (radians), giving log density (nats / rad).
            K = count (circular) or 2 count (elevation: the mirrored sequence).
        peak_rad: the exact maximiser x* of the log density.
        peak_log_density: log p(x*) = -g_min.
        low_rad: the density's global minimum (where the residual's sign flips), radians.
        curvature: g''(x*) >= 0 (1 / rad^2).
        flat: True when the histogram is flat (no information): the residual is identically zero.
        maxima: the local maxima of the log density (radians, unordered), for :meth:`modes`.
    """

    bins: AngleBins
    coef: np.ndarray
    peak_rad: float
    peak_log_density: float
    low_rad: float
    curvature: float
    flat: bool
    maxima: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def knot0(self) -> float:
        """The first knot (the first bin centre), radians."""
        return float(self.bins.centers[0])

    @property
    def period(self) -> float:
        """The spline's period: the span (circular) or twice it (elevation, mirrored)."""
        return _period(self.bins)

    @classmethod
    def from_histogram(
        cls, hist: np.ndarray, bins: AngleBins, floor: float = DENSITY_FLOOR, field: str = "hist"
    ) -> AngleTerm:
        """Build the log-density interpolant of a histogram.

        Args:
            hist: (count,) non-negative, finite, not all zero (any scale).
            bins: bins whose count equals ``len(hist)``.
            floor: minimum density relative to the mean density (``LogDensity``'s floor).
            field: the field name used in error messages.

        Raises:
            SchemaError: naming ``field`` for a wrong length or an invalid histogram.
        """
        h = np.asarray(hist, dtype=np.float64).reshape(-1)
        if h.shape[0] != bins.count:
            raise field_error(SchemaError, field, f"{bins.count} values", h.shape[0])
        return cls.from_histograms(h[None], bins, floor, (field,))[0]

    @classmethod
    def from_histograms(
        cls,
        hists: np.ndarray,
        bins: AngleBins,
        floor: float = DENSITY_FLOOR,
        fields: Sequence[str] | None = None,
    ) -> list[AngleTerm]:
        """:meth:`from_histogram` of each row of ``hists`` (M, count), computed together.

        The same terms as M single calls (a test pins it), several times faster for the handful of
        histograms of one frame: the spline solve, the normalisation and the stationary points are
        one array operation each.

        Raises:
            SchemaError: naming ``fields[m]`` (default ``hist[m]``) for the first invalid row.
        """
        H = np.asarray(hists, dtype=np.float64)
        M = H.shape[0] if H.ndim == 2 else 0
        names = list(fields) if fields is not None else [f"hist[{m}]" for m in range(M)]
        if H.ndim != 2 or H.shape[1] != bins.count or len(names) != M:
            raise field_error(SchemaError, "hists", f"(M, {bins.count}) values, one field each", H.shape)
        finite = np.all(np.isfinite(H), axis=1)
        total = np.where(finite, H.sum(axis=1), math.nan)
        bad = ~(finite & np.all(H >= 0.0, axis=1) & (total > 0.0))
        if np.any(bad):
            m = int(np.argmax(bad))
            raise field_error(
                SchemaError, names[m], "finite, non-negative values, not all zero", H[m].tolist()
            )
        w = bins.width
        # Scaled by the peak first: a subnormal or overflowing sum must not turn into 0 or inf here.
        H = H / H.max(axis=1, keepdims=True)
        density = H / (H.sum(axis=1, keepdims=True) * w)
        log_p = np.log(np.maximum(density, floor / bins.span))
        Y = log_p if bins.circular else np.concatenate([log_p, log_p[:, ::-1]], axis=1)
        coef = _periodic_coefficients(Y, w)  # (M, K, 4)
        # Renormalise exp(spline) over the range with Simpson's rule on the LogDensity grid.
        idx, powers, simpson = _simpson_grid(bins)
        integral = np.exp(np.einsum("mij,ij->mi", coef[:, idx], powers)) @ simpson
        coef[:, :, 3] -= np.log(integral)[:, None]
        flat = (log_p.max(axis=1) - log_p.min(axis=1)) < FLAT_TOLERANCE
        # Candidates for the peak and the minimum: the stationary points, the bin centres and (for
        # elevation) the ends. Unused root slots repeat the first centre, which is a candidate anyway.
        roots, second, ok = _stationary_points(coef, bins)
        x0 = float(bins.centers[0])
        ends = [] if bins.circular else [bins.lo_rad, bins.hi_rad]
        fixed = np.concatenate([bins.centers, ends])
        xs = np.concatenate([np.where(ok, roots, x0), np.broadcast_to(fixed, (M, fixed.size))], axis=1)
        vals = _evaluate(coef, bins, xs, 0)
        rows = np.arange(M)
        k_peak, k_low = np.argmax(vals, axis=1), np.argmin(vals, axis=1)
        peak, peak_val, low = xs[rows, k_peak], vals[rows, k_peak], xs[rows, k_low]
        curv = np.maximum(0.0, -_evaluate(coef, bins, peak[:, None], 2)[:, 0])
        flat_val = _evaluate(coef, bins, np.full((M, 1), x0), 0)[:, 0]
        maxima = ok & (second < 0.0)
        out = []
        for m in range(M):
            c = coef[m]
            c.setflags(write=False)
            if flat[m]:
                out.append(cls(bins, c, x0, float(flat_val[m]), x0, 0.0, True))
            else:
                out.append(
                    cls(
                        bins,
                        c,
                        float(peak[m]),
                        float(peak_val[m]),
                        float(low[m]),
                        float(curv[m]),
                        False,
                        roots[m][maxima[m]],
                    )
                )
        return out

    # ---- public evaluation ---------------------------------------------------------------------

    def log_density(self, x: np.ndarray | float) -> np.ndarray:
        """log p(x), nats per radian (vectorised); for circular bins equal to ``LogDensity.value``."""
        return _evaluate(self.coef, self.bins, np.asarray(x, dtype=np.float64), 0)

    def derivative(self, x: np.ndarray | float) -> np.ndarray:
        """d log p / dx (zero outside the range for non-circular bins, like ``LogDensity``)."""
        xa = np.asarray(x, dtype=np.float64)
        d = _evaluate(self.coef, self.bins, xa, 1)
        if not self.bins.circular:
            d = np.where((xa < self.bins.lo_rad) | (xa > self.bins.hi_rad), 0.0, d)
        return d

    def modes(self, max_modes: int = 4) -> list[float]:
        """Local maxima of the log density, best first, at least one bin apart.

        A flat term has no modes of its own: it returns ``max_modes`` evenly spread angles (circular)
        or the centre of the range (elevation), as initial guesses.
        """
        b = self.bins
        if self.flat:
            if b.circular:
                return [float(b.lo_rad + k * b.span / max_modes) for k in range(max_modes)]
            return [0.5 * (b.lo_rad + b.hi_rad)]
        xs = self.maxima
        if xs.size == 0:
            return [self.peak_rad]
        vals = self.log_density(xs)
        out: list[float] = []
        for i in np.argsort(-vals):
            x = float(xs[i])
            if all(abs(float(b.delta(x, y))) >= b.width for y in out):
                out.append(x)
            if len(out) >= max_modes:
                break
        return out

    @property
    def g_min(self) -> float:
        """The exact minimum of g = -log p (nats): the NLL of the most likely angle."""
        return -self.peak_log_density

    def residual(self, x: np.ndarray, with_derivative: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        """The signed square-root residual r(x) with 0.5 r^2 = g(x) - g_min, and dr/dx.

        Args:
            x: (...) angles in radians.

        Returns:
            (r, dr/dx), both shaped like ``x`` (dr/dx is None when not requested). Both are finite
            everywhere: dr/dx -> sqrt(g''(x*)) at the peak, and is bounded by sqrt(max g'') elsewhere.
        """
        x = np.asarray(x, dtype=np.float64)
        r, dr = AngleTermStack([self]).residual(x[..., None], with_derivative)
        return r[..., 0], (None if dr is None else dr[..., 0])


def _periodic_coefficients(y: np.ndarray, h: float) -> np.ndarray:
    """(..., K, 4) coefficients of the periodic cubic splines through y (..., K) at knots spaced h."""
    M = (y @ _second_derivative_operator(y.shape[-1]).T) / (h * h)
    y1, M1 = np.roll(y, -1, axis=-1), np.roll(M, -1, axis=-1)
    a = (M1 - M) / (6.0 * h)
    c = (y1 - y) / h - h * (2.0 * M + M1) / 6.0
    return np.stack([a, M / 2.0, c, y], axis=-1)


def _evaluate(coef: np.ndarray, bins: AngleBins, x: np.ndarray, order: int) -> np.ndarray:
    """The spline (K, 4) at x (...), or M splines (M, K, 4) each at its row of x (M, P)."""
    i, t = _locate(bins, np.asarray(x, dtype=np.float64))
    c = coef[i] if coef.ndim == 2 else coef[np.arange(coef.shape[0])[:, None], i]
    if order == 0:
        return ((c[..., 0] * t + c[..., 1]) * t + c[..., 2]) * t + c[..., 3]
    if order == 1:
        return (3.0 * c[..., 0] * t + 2.0 * c[..., 1]) * t + c[..., 2]
    return 6.0 * c[..., 0] * t + 2.0 * c[..., 1]


def _stationary_points(coef: np.ndarray, bins: AngleBins) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The roots of the derivatives of M splines (M, K, 4) inside the range (wrapped into it).

    Returns:
        (x, p'' there, ok), each (M, 2 K): two root slots per knot interval; ``ok`` marks the real
        roots that lie in their interval and in the range (the other slots hold meaningless values).
    """
    w = bins.width
    K = coef.shape[1]
    starts = float(bins.centers[0]) + np.arange(K) * w
    qa, qb, qc = 3.0 * coef[..., 0], 2.0 * coef[..., 1], coef[..., 2]
    disc = qb * qb - 4.0 * qa * qc
    sq = np.sqrt(np.maximum(disc, 0.0))
    # Stable quadratic roots: q = -(qb + sign(qb) sq) / 2, t1 = q / qa, t2 = qc / q.
    q = -0.5 * (qb + np.where(qb >= 0.0, sq, -sq))
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.concatenate([q / qa, qc / q], axis=1)
    t = np.where(np.isfinite(t), t, np.inf)
    real = disc >= 0.0
    ok = np.concatenate([real, real], axis=1) & (t >= 0.0) & (t <= w)
    tt = np.where(ok, t, 0.0)
    a2 = np.concatenate([coef[..., 0], coef[..., 0]], axis=1)
    b2 = np.concatenate([coef[..., 1], coef[..., 1]], axis=1)
    xs = bins.lo_rad + (np.concatenate([starts, starts]) + tt - bins.lo_rad) % _period(bins)
    second = 6.0 * a2 * tt + 2.0 * b2
    if not bins.circular:
        ok &= xs <= bins.hi_rad + 1e-12
        xs = np.minimum(xs, bins.hi_rad)
    return xs, second, ok


class AngleTermStack:
    """M angle terms of the same kind (circular or not), evaluated together on (..., M) angles.

    This is the one implementation of the residual; :meth:`AngleTerm.residual` is a stack of one.
    """

    def __init__(self, terms: Sequence[AngleTerm]) -> None:
        self.terms = list(terms)
        M = len(terms)
        self.circular = terms[0].bins.circular
        kmax = max(t.coef.shape[0] for t in terms)
        self.coef = np.zeros((M, kmax, 4))
        for m, t in enumerate(terms):
            self.coef[m, : t.coef.shape[0]] = t.coef
        self.nint = np.array([t.coef.shape[0] for t in terms])
        self.knot0 = np.array([t.knot0 for t in terms])
        self.width = np.array([t.bins.width for t in terms])
        self.span = np.array([t.bins.span for t in terms])
        self.period = np.array([t.period for t in terms])
        self.lo = np.array([t.bins.lo_rad for t in terms])
        self.hi = np.array([t.bins.hi_rad for t in terms])
        self.peak = np.array([t.peak_rad for t in terms])
        self.peak_lp = np.array([t.peak_log_density for t in terms])
        self.u_low = np.array([(t.low_rad - t.peak_rad) % t.bins.span for t in terms])
        self.sqrt_k = np.sqrt(np.array([t.curvature for t in terms]))
        self.active = ~np.array([t.flat for t in terms])
        self.all_active = bool(np.all(self.active))
        self.g_min = -self.peak_lp
        self._m = np.arange(M)

    def residual(self, x: np.ndarray, with_derivative: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """r and dr/dx for angles x (..., M); see :meth:`AngleTerm.residual`."""
        xc = x if self.circular else np.minimum(np.maximum(x, self.lo), self.hi)
        u = (xc - self.knot0) % self.period
        i = np.minimum((u // self.width).astype(np.int64), self.nint - 1)
        t = u - i * self.width
        c = self.coef[self._m, i]
        a, b, cc, d = c[..., 0], c[..., 1], c[..., 2], c[..., 3]
        lp = ((a * t + b) * t + cc) * t + d
        excess = np.maximum(self.peak_lp - lp, 0.0)
        if self.circular:
            uu = (x - self.peak) % self.span
            offset = np.where(uu < self.u_low, uu, uu - self.span)
        else:
            offset = x - self.peak
        r = np.where(offset >= 0.0, 1.0, -1.0) * np.sqrt(2.0 * excess)
        near = np.abs(offset) < _PEAK_LINEAR_RAD
        r = np.where(near, self.sqrt_k * offset, r)
        if not self.all_active:
            r = np.where(self.active, r, 0.0)
        if not with_derivative:
            return r, None
        g1 = -((3.0 * a * t + 2.0 * b) * t + cc)
        if not self.circular:
            g1 = np.where((x < self.lo) | (x > self.hi), 0.0, g1)
        tiny = np.abs(r) < _TINY_RESIDUAL
        dr = g1 / np.where(tiny, 1.0, r)
        if np.any(tiny):
            g2 = -(6.0 * a * t + 2.0 * b)
            lim = np.sqrt(np.maximum(g2, 0.0)) * np.where(g1 * r >= 0.0, 1.0, -1.0)
            dr = np.where(tiny, lim, dr)
        dr = np.where(near, self.sqrt_k, dr)
        if not self.all_active:
            dr = np.where(self.active, dr, 0.0)
        return r, dr
