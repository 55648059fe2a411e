"""Factor Jacobians against central differences on the manifold (GTSAM-style), NLL identities, guards."""

import math
import subprocess
import sys
import textwrap
import zlib

import gtsam
import numpy as np
import pytest

from fusion.factors import (
    FactorError,
    constant_velocity_covariance,
    constant_velocity_factor,
    gaussian_prior_factor,
    guarded,
    kos_factor,
    random_walk_covariance,
    random_walk_factor,
    velocity_prior,
    weak_pose_prior,
)
from fusion.likelihood import Calibration, KOSLikelihood
from kosnet.errors import SchemaError
from kosnet.geometry.se3 import exp_se3
from tests.fusion._cases import detection_inputs, random_cam_from_obj, singular_cam_from_objs
from tests.helpers import anisotropic_camera

KEY = gtsam.symbol("x", 0)


def numerical_whitened_jacobians(factor, values, eps=1e-6):
    """d(whitened error)/d(tangent) per key by central differences (Pose3 retract, vectors added)."""
    out = []
    for key in factor.keys():
        try:
            p = values.atPose3(key)
            dim = 6

            def shifted(d, p=p, key=key):
                v = gtsam.Values(values)
                v.update(key, p.retract(d))
                return v
        except RuntimeError:
            x = values.atVector(key)
            dim = x.size

            def shifted(d, x=x, key=key):
                v = gtsam.Values(values)
                v.update(key, x + d)
                return v

        J = np.zeros((factor.dim(), dim))
        for j in range(dim):
            d = np.zeros(dim)
            d[j] = eps
            J[:, j] = (factor.whitenedError(shifted(d)) - factor.whitenedError(shifted(-d))) / (2 * eps)
        out.append(J)
    return out


def analytic_whitened_jacobians(factor, values):
    A, _ = factor.linearize(values).jacobian()
    splits = np.cumsum([6] * (len(factor.keys()) - 1))
    return np.split(A, splits, axis=1)


def _likelihood(obj, cam_from_objs, rng, **kw):
    build_kw = {k: kw.pop(k) for k in ("outlier_prob", "calibration") if k in kw}
    inputs = detection_inputs(obj, cam_from_objs, rng, **kw)
    lik = KOSLikelihood.build(inputs, obj.bounding_radius, obj.north_point, **build_kw)
    W0 = inputs[0].world_from_camera
    return lik, W0 @ cam_from_objs[0]


CASES = ["random", "hidden_handle", "no_north", "outliers", "calibrated"] + list(singular_cam_from_objs())


@pytest.mark.parametrize("camera", [None, anisotropic_camera()], ids=["square", "anisotropic"])
@pytest.mark.parametrize("case", CASES)
def test_kos_factor_jacobian_matches_central_differences(case, camera, mug, can):
    rng = np.random.default_rng(zlib.crc32(case.encode()))  # hash(str) changes per process
    obj = mug
    poses = [random_cam_from_obj(rng) for _ in range(3)]
    kw = {} if camera is None else {"camera": camera}  # None: simulate's default (fx = fy)
    if case in singular_cam_from_objs():
        poses[0] = singular_cam_from_objs()[case]
    elif case == "hidden_handle":
        kw["handle_arc_rad"] = (-1.0, 0.8)
    elif case == "no_north":
        kw["north"] = False
    elif case == "outliers":
        kw["outlier_prob"] = 0.3
    elif case == "calibrated":
        kw["calibration"] = Calibration(temperature=1.7, north=0.5, inplane_x=0.3)
    lik, X_true = _likelihood(obj, poses, rng, **kw)
    factor = kos_factor(KEY, lik)
    for trial in range(4):
        X = X_true @ exp_se3(rng.normal(size=6) * [0.05, 0.05, 0.05, 0.005, 0.005, 0.005] * trial)
        values = gtsam.Values()
        values.insert(KEY, gtsam.Pose3(X))
        (A,) = analytic_whitened_jacobians(factor, values)
        (N,) = numerical_whitened_jacobians(factor, values)
        scale = 1.0 + np.abs(N).max()
        np.testing.assert_allclose(A, N, atol=2e-5 * scale, err_msg=f"{case}, {camera}, trial {trial}")


def test_symmetric_object_factor_is_finite_and_flat_in_yaw(can):
    rng = np.random.default_rng(3)
    lik, X = _likelihood(can, [random_cam_from_obj(rng) for _ in range(2)], rng)
    factor = kos_factor(KEY, lik)
    errs = []
    for psi in np.linspace(0, 2 * math.pi, 13):
        values = gtsam.Values()
        values.insert(KEY, gtsam.Pose3(X @ exp_se3([0, 0, psi, 0, 0, 0])))
        errs.append(factor.error(values))
        A, b = factor.linearize(values).jacobian()
        assert np.all(np.isfinite(A)) and np.all(np.isfinite(b))
        np.testing.assert_allclose(A[:, 2], 0.0, atol=1e-9)  # no information about the yaw
    np.testing.assert_allclose(errs, errs[0], atol=1e-9)


def test_factor_error_is_the_excess_nll_and_groups_add_up(mug):
    rng = np.random.default_rng(11)
    poses = [random_cam_from_obj(rng) for _ in range(3)]
    inputs = detection_inputs(mug, poses, rng)
    X = inputs[0].world_from_camera @ poses[0] @ exp_se3(rng.normal(size=6) * 0.02)
    values = gtsam.Values()
    values.insert(KEY, gtsam.Pose3(X))
    plain = KOSLikelihood.build(inputs, mug.bounding_radius, mug.north_point, outlier_prob=None)
    # 0.5 |r|^2 = NLL - its minimum, for each detection.
    np.testing.assert_allclose(
        kos_factor(KEY, plain).error(values), np.sum(plain.detection_nll(X[None]) - plain.nll_offset)
    )
    robust = KOSLikelihood.build(inputs, mug.bounding_radius, mug.north_point)
    group = kos_factor(KEY, robust)
    singles = [
        kos_factor(KEY, KOSLikelihood.build([d], mug.bounding_radius, mug.north_point)) for d in inputs
    ]
    assert group.error(values) == pytest.approx(sum(f.error(values) for f in singles), rel=1e-12)
    assert group.error(values) == pytest.approx(float(robust.nll(X[None])[0]), rel=1e-12)

    def info(f):
        A, _ = f.linearize(values).jacobian()
        return A.T @ A

    np.testing.assert_allclose(info(group), sum(info(f) for f in singles), rtol=1e-9, atol=1e-6)


def test_outlier_model_bounds_a_detection_nll(mug):
    rng = np.random.default_rng(5)
    inputs = detection_inputs(mug, [random_cam_from_obj(rng)], rng)
    lik = KOSLikelihood.build(inputs, mug.bounding_radius, mug.north_point, outlier_prob=0.05)
    X = inputs[0].world_from_camera @ np.eye(4)
    X[:3, 3] = inputs[0].world_from_camera[:3, :3] @ [0.3, 0.2, 1.5] + inputs[0].world_from_camera[:3, 3]
    s = lik.excess_nll(X[None])[0, 0]
    assert s > 100.0
    assert lik.nll(X[None])[0] == pytest.approx(lik.tau[0] + math.log1p(math.exp(-lik.tau[0])), abs=1e-6)
    assert lik.inlier_probability(X[None])[0, 0] < 1e-6


def test_gaussian_prior_factor_is_the_native_prior_at_world_from_camera_times_cam_from_object():
    rng = np.random.default_rng(2)
    W, C = exp_se3(rng.normal(size=6)), exp_se3(rng.normal(size=6))
    cov = np.diag([0.01, 0.02, 0.03, 1e-4, 2e-4, 3e-4])
    f = gaussian_prior_factor(KEY, W, C, cov)
    values = gtsam.Values()
    X = W @ C @ exp_se3(rng.normal(size=6) * 0.01)
    values.insert(KEY, gtsam.Pose3(X))
    xi = gtsam.Pose3(W @ C).localCoordinates(gtsam.Pose3(X))
    assert f.error(values) == pytest.approx(0.5 * xi @ np.linalg.solve(cov, xi), rel=1e-9)
    for bad in (np.diag([1.0, 1, 1, 1, 1, -1]), np.full((6, 6), np.nan), np.zeros((6, 6)), np.eye(5)):
        with pytest.raises(SchemaError, match="pose_covariance"):
            gaussian_prior_factor(KEY, W, C, bad)


def test_constant_velocity_factor_jacobians_match_central_differences():
    rng = np.random.default_rng(4)
    x0, v0, x1, v1 = (gtsam.symbol(c, i) for c, i in (("x", 0), ("v", 0), ("x", 1), ("v", 1)))
    f = constant_velocity_factor(x0, v0, x1, v1, 0.05, 0.5, 0.2)
    for _ in range(5):
        values = gtsam.Values()
        values.insert(x0, gtsam.Pose3(exp_se3(rng.normal(size=6))))
        values.insert(x1, gtsam.Pose3(exp_se3(rng.normal(size=6))))
        values.insert(v0, rng.normal(size=6))
        values.insert(v1, rng.normal(size=6))
        A = np.hstack(analytic_whitened_jacobians(f, values))
        N = np.hstack([numerical_whitened_jacobians(f, values)[i] for i in range(4)])
        np.testing.assert_allclose(A, N, atol=1e-5 * (1 + np.abs(N).max()))


@pytest.mark.parametrize("dt", [0.5, 1.0 / 30.0])
def test_random_walk_noise_scales_with_dt(dt):
    # docs/tracking.md: w ~ N(0, diag(q_rot^2 I3, q_m^2 I3) dt), [omega, v] order.
    expected = np.diag([0.2**2 * dt] * 3 + [0.1**2 * dt] * 3)
    np.testing.assert_allclose(random_walk_covariance(dt, 0.2, 0.1), expected, rtol=1e-12)
    f = random_walk_factor(1, 2, dt, 0.2, 0.1)
    assert isinstance(f, gtsam.BetweenFactorPose3)
    assert list(f.keys()) == [1, 2] and f.measured().equals(gtsam.Pose3(), 0.0)
    np.testing.assert_allclose(f.noiseModel().covariance(), expected, rtol=1e-9)


def _white_noise_acceleration(dt, q):
    """[[q dt^3/3, q dt^2/2], [q dt^2/2, q dt]] per tangent component (docs/tracking.md), written out."""
    cov = np.zeros((12, 12))
    for i, qi in enumerate(q):
        cov[i, i] = qi * dt**3 / 3.0
        cov[i, i + 6] = cov[i + 6, i] = qi * dt**2 / 2.0
        cov[i + 6, i + 6] = qi * dt
    return cov


@pytest.mark.parametrize("dt", [0.05, 0.7])
def test_constant_velocity_covariance_is_the_white_noise_acceleration_closed_form(dt):
    # q_i is the acceleration density squared: over dt = 1 the velocity's std is accel (docs).
    expected = _white_noise_acceleration(dt, [1.3**2] * 3 + [0.2**2] * 3)
    np.testing.assert_allclose(constant_velocity_covariance(dt, 1.3, 0.2), expected, rtol=1e-12, atol=0.0)
    f = constant_velocity_factor(1, 2, 3, 4, dt, 1.3, 0.2)
    np.testing.assert_allclose(f.noiseModel().covariance(), expected, rtol=1e-7, atol=1e-15)
    # min_noise_dt_s: the noise is that of a 0.8 s step, while the prediction keeps the real dt.
    floored = constant_velocity_factor(1, 2, 3, 4, dt, 1.3, 0.2, min_noise_dt_s=0.8)
    np.testing.assert_allclose(
        floored.noiseModel().covariance(), constant_velocity_covariance(0.8, 1.3, 0.2), rtol=1e-7, atol=1e-15
    )
    xi, v = np.array([0.1, -0.2, 0.05, 0.3, 0.0, -0.1]), np.array([0.5, 0.1, -0.3, 0.2, 0.4, -0.6])
    values = gtsam.Values()
    values.insert(1, gtsam.Pose3())
    values.insert(3, gtsam.Pose3(exp_se3(xi)))
    values.insert(2, v)
    values.insert(4, v)
    np.testing.assert_allclose(floored.unwhitenedError(values), np.r_[xi - dt * v, np.zeros(6)], atol=1e-12)


def test_weak_pose_prior_and_velocity_prior_hold_their_mean_and_sigmas():
    rng = np.random.default_rng(6)
    X = exp_se3(rng.normal(size=6))
    f = weak_pose_prior(KEY, X, 0.3, 0.02)
    assert list(f.keys()) == [KEY]
    np.testing.assert_allclose(f.prior().matrix(), X, atol=1e-12)
    np.testing.assert_allclose(f.noiseModel().sigmas(), [0.3] * 3 + [0.02] * 3, rtol=1e-12)
    values = gtsam.Values()
    xi = rng.normal(size=6) * 0.01
    values.insert(KEY, gtsam.Pose3(X @ exp_se3(xi)))
    sig = np.array([0.3] * 3 + [0.02] * 3)
    assert f.error(values) == pytest.approx(0.5 * np.sum((xi / sig) ** 2), rel=1e-6)

    key = gtsam.symbol("v", 0)
    mean, sigmas = rng.normal(size=6), np.array([0.5, 0.6, 0.7, 0.01, 0.02, 0.03])
    g = velocity_prior(key, mean, sigmas)
    assert list(g.keys()) == [key]
    np.testing.assert_allclose(g.prior(), mean, rtol=0.0, atol=0.0)
    np.testing.assert_allclose(g.noiseModel().sigmas(), sigmas, rtol=1e-12)
    values = gtsam.Values()
    dv = rng.normal(size=6) * 0.1
    values.insert(key, mean + dv)
    assert g.error(values) == pytest.approx(0.5 * np.sum((dv / sigmas) ** 2), rel=1e-9)


def test_guard_turns_bad_shapes_and_nans_into_python_errors():
    def bad_shape(values, want):
        return np.zeros(3), [np.zeros((2, 6))] if want else None

    def bad_value(values, want):
        return np.array([np.nan, 0.0, 0.0]), None

    for fn, message in ((bad_shape, "Jacobian 0"), (bad_value, "finite")):
        cb = guarded("test", fn, 3, (6,))
        factor = gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(3), gtsam.KeyVector([KEY]), cb)
        values = gtsam.Values()
        values.insert(KEY, gtsam.Pose3())
        with pytest.raises(FactorError, match=message):
            factor.linearize(values)


def test_guarded_factor_inside_levenberg_marquardt_raises_in_a_child_process():
    # In a child process, so that a regression to a segfault shows as a failed test, not a dead run.
    code = textwrap.dedent(
        """
        import gtsam, numpy as np
        from fusion.factors import FactorError, guarded
        cb = guarded("bad", lambda values, want: (np.ones(6), [np.zeros((6, 5))] if want else None), 6, (6,))
        g = gtsam.NonlinearFactorGraph()
        g.add(gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(6), gtsam.KeyVector([1]), cb))
        v = gtsam.Values(); v.insert(1, gtsam.Pose3())
        try:
            gtsam.LevenbergMarquardtOptimizer(g, v, gtsam.LevenbergMarquardtParams()).optimize()
        except FactorError as err:
            print("raised:", err)
        """
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "raised: bad: Jacobian 0: expected shape (6, 6), found (6, 5)" in out.stdout
