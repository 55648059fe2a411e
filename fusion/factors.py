"""GTSAM factors for fusion: the KOS likelihood, Gaussian pose priors and motion models.

Every Python error function is wrapped by :func:`guarded`, which checks the error vector and each
requested Jacobian for shape and finiteness and raises :class:`FactorError` (a Python exception,
which GTSAM passes back to the caller) before anything returns to C++: a ``CustomFactor`` that
leaves a Jacobian unset or gives it the wrong shape crashes the interpreter (PITFALLS).

Conventions: variables are ``world_from_object`` poses (``gtsam.Pose3``, tangent [omega, v], right
perturbation) and, for the constant-velocity model, body-frame velocities (6-vectors in the same
tangent order, per second). Error functions take their data first (bound with ``functools.partial``
or a closure), then ``(this, values, jacobians)``, as in GTSAM's ``CustomFactorExample.py``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import gtsam
import numpy as np

from fusion.likelihood import BLOCK, KOSLikelihood
from kosnet.errors import KosnetError, field_error
from kosnet.geometry.se3 import adjoint, exp_se3, inverse, log_se3
from kosnet.schema import validate_covariance

__all__ = [
    "FactorError",
    "guarded",
    "kos_factor",
    "kos_error",
    "gaussian_prior_factor",
    "weak_pose_prior",
    "random_walk_factor",
    "random_walk_covariance",
    "constant_velocity_factor",
    "constant_velocity_error",
    "constant_velocity_covariance",
    "velocity_prior",
]


class FactorError(KosnetError):
    """A factor's error function produced a wrong shape or a non-finite value."""


def guarded(
    name: str,
    fn: Callable[[gtsam.Values, bool], tuple[np.ndarray, Sequence[np.ndarray] | None]],
    dim: int,
    key_dims: Sequence[int],
) -> Callable[[gtsam.CustomFactor, gtsam.Values, list | None], np.ndarray]:
    """Wrap ``fn(values, want_jacobians) -> (error, jacobians)`` as a checked CustomFactor callback.

    Args:
        name: the factor's name for messages.
        fn: returns the (dim,) error and, when asked, one (dim, key_dims[i]) Jacobian per key.
        dim: the error dimension. key_dims: the tangent dimension of each key.

    Raises (inside the solver, propagated to the caller):
        FactorError: wrong shape, NaN or infinity in the error or a Jacobian.
    """
    n_keys = len(key_dims)

    def error_func(this: gtsam.CustomFactor, values: gtsam.Values, jacobians: list | None) -> np.ndarray:
        want = jacobians is not None
        err, jacs = fn(values, want)
        e = np.ascontiguousarray(err, dtype=np.float64).reshape(-1)
        if e.shape != (dim,):
            raise FactorError(f"{name}: error: expected {dim} values, found {e.size}", field=name)
        if not np.all(np.isfinite(e)):
            raise FactorError(f"{name}: error: expected finite values, found {e.tolist()[:8]}", field=name)
        if want:
            if jacs is None or len(jacs) != n_keys:
                raise FactorError(f"{name}: expected {n_keys} Jacobians", field=name)
            checked = []
            for i, (J, kd) in enumerate(zip(jacs, key_dims, strict=True)):
                Ja = np.asarray(J, dtype=np.float64)
                if Ja.shape != (dim, kd):
                    raise FactorError(
                        f"{name}: Jacobian {i}: expected shape {(dim, kd)}, found {Ja.shape}", field=name
                    )
                if not np.all(np.isfinite(Ja)):
                    raise FactorError(f"{name}: Jacobian {i}: expected finite values", field=name)
                checked.append(np.asfortranarray(Ja))
            for i, Ja in enumerate(checked):
                jacobians[i] = Ja
        return e

    return error_func


# ---- the KOS likelihood ------------------------------------------------------------------------


def kos_error(
    likelihood: KOSLikelihood, key: int, values: gtsam.Values, want: bool
) -> tuple[np.ndarray, list | None]:
    """The robust KOS residual (8 M,) of ``world_from_object`` at ``key`` and its Jacobian (8 M, 6)."""
    X = values.atPose3(key).matrix()
    r, J = likelihood.residuals(X[None], jacobians=want)
    return r.reshape(-1), (None if J is None else [J[0].reshape(-1, 6)])


def kos_factor(key: int, likelihood: KOSLikelihood, name: str = "kos") -> gtsam.CustomFactor:
    """The KOS likelihood factor on ``world_from_object`` (key) for the detections in ``likelihood``.

    Its error (GTSAM's 0.5 |whitened residual|^2) is the robust excess NLL, sum over the M detections of
    rho(s_m) (see :mod:`fusion.likelihood`). Build one per detection (a ``KOSLikelihood`` of one) or one
    for all of an object's detections: the second is the same function, evaluated in one vectorised
    call (one Python round trip per linearisation instead of M).
    """
    dim = BLOCK * likelihood.count
    fn = guarded(name, lambda values, want: kos_error(likelihood, key, values, want), dim, (6,))
    return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(dim), gtsam.KeyVector([key]), fn)


# ---- Gaussian pose priors ----------------------------------------------------------------------


def gaussian_prior_factor(
    key: int,
    world_from_camera: np.ndarray,
    cam_from_object: np.ndarray,
    pose_covariance: np.ndarray,
    field: str = "pose_covariance",
) -> gtsam.PriorFactorPose3:
    """A native ``PriorFactorPose3`` on ``world_from_object`` from a detection's Gaussian pose.

    With X = W C and the covariance of C in the right-perturbation tangent, X Exp(xi) = W (C Exp(xi)):
    the same tangent, so the covariance carries over unchanged and the prior mean is W C.

    Args:
        key: the ``world_from_object`` variable.
        world_from_camera, cam_from_object: (4, 4) rigid transforms, metres.
        pose_covariance: (6, 6) covariance of ``cam_from_object`` ([omega, v], rad^2 and m^2).
        field: the name used in error messages.

    Raises:
        SchemaError: the covariance is not symmetric positive definite and finite.
    """
    cov = validate_covariance(pose_covariance, field, 6)
    mean = np.asarray(world_from_camera, dtype=np.float64) @ np.asarray(cam_from_object, dtype=np.float64)
    return gtsam.PriorFactorPose3(key, gtsam.Pose3(mean), gtsam.noiseModel.Gaussian.Covariance(cov))


def weak_pose_prior(
    key: int, world_from_object: np.ndarray, sigma_rot_rad: float, sigma_m: float
) -> gtsam.PriorFactorPose3:
    """A weak isotropic prior at the estimate itself: it only makes ``Marginals`` well posed.

    Centred at the estimate, it moves no MAP; with sigma_rot = pi / sqrt(3) (the spread of a uniform
    angle) it turns a direction without information, such as a symmetric object's yaw, into a
    "uniform-like" marginal instead of an "Indeterminate linear system".
    """
    sig = _check_sigmas([sigma_rot_rad] * 3 + [sigma_m] * 3, "weak_prior", 6)
    return gtsam.PriorFactorPose3(key, gtsam.Pose3(world_from_object), gtsam.noiseModel.Diagonal.Sigmas(sig))


def _check_sigmas(sigmas: Sequence[float] | np.ndarray, field: str, n: int) -> np.ndarray:
    """Standard deviations for ``noiseModel.Diagonal.Sigmas``: n finite numbers > 0 (GTSAM would
    accept NaN or 0 and whiten to NaN or inf)."""
    sig = np.asarray(sigmas, dtype=np.float64).reshape(-1)
    if sig.shape != (n,) or not np.all(np.isfinite(sig)) or not np.all(sig > 0):
        raise field_error(KosnetError, f"{field}.sigmas", f"{n} finite standard deviations > 0", sig.tolist())
    return sig


# ---- motion models -----------------------------------------------------------------------------


def _check_rates(rot: float, trans: float, field: str) -> tuple[float, float]:
    for name, v in (("rotation", rot), ("translation", trans)):
        if not (math.isfinite(v) and v > 0.0):
            raise field_error(KosnetError, f"{field}.{name}", "a finite positive noise density", v)
    return float(rot), float(trans)


def _check_dt(dt_s: float, field: str) -> float:
    """A finite time step (seconds); steps below 1 us are raised to 1 us (the noise never vanishes)."""
    if isinstance(dt_s, bool) or not isinstance(dt_s, (int, float, np.floating)) or not math.isfinite(dt_s):
        raise field_error(KosnetError, f"{field}.dt_s", "a finite time step in seconds", dt_s)
    return max(float(dt_s), 1e-6)


def _finite_covariance(cov: np.ndarray, field: str, dt: float) -> np.ndarray:
    # A time step so long that the noise overflows (dt^3 for the constant-velocity model) would
    # reach GTSAM's noise model as inf / NaN, which it accepts silently (PITFALLS).
    if not np.all(np.isfinite(cov)):
        raise field_error(KosnetError, f"{field}.dt_s", "a time step whose motion noise is finite", dt)
    return cov


def random_walk_covariance(
    dt_s: float, sigma_rot_rad_per_sqrt_s: float, sigma_m_per_sqrt_s: float
) -> np.ndarray:
    """6x6 covariance of a random-walk step over dt: diag(sigma_rot^2, sigma_t^2) * dt."""
    rot, trans = _check_rates(sigma_rot_rad_per_sqrt_s, sigma_m_per_sqrt_s, "random_walk")
    dt = _check_dt(dt_s, "random_walk")
    with np.errstate(over="ignore", invalid="ignore"):
        cov = np.diag([rot**2] * 3 + [trans**2] * 3) * dt
    return _finite_covariance(cov, "random_walk", dt)


def random_walk_factor(
    key0: int, key1: int, dt_s: float, sigma_rot_rad_per_sqrt_s: float, sigma_m_per_sqrt_s: float
) -> gtsam.BetweenFactorPose3:
    """Random walk: X1 = X0 Exp(w), w ~ N(0, Q dt) (a native ``BetweenFactorPose3`` with identity)."""
    cov = random_walk_covariance(dt_s, sigma_rot_rad_per_sqrt_s, sigma_m_per_sqrt_s)
    return gtsam.BetweenFactorPose3(key0, key1, gtsam.Pose3(), gtsam.noiseModel.Gaussian.Covariance(cov))


def constant_velocity_covariance(dt_s: float, accel_rot: float, accel_m: float) -> np.ndarray:
    """12x12 covariance of the white-noise-acceleration model over dt.

    Per tangent component i with spectral density q_i: [[q dt^3/3, q dt^2/2], [q dt^2/2, q dt]] over
    (pose error, velocity error).

    Args:
        dt_s: step, seconds. accel_rot: rotational acceleration noise density (rad / s^(3/2)).
        accel_m: translational acceleration noise density (m / s^(3/2)).
    """
    rot, trans = _check_rates(accel_rot, accel_m, "constant_velocity")
    dt = _check_dt(dt_s, "constant_velocity")
    q = np.array([rot**2] * 3 + [trans**2] * 3)
    cov = np.zeros((12, 12))
    idx = np.arange(6)
    d = np.float64(dt)  # numpy overflows to inf (caught below) where a Python float raises
    with np.errstate(over="ignore", invalid="ignore"):
        cov[idx, idx] = q * d**3 / 3.0
        cov[idx, idx + 6] = cov[idx + 6, idx] = q * d**2 / 2.0
        cov[idx + 6, idx + 6] = q * d
    return _finite_covariance(cov, "constant_velocity", dt)


def constant_velocity_error(
    X0: np.ndarray, V0: np.ndarray, X1: np.ndarray, V1: np.ndarray, dt_s: float, want: bool
) -> tuple[np.ndarray, list[np.ndarray] | None]:
    """e = [Log(X0^-1 X1) - dt V0, V1 - V0] (12,) and its Jacobians w.r.t. (X0, V0, X1, V1).

    With xi = Log(X0^-1 X1): d xi / d X1 = J_r^-1(xi), d xi / d X0 = -J_r^-1(xi) Ad(Exp(-xi)).
    """
    xi = log_se3(inverse(X0) @ X1)
    e = np.concatenate([xi - dt_s * V0, V1 - V0])
    if not want:
        return e, None
    Jr_inv = np.asarray(gtsam.Pose3.LogmapDerivative(xi))
    H_X1 = np.zeros((12, 6))
    H_X1[:6] = Jr_inv
    H_X0 = np.zeros((12, 6))
    H_X0[:6] = -Jr_inv @ adjoint(exp_se3(-xi))
    H_V0 = np.zeros((12, 6))
    H_V0[:6] = -dt_s * np.eye(6)
    H_V0[6:] = -np.eye(6)
    H_V1 = np.zeros((12, 6))
    H_V1[6:] = np.eye(6)
    return e, [H_X0, H_V0, H_X1, H_V1]


def constant_velocity_factor(
    x0: int,
    v0: int,
    x1: int,
    v1: int,
    dt_s: float,
    accel_rot: float,
    accel_m: float,
    *,
    min_noise_dt_s: float = 0.0,
) -> gtsam.CustomFactor:
    """The constant-velocity motion factor between (X0, V0) and (X1, V1), analytic Jacobians.

    ``min_noise_dt_s``: the noise is that of a step at least this long (the prediction uses ``dt_s``).
    Short steps make the factor's information so large next to the velocity prior's that iSAM2 finds
    the system indeterminate (GTSAM raises): at the tracker's default densities for 1 ms steps, which a
    5 ms floor fixes; at a tenth of them, 10 ms; at a hundredth, not even 20 ms.
    """
    cov = constant_velocity_covariance(max(float(dt_s), min_noise_dt_s), accel_rot, accel_m)
    dt = float(dt_s)

    def fn(values: gtsam.Values, want: bool) -> tuple[np.ndarray, list | None]:
        return constant_velocity_error(
            values.atPose3(x0).matrix(),
            values.atVector(v0),
            values.atPose3(x1).matrix(),
            values.atVector(v1),
            dt,
            want,
        )

    cb = guarded("constant_velocity", fn, 12, (6, 6, 6, 6))
    return gtsam.CustomFactor(
        gtsam.noiseModel.Gaussian.Covariance(cov), gtsam.KeyVector([x0, v0, x1, v1]), cb
    )


def velocity_prior(key: int, velocity: np.ndarray, sigmas: np.ndarray) -> gtsam.PriorFactorVector:
    """A native prior on a 6-vector velocity."""
    return gtsam.PriorFactorVector(
        key,
        np.asarray(velocity, dtype=np.float64),
        gtsam.noiseModel.Diagonal.Sigmas(_check_sigmas(sigmas, "velocity_prior", 6)),
    )
