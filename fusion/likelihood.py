"""The KOS likelihood of ``world_from_object`` given detections, as whitened residuals.

One :class:`KOSLikelihood` holds M detections of one object (each with its own camera and
``world_from_camera``) and evaluates, for N poses ``X = world_from_object`` at once, the residual
blocks (N, M, 8) and their Jacobians (N, M, 8, 6) w.r.t. the right-perturbation tangent of X. Since
``cam_from_obj = W^-1 X`` is a left multiplication, ``W^-1 X Exp(xi) = (W^-1 X) Exp(xi)``: the tangent
passes through unchanged and the KOS Jacobian of ``cam_from_obj`` is the Jacobian in X.

Residual block of one detection (order ``RESIDUAL_ROWS``)::

    [L_c^-1 (c(X) - c_meas)]          centre, 2 rows, L_c L_c^T = center_cov_px2
    [L_n^-1 (n(X) - n_meas)]          north point, 2 rows (zero when the detection has none)
    (rho(X) - rho_meas) / sigma_rho   bounding-circle radius
    r_el(el(X))                       elevation histogram (sign trick, fusion.histograms)
    sqrt(w_az) r_az(az(X))            azimuth histogram, w_az = rho_az^4 / (rho_az^4 + rho_0^4)
    sqrt(w_ip) r_ip(ip(X))            in-plane-x histogram, w_ip likewise with rho_ip

each row scaled by sqrt(weight / temperature) of its term (:class:`Calibration`). Half its squared
norm, s, is the detection's negative log-likelihood minus its minimum (the "excess NLL"): the naive-
Bayes product of the six terms. The smooth weights w_az and w_ip fade the azimuth out at the poles
and the in-plane angle out when the object's x-axis is on the viewing ray, where those angles are
undefined; rho_0 = sin(``singular_width_rad``). The fourth power matters: with w ~ rho^2 the weighted
residual would be a cone (~ |rho|) at the singularity, whose Gauss-Newton curvature is wrong there;
with rho^4 it is ~ rho^2, smooth, with a Jacobian that vanishes at the singularity.

Outlier model: each detection is an inlier with probability 1 - pi, or an outlier drawn from a
uniform density over the image, radius range and angle ranges. Its robust NLL is
``rho(s) = -log(exp(-s) + exp(-tau)) + log(1 + exp(-tau))`` with tau the excess NLL at which both
explanations are equally likely; the factor uses the residual ``sqrt(rho(s) / s) r`` (exact Jacobian),
whose half squared norm is rho(s).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from fusion.histograms import AngleTerm, AngleTermStack
from fusion.kos_batch import kos_batch
from fusion.lie import inverse_batch
from kosnet.errors import KosnetError, check_real, field_error
from kosnet.geometry.bins import ELEVATION_BINS, AngleBins, circular_bins, elevation_bins
from kosnet.geometry.camera import CameraIntrinsics

__all__ = [
    "RESIDUAL_ROWS",
    "Calibration",
    "DetectionInput",
    "KOSLikelihood",
    "robust_nll",
    "robust_scale",
    "MIN_OUTLIER_NLL",
]

RESIDUAL_ROWS = ("center_u", "center_v", "north_u", "north_v", "radius", "elevation", "azimuth", "inplane_x")
BLOCK = len(RESIDUAL_ROWS)
INVALID_EXCESS_NLL = 1.0e4
"""Excess NLL given to a pose the KOS map cannot express (behind the camera, inside the sphere)."""

MIN_OUTLIER_NLL = 13.0
"""Lower bound on tau (about half the 99.9% chi-square quantile with 8 degrees of freedom), so that
a broad but correct detection is not called an outlier just because the uniform model is as broad."""


@dataclass(frozen=True)
class Calibration:
    """Tempering of the naive-Bayes KOS likelihood (DESIGN section 6).

    The likelihood multiplies its terms as if independent; where the network's errors are correlated
    (the north point and the in-plane-x histogram both measure the in-plane rotation) this is
    overconfident. Each term's NLL is multiplied by ``weight / temperature``: a temperature of 2
    halves every information matrix (covariances double). Fit them on held-out data (NEES or NLL).

    Attributes:
        temperature: > 0, divides every term.
        center, north, radius, elevation, azimuth, inplane_x: per-term weights, >= 0.
    """

    temperature: float = 1.0
    center: float = 1.0
    north: float = 1.0
    radius: float = 1.0
    elevation: float = 1.0
    azimuth: float = 1.0
    inplane_x: float = 1.0

    def __post_init__(self) -> None:
        # Bounded so that the row scales sqrt(weight / temperature), at most 1e6, keep the squared
        # residuals and the robust loss's derivatives finite (1e-300 overflowed them).
        check_real(KosnetError, "calibration.temperature", self.temperature, at_least=1e-6, below=1e6)
        for name in ("center", "north", "radius", "elevation", "azimuth", "inplane_x"):
            check_real(KosnetError, f"calibration.{name}", getattr(self, name), at_least=0.0, below=1e6)

    def row_scales(self) -> np.ndarray:
        """(8,) sqrt(weight / temperature) per residual row."""
        w = [
            self.center,
            self.center,
            self.north,
            self.north,
            self.radius,
            self.elevation,
            self.azimuth,
            self.inplane_x,
        ]
        return np.sqrt(np.asarray(w, dtype=np.float64) / self.temperature)


@dataclass(frozen=True)
class DetectionInput:
    """What the likelihood needs of one detection (units: px, px^2, radians, metres).

    Build it from schema objects with :meth:`from_schema`.
    """

    camera: CameraIntrinsics
    world_from_camera: np.ndarray
    center_px: np.ndarray
    center_cov_px2: np.ndarray
    radius_px: float
    radius_std_px: float
    elevation_hist: np.ndarray
    azimuth_hist: np.ndarray
    inplane_x_hist: np.ndarray
    north_px: np.ndarray | None = None
    north_cov_px2: np.ndarray | None = None
    field: str = "detection"

    @classmethod
    def from_schema(cls, view: object, detection: object, field: str = "detection") -> DetectionInput:
        """From a ``kosnet.schema.View`` and one of its ``Detection`` objects (already validated)."""
        return cls(
            camera=view.camera,  # type: ignore[attr-defined]
            world_from_camera=np.asarray(view.world_from_camera, dtype=np.float64),  # type: ignore[attr-defined]
            center_px=np.asarray(detection.center_px, dtype=np.float64),  # type: ignore[attr-defined]
            center_cov_px2=np.asarray(detection.center_cov_px2, dtype=np.float64),  # type: ignore[attr-defined]
            radius_px=float(detection.radius_px),  # type: ignore[attr-defined]
            radius_std_px=float(detection.radius_std_px),  # type: ignore[attr-defined]
            elevation_hist=np.asarray(detection.elevation_hist, dtype=np.float64),  # type: ignore[attr-defined]
            azimuth_hist=np.asarray(detection.azimuth_hist, dtype=np.float64),  # type: ignore[attr-defined]
            inplane_x_hist=np.asarray(detection.inplane_x_hist, dtype=np.float64),  # type: ignore[attr-defined]
            north_px=None if detection.north_px is None else np.asarray(detection.north_px, dtype=np.float64),  # type: ignore[attr-defined]
            north_cov_px2=None
            if detection.north_cov_px2 is None
            else np.asarray(detection.north_cov_px2, dtype=np.float64),  # type: ignore[attr-defined]
            field=field,
        )


def _whitening(cov: np.ndarray) -> np.ndarray:
    """(a, b, c) of the lower-triangular W = L^-1 = [[a, 0], [b, c]] with L L^T = cov (2x2)."""
    W = np.linalg.inv(np.linalg.cholesky(np.asarray(cov, dtype=np.float64)))
    return np.array([W[0, 0], W[1, 0], W[1, 1]])


def _bins_for(kind: str, count: int) -> AngleBins:
    if kind == "elevation":
        return ELEVATION_BINS if count == 36 else elevation_bins(count)
    return circular_bins(count)


_ANGLE_HISTOGRAMS = (
    ("elevation", "elevation_hist"),
    ("azimuth", "azimuth_hist"),
    ("inplane_x", "inplane_x_hist"),
)


def _angle_terms(detections: Sequence[DetectionInput]) -> dict[str, list[AngleTerm]]:
    """Each detection's elevation, azimuth and in-plane-x terms, keyed by kind, in detection order.

    Histograms that share bins are built in one :meth:`AngleTerm.from_histograms` call (normally
    two calls a frame: the elevations, and the azimuths with the in-plane-x histograms).
    """
    groups: dict[tuple[str, int], list[tuple[str, int, np.ndarray, str]]] = {}
    for kind, attr in _ANGLE_HISTOGRAMS:
        for m, d in enumerate(detections):
            h = np.asarray(getattr(d, attr), dtype=np.float64)
            bins_key = ("elevation" if kind == "elevation" else "circular", h.shape[0])
            groups.setdefault(bins_key, []).append((kind, m, h, f"{d.field}.{attr}"))
    built: dict[tuple[str, int], AngleTerm] = {}
    for members in groups.values():
        kind0, _, h0, _ = members[0]
        terms = AngleTerm.from_histograms(
            np.stack([h for _, _, h, _ in members]),
            _bins_for(kind0, h0.shape[0]),
            fields=[f for _, _, _, f in members],
        )
        built.update(((kind, m), term) for (kind, m, _, _), term in zip(members, terms, strict=True))
    return {kind: [built[kind, m] for m in range(len(detections))] for kind, _ in _ANGLE_HISTOGRAMS}


def robust_nll(s: np.ndarray, tau: np.ndarray | None) -> np.ndarray:
    """rho(s) = -log(exp(-s) + exp(-tau)) + log(1 + exp(-tau)); the identity when tau is None."""
    if tau is None:
        return s
    return -np.logaddexp(-s, -tau) + np.logaddexp(0.0, -tau)


def robust_scale(s: np.ndarray, tau: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """phi(s) = sqrt(rho(s) / s) and dphi/ds, with their limits at s -> 0."""
    if tau is None:
        return np.ones_like(s), np.zeros_like(s)
    rho = robust_nll(s, tau)
    sig = 1.0 / (1.0 + np.exp(np.minimum(s - tau, 700.0)))  # rho'(s)
    small = s < 1e-8
    s_safe = np.where(small, 1.0, s)
    phi = np.sqrt(np.where(small, 1.0, rho / s_safe))
    dphi = (sig * s_safe - rho) / (2.0 * s_safe * s_safe * phi)
    sig0 = 1.0 / (1.0 + np.exp(-tau))
    phi0 = np.sqrt(sig0) + 0.0 * s
    dphi0 = -sig0 * (1.0 - sig0) / (4.0 * phi0)
    return np.where(small, phi0, phi), np.where(small, dphi0, dphi)


@dataclass(frozen=True, eq=False)
class KOSLikelihood:
    """The robust KOS likelihood of one object's pose over M detections (vectorised).

    Build with :meth:`build`. All evaluation methods take poses ``X = world_from_object`` of shape
    (N, 4, 4) and return arrays with leading shape (N, M) (residual blocks) or (N,) (totals).

    Attributes:
        count: M, the number of detections.
        bounding_radius, north_point: the object's R_s (m) and N ((3,), m).
        tau: (M,) outlier thresholds on the excess NLL, or None (no outlier model).
        nll_offset: (M,) NLL of a perfect fit (log-normalisers of all terms, nats), so that
            ``nll_offset + s`` is the detection's full inlier NLL.
    """

    count: int
    bounding_radius: float
    north_point: np.ndarray
    camera_from_world: np.ndarray
    fx: np.ndarray
    fy: np.ndarray
    cx: np.ndarray
    cy: np.ndarray
    center_meas: np.ndarray
    center_whiten: np.ndarray  # (M, 3): (a, b, c) of W = [[a, 0], [b, c]], times the term scale
    north_meas: np.ndarray
    north_whiten: np.ndarray
    radius_meas: np.ndarray
    radius_inv_std: np.ndarray
    elevation: AngleTermStack
    circular: AngleTermStack
    row_scales: np.ndarray
    rho0: float
    tau: np.ndarray | None
    nll_offset: np.ndarray
    outlier_prob: float = 0.0
    fields: tuple[str, ...] = field(default=())

    @classmethod
    def build(
        cls,
        detections: Sequence[DetectionInput],
        bounding_radius: float,
        north_point: np.ndarray,
        *,
        calibration: Calibration | None = None,
        outlier_prob: float | None = 0.05,
        singular_width_rad: float = math.radians(8.0),
    ) -> KOSLikelihood:
        """Precompute whitening, spline terms and outlier thresholds for ``detections``.

        Args:
            detections: M >= 1 detections of the same object.
            bounding_radius: R_s of the object, metres. north_point: (3,) N, metres.
            calibration: term weights and temperature (default: all 1).
            outlier_prob: prior probability pi that a detection is an outlier; None or 0 disables
                the outlier model (plain least squares).
            singular_width_rad: angular width of the smooth fade-out of azimuth near the poles and
                of in-plane-x near its singularity.
        """
        if not detections:
            raise KosnetError("detections: expected at least one detection", field="detections")
        cal = calibration or Calibration()
        if outlier_prob is not None and not (0.0 <= outlier_prob < 1.0):
            raise field_error(KosnetError, "outlier_prob", "a probability in [0, 1)", outlier_prob)
        M = len(detections)
        cfw = inverse_batch(np.stack([d.world_from_camera for d in detections]))
        fx = np.array([d.camera.fx for d in detections])
        fy = np.array([d.camera.fy for d in detections])
        cx = np.array([d.camera.cx for d in detections])
        cy = np.array([d.camera.cy for d in detections])
        cm = np.stack([d.center_px for d in detections])
        scales = cal.row_scales()
        cw = np.stack([_whitening(d.center_cov_px2) for d in detections]) * scales[0]
        nm = np.zeros((M, 2))
        nw = np.zeros((M, 3))
        offset = np.zeros(M)
        log_area = np.array([math.log(d.camera.width * d.camera.height) for d in detections])
        nll_out = log_area + np.array([math.log(max(d.camera.width, d.camera.height)) for d in detections])
        nll_out += math.log(math.pi) + 2.0 * math.log(2.0 * math.pi)
        for m, d in enumerate(detections):
            offset[m] += math.log(2.0 * math.pi) + 0.5 * math.log(np.linalg.det(d.center_cov_px2))
            offset[m] += 0.5 * math.log(2.0 * math.pi * d.radius_std_px**2)
            if d.north_px is not None and d.north_cov_px2 is not None:
                nm[m] = d.north_px
                nw[m] = _whitening(d.north_cov_px2) * scales[2]
                offset[m] += math.log(2.0 * math.pi) + 0.5 * math.log(np.linalg.det(d.north_cov_px2))
                nll_out[m] += log_area[m]
        terms = _angle_terms(detections)
        for built in terms.values():
            offset += np.array([t.g_min for t in built])
        tau = None
        if outlier_prob:
            tau = np.maximum(
                nll_out - offset + math.log((1.0 - outlier_prob) / outlier_prob), MIN_OUTLIER_NLL
            )
        return cls(
            count=M,
            bounding_radius=float(bounding_radius),
            north_point=np.asarray(north_point, dtype=np.float64).reshape(3),
            camera_from_world=cfw,
            fx=fx,
            fy=fy,
            cx=cx,
            cy=cy,
            center_meas=cm,
            center_whiten=cw,
            north_meas=nm,
            north_whiten=nw,
            radius_meas=np.array([d.radius_px for d in detections]),
            radius_inv_std=np.array([scales[4] / d.radius_std_px for d in detections]),
            elevation=AngleTermStack(terms["elevation"]),
            circular=AngleTermStack(terms["azimuth"] + terms["inplane_x"]),
            row_scales=cal.row_scales(),
            rho0=math.sin(singular_width_rad),
            tau=tau,
            nll_offset=offset,
            outlier_prob=float(outlier_prob or 0.0),
            fields=tuple(d.field for d in detections),
        )

    @property
    def elevation_terms(self) -> list[AngleTerm]:
        """The M elevation terms (for modes)."""
        return self.elevation.terms

    @property
    def azimuth_terms(self) -> list[AngleTerm]:
        """The M azimuth terms."""
        return self.circular.terms[: self.count]

    @property
    def inplane_x_terms(self) -> list[AngleTerm]:
        """The M in-plane-x terms."""
        return self.circular.terms[self.count :]

    # ---- evaluation ----------------------------------------------------------------------------

    def raw_residuals(
        self, world_from_object: np.ndarray, jacobians: bool = False
    ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
        """Un-robustified residual blocks.

        Args:
            world_from_object: (N, 4, 4).

        Returns:
            (r (N, M, 8), J (N, M, 8, 6) or None, valid (N, M)). Invalid poses (behind the camera,
            inside the bounding sphere) get a residual of norm sqrt(2 * INVALID_EXCESS_NLL) and a zero
            Jacobian.
        """
        X = np.asarray(world_from_object, dtype=np.float64)
        C = self.camera_from_world @ X[:, None]  # (N, M, 4, 4)
        k = kos_batch(
            C, self.fx, self.fy, self.cx, self.cy, self.bounding_radius, self.north_point, jacobians=jacobians
        )
        N, M = C.shape[:2]
        cw, nw = self.center_whiten, self.north_whiten
        dc = k.center - self.center_meas
        dn = k.north - self.north_meas
        r = np.empty((N, M, BLOCK))
        r[..., 0] = cw[:, 0] * dc[..., 0]
        r[..., 1] = cw[:, 1] * dc[..., 0] + cw[:, 2] * dc[..., 1]
        r[..., 2] = nw[:, 0] * dn[..., 0]
        r[..., 3] = nw[:, 1] * dn[..., 0] + nw[:, 2] * dn[..., 1]
        r[..., 4] = (k.radius - self.radius_meas) * self.radius_inv_std
        sc = self.row_scales
        r_el, dr_el = self.elevation.residual(k.elevation, jacobians)
        r_c, dr_c = self.circular.residual(np.concatenate([k.azimuth, k.inplane_x], axis=-1), jacobians)
        rho2 = np.stack([k.rho_az, k.rho_ip], axis=-1) ** 2
        rho0_4 = self.rho0**4
        den = np.sqrt(rho2 * rho2 + rho0_4)
        sw = rho2 / den  # sqrt of the singularity weights w = rho^4 / (rho^4 + rho_0^4)
        r_az, r_ip = r_c[..., :M], r_c[..., M:]
        r[..., 5] = sc[5] * r_el
        r[..., 6] = sc[6] * sw[..., 0] * r_az
        r[..., 7] = sc[7] * sw[..., 1] * r_ip
        J = None
        if jacobians:
            J = np.empty((N, M, BLOCK, 6))
            Jc, Jn = k.J_center, k.J_north
            J[..., 0, :] = cw[:, 0, None] * Jc[..., 0, :]
            J[..., 1, :] = cw[:, 1, None] * Jc[..., 0, :] + cw[:, 2, None] * Jc[..., 1, :]
            J[..., 2, :] = nw[:, 0, None] * Jn[..., 0, :]
            J[..., 3, :] = nw[:, 1, None] * Jn[..., 0, :] + nw[:, 2, None] * Jn[..., 1, :]
            J[..., 4, :] = k.J_radius * self.radius_inv_std[:, None]
            J[..., 5, :] = (sc[5] * dr_el)[..., None] * k.J_elevation
            dsw = 2.0 * np.sqrt(rho2) * rho0_4 / den**3  # d sqrt(w) / d rho
            J[..., 6, :] = sc[6] * (
                (sw[..., 0] * dr_c[..., :M])[..., None] * k.J_azimuth
                + (r_az * dsw[..., 0])[..., None] * k.J_rho_az
            )
            J[..., 7, :] = sc[7] * (
                (sw[..., 1] * dr_c[..., M:])[..., None] * k.J_inplane_x
                + (r_ip * dsw[..., 1])[..., None] * k.J_rho_ip
            )
        if not np.all(k.valid):
            bad = ~k.valid
            r[bad] = 0.0
            r[bad, 0] = math.sqrt(2.0 * INVALID_EXCESS_NLL)
            if J is not None:
                J[bad] = 0.0
        return r, J, k.valid

    def excess_nll(self, world_from_object: np.ndarray) -> np.ndarray:
        """s (N, M): each detection's NLL above its minimum (before the outlier model)."""
        r, _, _ = self.raw_residuals(world_from_object)
        return 0.5 * np.sum(r * r, axis=-1)

    def nll(self, world_from_object: np.ndarray) -> np.ndarray:
        """(N,) total robust excess NLL, sum over detections of rho(s): the factor's error."""
        return np.sum(robust_nll(self.excess_nll(world_from_object), self.tau), axis=-1)

    def residuals(
        self, world_from_object: np.ndarray, jacobians: bool = False
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """Robust residual blocks r' = phi(s) r (N, M, 8) and their exact Jacobians (N, M, 8, 6)."""
        r, J, _ = self.raw_residuals(world_from_object, jacobians)
        if self.tau is None:
            return r, J
        s = 0.5 * np.sum(r * r, axis=-1)
        phi, dphi = robust_scale(s, self.tau)
        out = phi[..., None] * r
        if J is None:
            return out, None
        rJ = np.einsum("nmi,nmik->nmk", r, J)  # ds/dxi
        Jout = phi[..., None, None] * J + (dphi[..., None] * r)[..., None] * rJ[..., None, :]
        return out, Jout

    def inlier_probability(self, world_from_object: np.ndarray) -> np.ndarray:
        """(N, M) posterior probability that each detection is an inlier (1 without outlier model)."""
        s = self.excess_nll(world_from_object)
        if self.tau is None:
            return np.ones_like(s)
        return 1.0 / (1.0 + np.exp(np.minimum(s - self.tau, 700.0)))

    def detection_nll(self, world_from_object: np.ndarray) -> np.ndarray:
        """(N, M) full robust NLL per detection (nats, densities per px and per radian).

        ``nll_offset + rho(s) - log(1 - pi)`` up to the outlier term: the negative log of
        (1 - pi) p_inlier + pi p_outlier; without an outlier model, ``nll_offset + s``.
        """
        s = self.excess_nll(world_from_object)
        if self.tau is None:
            return self.nll_offset + s
        return self.nll_offset - math.log(1.0 - self.outlier_prob) - np.logaddexp(-s, -self.tau)
