"""Multi-view fusion of a static scene: ``fuse(views) -> {instance name: FusedEstimate}``.

For each object name, detections are associated into instances across views
(:mod:`fusion.association`). Each instance is solved for one ``world_from_object`` (cameras known):

1. **Hypotheses**: every detection's histogram modes (2 elevations x 4 azimuths x 3 in-plane-x
   angles, plus the north point's in-plane-z) give rotations through the inverse KOS map; their
   translation is the instance's triangulated centre. Gaussian priors contribute their means.
2. **Scoring**: the total robust NLL of every hypothesis over every detection, in one vectorised
   numpy pass.
3. **Refinement**: Levenberg-Marquardt (GTSAM) from the best few distinct hypotheses; the lowest
   final NLL wins.
4. **Covariance**: ``gtsam.Marginals`` with a weak prior at the estimate (``weak_pose_prior``), so that
   an unobservable direction (a symmetric object's yaw, a hidden handle) gets a uniform-like spread
   instead of "Indeterminate linear system".
5. **Yaw posterior**: 72 bins over ``X Rz(5k deg)``. Histogram likelihood: a Laplace approximation of
   the marginal, per bin: the other five tangent directions are re-optimised by vectorised
   Gauss-Newton and integrated out with their Hessian's determinant. Gaussian priors: the wrapped
   normal of the marginal yaw variance. Where the yaw posterior is wider than the local curvature
   says (a flat arc), the covariance's yaw direction is widened to match (:func:`widen_yaw`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import gtsam
import numpy as np

from fusion.association import CHI2_3DOF_999, DetectionRef, associate, centre_position, instance_names
from fusion.factors import weak_pose_prior
from fusion.lie import exp_se3_batch, rot_z_batch
from fusion.likelihood import Calibration, DetectionInput
from fusion.problem import GaussianProblem, HistogramProblem, Problem
from kosnet.errors import KosnetError, ObjectError, SchemaError, check_int, check_real, field_error
from kosnet.geometry.se3 import rotation_angle
from kosnet.objects import BUILTIN_OBJECTS, ObjectModel, load_object
from kosnet.schema import YAW_BINS, FusedEstimate, View, ViewFit, parse_views

__all__ = [
    "FusionConfig",
    "LIKELIHOODS",
    "fuse",
    "fuse_instance",
    "build_problem",
    "resolve_object",
    "cluster_detections",
    "solve_pose",
    "marginal_covariance",
    "yaw_posterior",
    "SolveResult",
    "batched_levenberg_marquardt",
    "widen_yaw",
    "floor_covariance",
]

LIKELIHOODS = ("histogram", "gaussian")
_KEY = gtsam.symbol("x", 0)
_OBJECT_CACHE: dict[str, ObjectModel] = {}


@dataclass(frozen=True)
class FusionConfig:
    """Settings of :func:`fuse` (defaults are the ones the tests and benchmarks use).

    Attributes:
        calibration: temperature and per-term weights of the KOS likelihood (see ``Calibration``);
            the temperature also scales Gaussian prior covariances.
        outlier_prob: prior probability that a detection is an outlier (uniform model); 0 disables.
        singular_width_rad: width of the fade-out of azimuth / in-plane-x near their singularities.
        refine_hypotheses: how many distinct best-scoring hypotheses Levenberg-Marquardt refines.
        distinct_rad: hypotheses closer than this in rotation count as one.
        max_iterations: Levenberg-Marquardt iteration cap.
        weak_prior_rot_rad, weak_prior_m: the weak prior that keeps Marginals well posed.
        association_gate: Mahalanobis-squared gate of the 3D association.
        association_floor_fraction: model-error floor of a centre's 3D position, in bounding radii.
        yaw_gauss_newton_steps: Gauss-Newton steps per yaw bin in the Laplace yaw posterior.
    """

    calibration: Calibration = field(default_factory=Calibration)
    outlier_prob: float = 0.05
    singular_width_rad: float = math.radians(8.0)
    refine_hypotheses: int = 3
    distinct_rad: float = math.radians(10.0)
    max_iterations: int = 50
    weak_prior_rot_rad: float = math.pi / math.sqrt(3.0)
    weak_prior_m: float = 10.0
    association_gate: float = CHI2_3DOF_999
    association_floor_fraction: float = 0.25
    yaw_gauss_newton_steps: int = 1

    def __post_init__(self) -> None:
        if not isinstance(self.calibration, Calibration):
            raise field_error(KosnetError, "calibration", "a Calibration", self.calibration)
        check_real(KosnetError, "outlier_prob", self.outlier_prob, at_least=0.0, below=1.0)
        check_int(KosnetError, "refine_hypotheses", self.refine_hypotheses, at_least=1)
        check_int(KosnetError, "max_iterations", self.max_iterations, at_least=1)
        check_int(KosnetError, "yaw_gauss_newton_steps", self.yaw_gauss_newton_steps, at_least=0)
        # These become noise-model sigmas, fade widths and a chi-square gate: NaN, 0 or inf would
        # whiten to NaN or cluster nothing.
        for name in (
            "singular_width_rad",
            "distinct_rad",
            "weak_prior_rot_rad",
            "weak_prior_m",
            "association_gate",
            "association_floor_fraction",
        ):
            check_real(KosnetError, name, getattr(self, name), above=0.0)


@dataclass(frozen=True)
class SolveResult:
    """The MAP of one instance: pose (4, 4), final robust excess NLL, LM iterations, refined runs."""

    world_from_object: np.ndarray
    nll: float
    iterations: int
    runs: int


def resolve_object(name: str, objects: Mapping[str, ObjectModel] | None, field: str) -> ObjectModel:
    """The model for a detection's object name: from ``objects``, else a built-in (cached)."""
    if objects is not None and name in objects:
        return objects[name]
    if name in BUILTIN_OBJECTS:
        if name not in _OBJECT_CACHE:
            _OBJECT_CACHE[name] = load_object(name)
        return _OBJECT_CACHE[name]
    known = sorted(set(objects or ()) | set(BUILTIN_OBJECTS))
    raise ObjectError(
        f"{field}: unknown object {name!r}; expected one of {', '.join(known)} "
        "(from Python, fuse and Tracker take objects={name: ObjectModel})",
        field=field,
    )


def cluster_detections(
    parsed: Sequence[View], objects: Mapping[str, ObjectModel] | None, config: FusionConfig
) -> dict[str, tuple[ObjectModel, list[Any]]]:
    """Group every detection by object name, then into instances by 3D consistency of their centres.

    Returns:
        name -> (its ObjectModel, the association clusters of that object's detections).
    """
    by_name: dict[str, list[tuple[int, int]]] = {}
    for v, view in enumerate(parsed):
        for i, det in enumerate(view.detections):
            by_name.setdefault(det.object, []).append((v, i))
    out: dict[str, tuple[ObjectModel, list[Any]]] = {}
    for name, members in by_name.items():
        v0, i0 = members[0]
        obj = resolve_object(name, objects, f"views[{v0}].detections[{i0}].object")
        refs = []
        for v, i in members:
            d, view = parsed[v].detections[i], parsed[v]
            p, c = centre_position(
                d.center_px,
                d.center_cov_px2,
                d.radius_px,
                d.radius_std_px,
                view.camera,
                view.world_from_camera,
                obj.bounding_radius,
                config.association_floor_fraction,
            )
            refs.append(DetectionRef(v, i, d.score, p, c))
        out[name] = (obj, associate(refs, config.association_gate))
    return out


def build_problem(
    items: Sequence[tuple[View, Any, str]], obj: ObjectModel, likelihood: str, config: FusionConfig
) -> Problem:
    """The evidence of one instance from its ``(view, detection, field)`` items."""
    inputs = [DetectionInput.from_schema(v, d, f) for v, d, f in items]
    if likelihood == "histogram":
        return HistogramProblem(
            inputs,
            obj.bounding_radius,
            obj.north_point,
            calibration=config.calibration,
            outlier_prob=config.outlier_prob,
            singular_width_rad=config.singular_width_rad,
        )
    missing = [f for _, d, f in items if not d.has_pose_prior]
    if missing:
        raise field_error(
            SchemaError,
            f"{missing[0]}.pose_covariance",
            "cam_from_object and pose_covariance for likelihood='gaussian'",
            None,
        )
    return GaussianProblem(
        inputs,
        [d.cam_from_object for _, d, _ in items],
        [d.pose_covariance for _, d, _ in items],
        outlier_prob=config.outlier_prob,
        temperature=config.calibration.temperature,
    )


def _lm(
    factors: Sequence[gtsam.NonlinearFactor], X0: np.ndarray, max_iterations: int
) -> tuple[np.ndarray, float, int]:
    graph = gtsam.NonlinearFactorGraph()
    for f in factors:
        graph.add(f)
    values = gtsam.Values()
    values.insert(_KEY, gtsam.Pose3(X0))
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(int(max_iterations))
    # The error is an NLL in nats: changes below 1e-5 nats are far below its meaning.
    params.setRelativeErrorTol(1e-6)
    params.setAbsoluteErrorTol(1e-5)
    opt = gtsam.LevenbergMarquardtOptimizer(graph, values, params)
    result = opt.optimize()
    return result.atPose3(_KEY).matrix(), float(graph.error(result)), int(opt.iterations())


def batched_levenberg_marquardt(
    problem: HistogramProblem, X0: np.ndarray, max_iterations: int = 30, tol_nll: float = 1e-3
) -> tuple[np.ndarray, np.ndarray, int]:
    """Levenberg-Marquardt on K poses at once (numpy, vectorised over the hypotheses).

    Each iteration evaluates all K residual stacks and Jacobians in one call, solves the K damped
    6x6 normal equations, and accepts per hypothesis the steps that lower its robust NLL (the damping
    shrinks on success and grows on failure, as in GTSAM's LM).

    Returns:
        (poses (K, 4, 4), final NLL (K,), iterations).
    """
    X = np.array(X0, dtype=np.float64)
    nll = problem.nll(X)
    lam = np.full(X.shape[0], 1e-4)
    active = np.ones(X.shape[0], dtype=bool)
    it = 0
    while it < max_iterations:
        it += 1
        idx = np.flatnonzero(active)
        r, J = problem.residuals(X[idx], jacobians=True)
        H = np.einsum("nki,nkj->nij", J, J)
        g = np.einsum("nki,nk->ni", J, r)
        diag = np.diagonal(H, axis1=-2, axis2=-1)
        Hd = H + (lam[idx, None] * np.maximum(diag, 1e-9))[..., None] * np.eye(6)
        delta = -np.linalg.solve(Hd, g[..., None])[..., 0]
        Xn = X[idx] @ exp_se3_batch(delta)
        nll_n = problem.nll(Xn)
        ok = nll_n < nll[idx]
        gain = nll[idx] - nll_n
        X[idx[ok]] = Xn[ok]
        nll[idx[ok]] = nll_n[ok]
        lam[idx] = np.where(ok, lam[idx] * 0.1, lam[idx] * 10.0)
        small_step = np.abs(delta).max(axis=1) < 1e-10
        # Stop a hypothesis when a step gains less than tol_nll nats (flat valleys, such as a hidden
        # handle's arc, would otherwise creep on), or when the damping has grown without success.
        done = (ok & (gain < tol_nll)) | (~ok & (lam[idx] > 1e5)) | small_step
        active[idx[done]] = False
        if not active.any():
            break
    return X, nll, it


def _refine(problem: Problem, X0: np.ndarray, config: FusionConfig) -> tuple[np.ndarray, float, int]:
    """GTSAM Levenberg-Marquardt from X0 (for Gaussian priors: max-mixture re-assignment loop)."""
    if isinstance(problem, HistogramProblem):
        X, _, it = _lm(problem.factors(_KEY), X0, config.max_iterations)
        return X, float(problem.nll(X[None])[0]), it
    # Max-mixture: solve with the inliers at the current pose until the assignment settles.
    X, total = X0, 0
    keep = problem.inliers(X0)
    for _ in range(4):
        X, _, it = _lm(problem.factors(_KEY, X), X, config.max_iterations)
        total += it
        new_keep = problem.inliers(X)
        if np.array_equal(new_keep, keep):
            break
        keep = new_keep
    return X, float(problem.nll(X[None])[0]), total


def solve_pose(problem: Problem, position: np.ndarray | None, config: FusionConfig) -> SolveResult:
    """Multi-hypothesis MAP of one instance.

    The hypotheses are scored in one vectorised pass; the best ``refine_hypotheses`` distinct ones
    are refined together (histogram likelihood: :func:`batched_levenberg_marquardt`; Gaussian
    priors: GTSAM LM each), and the best result is polished by GTSAM's Levenberg-Marquardt on the
    factor graph itself.

    Args:
        problem: the instance's evidence.
        position: (3,) triangulated centre used as every hypothesis' translation, or None to keep
            each hypothesis' own.
        config: fusion settings.
    """
    hyps = problem.hypotheses()
    if position is not None:
        tri = hyps.copy()
        tri[:, :3, 3] = position
        hyps = np.concatenate([tri, hyps])
    scores = problem.nll(hyps)
    picked: list[np.ndarray] = []
    for i in np.argsort(scores, kind="stable"):
        R = hyps[i, :3, :3]
        if all(rotation_angle(R, P[:3, :3]) > config.distinct_rad for P in picked):
            picked.append(hyps[i])
        if len(picked) >= config.refine_hypotheses:
            break
    if isinstance(problem, HistogramProblem):
        Xs, nlls, it0 = batched_levenberg_marquardt(problem, np.stack(picked), config.max_iterations)
        X, nll, it = _refine(problem, Xs[int(np.argmin(nlls))], config)
        return SolveResult(X, nll, it0 + it, len(picked))
    best: tuple[np.ndarray, float, int] | None = None
    for X0 in picked:
        X, nll, it = _refine(problem, X0, config)
        if best is None or nll < best[1] - 1e-9:
            best = (X, nll, it)
    if best is None:  # pragma: no cover - hypotheses() always returns at least one pose
        raise KosnetError("fusion: no pose hypothesis")
    return SolveResult(best[0], best[1], best[2], len(picked))


def marginal_covariance(problem: Problem, world_from_object: np.ndarray, config: FusionConfig) -> np.ndarray:
    """(6, 6) covariance of ``world_from_object`` from ``gtsam.Marginals`` (with the weak prior).

    Should GTSAM still find the system indeterminate (a numerically extreme detection, such as a
    bounding circle that puts the camera on the object's sphere), the covariance is computed from the
    linearised information matrix with its eigenvalues floored at the weak prior's.
    """
    graph = gtsam.NonlinearFactorGraph()
    for f in problem.factors(_KEY, world_from_object):
        graph.add(f)
    graph.add(weak_pose_prior(_KEY, world_from_object, config.weak_prior_rot_rad, config.weak_prior_m))
    values = gtsam.Values()
    values.insert(_KEY, gtsam.Pose3(world_from_object))
    try:
        cov = np.asarray(gtsam.Marginals(graph, values).marginalCovariance(_KEY))
    except RuntimeError:
        H, _ = graph.linearize(values).hessian()
        H = 0.5 * (H[:6, :6] + H[:6, :6].T)
        w, V = np.linalg.eigh(np.where(np.isfinite(H), H, 0.0))
        floor = min(config.weak_prior_rot_rad, config.weak_prior_m) ** -2
        cov = (V / np.maximum(w, floor)) @ V.T
    return floor_covariance(0.5 * (cov + cov.T))


def floor_covariance(covariance: np.ndarray, relative: float = 1e-10) -> np.ndarray:
    """The covariance with its eigenvalues raised to ``relative * max(1, trace)``.

    Variances that small (micrometres, microradians) carry no meaning, and the floor keeps the
    reported matrix positive definite in the sense of ``validate_covariance``.
    """
    w, V = np.linalg.eigh(covariance)
    floor = relative * max(1.0, float(np.trace(covariance)))
    if w[0] >= floor:
        return covariance
    out = (V * np.maximum(w, floor)) @ V.T
    return 0.5 * (out + out.T)


_OTHER = np.array([0, 1, 3, 4, 5])
YAW_PRUNE_NATS = 50.0


def yaw_posterior(
    problem: Problem,
    world_from_object: np.ndarray,
    covariance: np.ndarray,
    config: FusionConfig,
    bins: int = YAW_BINS,
) -> np.ndarray:
    """(bins,) posterior over ``X Rz(2 pi k / bins)``, summing to 1 (bin 0 is the estimate).

    Histogram likelihood: per bin, Gauss-Newton on the other five tangent directions (vectorised
    over the bins), then log p_k = -NLL_k - 0.5 log det H_k (Laplace); bins whose slice NLL is more
    than ``YAW_PRUNE_NATS`` above the best are not refined (their mass is below e^-50). Gaussian
    priors: the wrapped normal of the yaw marginal ``covariance[2, 2]``.
    """
    psi = 2.0 * math.pi * np.arange(bins) / bins
    if not isinstance(problem, HistogramProblem):
        wrapped = (psi + math.pi) % (2.0 * math.pi) - math.pi
        var = float(covariance[2, 2])
        logp = np.logaddexp.reduce(
            [-0.5 * (wrapped + 2.0 * math.pi * j) ** 2 / var for j in range(-3, 4)], axis=0
        )
    else:
        X = np.asarray(world_from_object)[None] @ rot_z_batch(psi)
        prior = np.array([config.weak_prior_rot_rad**-2] * 2 + [config.weak_prior_m**-2] * 3)
        nll = problem.nll(X)
        # Bins whose slice NLL is this far above the best carry no mass (e^-50); only the others are
        # re-optimised. For a well-seen object that is a handful of bins out of 72.
        live = np.flatnonzero(nll < nll.min() + YAW_PRUNE_NATS)
        Xl, nll_l = X[live], nll[live]
        H = None
        for step in range(int(config.yaw_gauss_newton_steps) + 1):
            r, J = problem.residuals(Xl, jacobians=True)
            Jo = J[..., _OTHER]
            H = np.einsum("nki,nkj->nij", Jo, Jo) + np.diag(prior)
            if step == config.yaw_gauss_newton_steps:
                break
            g = np.einsum("nki,nk->ni", Jo, r)
            delta = -np.linalg.solve(H, g[..., None])[..., 0]
            xi = np.zeros((live.size, 6))
            xi[:, _OTHER] = delta
            Xn = Xl @ exp_se3_batch(xi)
            nll_n = problem.nll(Xn)
            better = nll_n < nll_l
            Xl = np.where(better[:, None, None], Xn, Xl)
            nll_l = np.where(better, nll_n, nll_l)
        logdet = np.linalg.slogdet(H)[1]
        logp = -nll - 0.5 * float(np.max(logdet))
        logp[live] = -nll_l - 0.5 * logdet
    p = np.exp(logp - logp.max())
    return p / p.sum()


def widen_yaw(covariance: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """Widen the covariance's yaw direction to the yaw posterior's second moment, if that is larger.

    ``Marginals`` sees only the local curvature at the MAP; inside a flat arc (a hidden handle) that is
    far narrower than the posterior. With m2 = E[psi^2] under ``yaw`` (psi wrapped to (-pi, pi]), the
    yaw variance is raised to m2 and the other directions follow by their regression on the yaw:
    ``cov + (m2 - c_yy) c c^T / c_yy^2`` with c = cov[:, 2]. A sharp posterior is left as it is.
    """
    psi = 2.0 * math.pi * np.arange(yaw.shape[0]) / yaw.shape[0]
    psi = (psi + math.pi) % (2.0 * math.pi) - math.pi
    m2 = float(yaw @ psi**2)
    c = covariance[:, 2]
    if m2 <= c[2]:
        return covariance
    out = covariance + (m2 - c[2]) * np.outer(c, c) / c[2] ** 2
    return 0.5 * (out + out.T)


def fuse_instance(
    name: str,
    items: Sequence[tuple[View, Any, str]],
    view_indices: Sequence[int],
    n_views: int,
    obj: ObjectModel,
    *,
    likelihood: str = "histogram",
    config: FusionConfig | None = None,
    position: np.ndarray | None = None,
) -> FusedEstimate:
    """Fuse the detections ``items`` (one instance) into a :class:`FusedEstimate` called ``name``.

    Args:
        items: ``(view, detection, field)`` of the instance, at most one per view.
        view_indices: the input index of each item's view. n_views: the number of input views.
        position: (3,) triangulated centre for the hypotheses (None: each hypothesis' own).
    """
    t0 = time.perf_counter()
    cfg = config or FusionConfig()
    problem = build_problem(items, obj, likelihood, cfg)
    sol = solve_pose(problem, position, cfg)
    X = sol.world_from_object
    cov = marginal_covariance(problem, X, cfg)
    yaw = yaw_posterior(problem, X, cov, cfg)
    cov = floor_covariance(widen_yaw(cov, yaw))
    det_nll, inlier = problem.fit(X)
    fits = [ViewFit(0.0, False) for _ in range(n_views)]
    for m, v in enumerate(view_indices):
        fits[v] = ViewFit(float(det_nll[m]), bool(inlier[m]))
    return FusedEstimate(
        object=name,
        world_from_object=X,
        covariance=cov,
        yaw_posterior=yaw,
        views=fits,
        iterations=sol.iterations,
        time_s=time.perf_counter() - t0,
    )


def fuse(
    views: Any,
    objects: Mapping[str, ObjectModel] | None = None,
    *,
    likelihood: str = "histogram",
    config: FusionConfig | None = None,
) -> dict[str, FusedEstimate]:
    """Fuse the detections of several calibrated views of a static scene (DESIGN section 9).

    Args:
        views: kos-detections/1 documents (parsed JSON: a list, or one document) or
            ``kosnet.schema.View`` objects; validated before anything reaches GTSAM.
        objects: object name -> ``ObjectModel``; built-ins (``mug``, ``plate``, ``can``, ``box``) are
            loaded on demand.
        likelihood: ``"histogram"`` (the KOS likelihood factor, default) or ``"gaussian"`` (each
            detection's ``cam_from_object`` / ``pose_covariance`` as a ``PriorFactorPose3``).
        config: solver settings (:class:`FusionConfig`).

    Returns:
        One :class:`~kosnet.schema.FusedEstimate` per instance: ``"mug"``, ``"mug#2"``, ... (objects in
        order of first appearance; an object's instances by support: the most inlier views first);
        each has one ``ViewFit`` per input view (``nll`` 0 and
        ``inlier`` False for a view without a detection of that instance).

    Raises:
        SchemaError / CameraError / PoseError: a malformed document, naming the field.
        ObjectError: an unknown object name.

    Example:
        >>> import numpy as np
        >>> from fusion.simulate import simulate_scene
        >>> from kosnet.objects import load_object
        >>> scene = simulate_scene(load_object("mug"), 3, np.random.default_rng(0))
        >>> est = fuse(scene.views)["mug"]
        >>> est.covariance.shape, len(est.views)
        ((6, 6), 3)
    """
    if likelihood not in LIKELIHOODS:
        raise field_error(KosnetError, "likelihood", '"histogram" or "gaussian"', likelihood)
    cfg = config or FusionConfig()
    parsed = parse_views(views)
    out: dict[str, FusedEstimate] = {}
    for name, (obj, clusters) in cluster_detections(parsed, objects, cfg).items():
        estimates = []
        for inst, cluster in zip(instance_names(name, len(clusters)), clusters, strict=True):
            items = [
                (parsed[m.view], parsed[m.view].detections[m.index], f"views[{m.view}].detections[{m.index}]")
                for m in cluster.members
            ]
            estimates.append(
                fuse_instance(
                    inst,
                    items,
                    [m.view for m in cluster.members],
                    len(parsed),
                    obj,
                    likelihood=likelihood,
                    config=cfg,
                    position=cluster.position,
                )
            )
        # Name the instances by their support after the solve: the most inlier views first (then
        # the lower NLL of those), so that a cluster that a false detection joined and that the
        # solver then mostly rejected does not take the plain name from the well-supported one.
        estimates.sort(key=_support_order)
        for inst, est in zip(instance_names(name, len(estimates)), estimates, strict=True):
            out[inst] = replace(est, object=inst)
    return out


def _support_order(est: FusedEstimate) -> tuple[int, float]:
    inliers = [v for v in est.views if v.inlier]
    return (-len(inliers), sum(v.nll for v in inliers))
