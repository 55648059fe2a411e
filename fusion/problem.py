"""Single-object problems: the evidence about one ``world_from_object`` from its detections.

Two likelihoods (DESIGN section 6), never stacked on one detection:

- :class:`HistogramProblem` (default): the robust KOS likelihood, one vectorised ``CustomFactor``
  over all of the instance's detections (:func:`fusion.factors.kos_factor`);
- :class:`GaussianProblem`: each detection's Gaussian pose approximation as a native
  ``PriorFactorPose3``, with a max-mixture outlier model: a detection whose Mahalanobis excess NLL at
  the estimate exceeds its threshold tau is left out of the graph (and flagged), which is the hard
  assignment of the same uniform-outlier mixture.

Both expose the same vectorised interface (``nll``, ``detection_nll``, ``inlier_probability``,
``hypotheses``, ``factors``), which :mod:`fusion.multiview` and :mod:`fusion.tracking` use.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import gtsam
import numpy as np

from fusion.factors import gaussian_prior_factor, kos_factor
from fusion.kos_batch import inplane_z_from_north, poses_from_kos_batch
from fusion.lie import inverse_batch, log_se3_batch
from fusion.likelihood import MIN_OUTLIER_NLL, Calibration, DetectionInput, KOSLikelihood, robust_nll
from kosnet.errors import SchemaError, field_error

__all__ = ["HistogramProblem", "GaussianProblem", "Problem", "WORKSPACE_VOLUME_M3"]

WORKSPACE_VOLUME_M3 = 8.0
"""Volume of the uniform outlier model's positions for Gaussian pose priors (a 2 m cube)."""


def _kos_hypotheses(lik: KOSLikelihood, inputs: Sequence[DetectionInput]) -> np.ndarray:
    """Rotations from every detection's histogram modes (and its north point's in-plane-z) (K, 4, 4).

    The translations are those of each single view; callers replace them with a triangulation.
    """
    rows = []
    for m, d in enumerate(inputs):
        els = lik.elevation_terms[m].modes(2)
        azs = lik.azimuth_terms[m].modes(4)
        ips = lik.inplane_x_terms[m].modes(3)
        iz = None if d.north_px is None else inplane_z_from_north(d.center_px, d.north_px, d.camera)
        for el in els:
            for az in azs:
                rows.extend((m, el, az, ip, False) for ip in ips)
                if iz is not None:
                    rows.append((m, el, az, iz, True))
    m_a, el_a, az_a, ip_a, z_a = (np.array(c) for c in zip(*rows, strict=True))
    cam = [inputs[m].camera for m in m_a]
    C = poses_from_kos_batch(
        np.stack([inputs[m].center_px for m in m_a]),
        np.array([inputs[m].radius_px for m in m_a]),
        az_a,
        el_a,
        ip_a,
        z_a.astype(bool),
        np.array([c.fx for c in cam]),
        np.array([c.fy for c in cam]),
        np.array([c.cx for c in cam]),
        np.array([c.cy for c in cam]),
        lik.bounding_radius,
    )
    W = np.stack([d.world_from_camera for d in inputs])
    return W[m_a] @ C


def _fit(
    s: np.ndarray, offset: np.ndarray, tau: np.ndarray | None, outlier_prob: float
) -> tuple[np.ndarray, np.ndarray]:
    """Full mixture NLL and inlier flag (responsibility > 1/2, i.e. s < tau) from excess NLLs s."""
    if tau is None:
        return offset + s, np.ones(s.shape, dtype=bool)
    return offset - math.log(1.0 - outlier_prob) - np.logaddexp(-s, -tau), s < tau


class HistogramProblem:
    """The robust KOS histogram likelihood of one instance (see :mod:`fusion.likelihood`)."""

    kind = "histogram"

    def __init__(
        self,
        inputs: Sequence[DetectionInput],
        bounding_radius: float,
        north_point: np.ndarray,
        *,
        calibration: Calibration | None = None,
        outlier_prob: float | None = 0.05,
        singular_width_rad: float = math.radians(8.0),
    ) -> None:
        self.inputs = list(inputs)
        self.count = len(self.inputs)
        self.likelihood = KOSLikelihood.build(
            self.inputs,
            bounding_radius,
            north_point,
            calibration=calibration,
            outlier_prob=outlier_prob,
            singular_width_rad=singular_width_rad,
        )

    def nll(self, world_from_object: np.ndarray) -> np.ndarray:
        """(N,) total robust excess NLL (the graph's error)."""
        return self.likelihood.nll(world_from_object)

    def detection_nll(self, world_from_object: np.ndarray) -> np.ndarray:
        """(N, M) full NLL per detection."""
        return self.likelihood.detection_nll(world_from_object)

    def inlier_probability(self, world_from_object: np.ndarray) -> np.ndarray:
        """(N, M) posterior inlier probability per detection."""
        return self.likelihood.inlier_probability(world_from_object)

    def fit(self, world_from_object: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(full NLL (M,), inlier flags (M,)) of each detection at one pose, in one evaluation."""
        s = self.likelihood.excess_nll(np.asarray(world_from_object)[None])[0]
        return _fit(s, self.likelihood.nll_offset, self.likelihood.tau, self.likelihood.outlier_prob)

    def hypotheses(self) -> np.ndarray:
        """(K, 4, 4) initial ``world_from_object`` guesses from the histogram modes."""
        return _kos_hypotheses(self.likelihood, self.inputs)

    def factors(self, key: int, world_from_object: np.ndarray | None = None) -> list[gtsam.NonlinearFactor]:
        """The factor(s) of this evidence on ``key`` (the linearisation point is not needed)."""
        return [kos_factor(key, self.likelihood)]

    def residuals(
        self, world_from_object: np.ndarray, jacobians: bool = False
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """Robust residuals (N, 8 M) and Jacobians (N, 8 M, 6) for vectorised Gauss-Newton."""
        r, J = self.likelihood.residuals(world_from_object, jacobians)
        N = r.shape[0]
        return r.reshape(N, -1), (None if J is None else J.reshape(N, -1, 6))


class GaussianProblem:
    """Gaussian pose priors (one per detection) with a max-mixture outlier model."""

    kind = "gaussian"

    def __init__(
        self,
        inputs: Sequence[DetectionInput],
        cam_from_object: Sequence[np.ndarray],
        pose_covariance: Sequence[np.ndarray],
        *,
        outlier_prob: float | None = 0.05,
        temperature: float = 1.0,
    ) -> None:
        self.inputs = list(inputs)
        self.count = len(self.inputs)
        if self.count == 0:
            raise field_error(SchemaError, "detections", "at least one detection", [])
        W = np.stack([d.world_from_camera for d in self.inputs])
        self.means = W @ np.stack([np.asarray(c, dtype=np.float64) for c in cam_from_object])
        self.covariances = np.stack([np.asarray(c, dtype=np.float64) * temperature for c in pose_covariance])
        self.inv_means = inverse_batch(self.means)
        self.information = np.linalg.inv(self.covariances)
        logdet = np.linalg.slogdet(self.covariances)[1]
        self.nll_offset = 0.5 * (6.0 * math.log(2.0 * math.pi) + logdet)
        self.outlier_prob = float(outlier_prob or 0.0)
        self.tau = None
        if outlier_prob:
            nll_out = math.log(8.0 * math.pi**2 * WORKSPACE_VOLUME_M3)
            self.tau = np.maximum(
                nll_out - self.nll_offset + math.log((1.0 - outlier_prob) / outlier_prob), MIN_OUTLIER_NLL
            )

    def excess_nll(self, world_from_object: np.ndarray) -> np.ndarray:
        """(N, M) 0.5 xi^T Sigma^-1 xi with xi = Log(prior^-1 X) (GTSAM's PriorFactor error)."""
        X = np.asarray(world_from_object, dtype=np.float64)
        xi = log_se3_batch(self.inv_means[None] @ X[:, None])
        return 0.5 * np.einsum("nmi,mij,nmj->nm", xi, self.information, xi)

    def nll(self, world_from_object: np.ndarray) -> np.ndarray:
        """(N,) total robust excess NLL, sum of min(s, tau)-like rho(s)."""
        return np.sum(robust_nll(self.excess_nll(world_from_object), self.tau), axis=-1)

    def detection_nll(self, world_from_object: np.ndarray) -> np.ndarray:
        """(N, M) full NLL per detection (mixture with the uniform outlier model)."""
        s = self.excess_nll(world_from_object)
        if self.tau is None:
            return self.nll_offset + s
        return self.nll_offset - math.log(1.0 - self.outlier_prob) - np.logaddexp(-s, -self.tau)

    def inlier_probability(self, world_from_object: np.ndarray) -> np.ndarray:
        """(N, M) posterior inlier probability."""
        s = self.excess_nll(world_from_object)
        if self.tau is None:
            return np.ones_like(s)
        return 1.0 / (1.0 + np.exp(np.minimum(s - self.tau, 700.0)))

    def fit(self, world_from_object: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(full NLL (M,), inlier flags (M,)) of each detection at one pose, in one evaluation."""
        s = self.excess_nll(np.asarray(world_from_object)[None])[0]
        return _fit(s, self.nll_offset, self.tau, self.outlier_prob)

    def hypotheses(self) -> np.ndarray:
        """(M, 4, 4): every prior's mean."""
        return self.means.copy()

    def inliers(self, world_from_object: np.ndarray) -> np.ndarray:
        """(M,) bool: the max-mixture assignment at one pose (all when none would be kept)."""
        keep = self.inlier_probability(np.asarray(world_from_object)[None])[0] > 0.5
        return keep if keep.any() else np.ones(self.count, dtype=bool)

    def factors(self, key: int, world_from_object: np.ndarray | None = None) -> list[gtsam.NonlinearFactor]:
        """Native priors of the detections that are inliers at ``world_from_object`` (all if None)."""
        keep = (
            np.ones(self.count, dtype=bool) if world_from_object is None else self.inliers(world_from_object)
        )
        return [
            gaussian_prior_factor(
                key,
                np.eye(4),
                self.means[m],
                self.covariances[m],
                field=f"{self.inputs[m].field}.pose_covariance",
            )
            for m in range(self.count)
            if keep[m]
        ]


Problem = HistogramProblem | GaussianProblem
