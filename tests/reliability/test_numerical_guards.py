"""Numerical guards: covariances are validated before they become noise models, every CustomFactor
sits behind the guard, a Marginals failure is handled, and extreme poses (very near, very far, at the
image border, at singular angles) give finite results or a clear KosnetError through kos_from_pose,
fuse and decode."""

from __future__ import annotations

import ast
import math

import gtsam
import numpy as np
import pytest

from fusion import FusionConfig, Tracker, fuse
from fusion.factors import (
    FactorError,
    constant_velocity_covariance,
    gaussian_prior_factor,
    guarded,
    random_walk_covariance,
    velocity_prior,
    weak_pose_prior,
)
from fusion.simulate import simulate_detection, simulate_scene
from kosnet.errors import KosnetError
from kosnet.geometry import CameraIntrinsics, kos_from_pose, pose_from_kos
from kosnet.objects import load_object
from tests.helpers import look_at_pose

from .conftest import REPO

CAM = CameraIntrinsics(600.0, 600.0, 319.5, 239.5, 640, 480)


@pytest.fixture(scope="module")
def mug():
    return load_object("mug")


# ---------------------------------------------------------------- noise models and CustomFactors
def _calls(name: str) -> list[tuple[str, ast.Call, ast.FunctionDef | None]]:
    out = []
    for path in sorted((REPO / "fusion").rglob("*.py")):
        tree = ast.parse(path.read_text(), str(path))
        for fn in [n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)] + [None]:
            body = ast.walk(fn) if fn is not None else ast.iter_child_nodes(tree)
            for node in body:
                if (
                    isinstance(node, ast.Call)
                    and isinstance(node.func, ast.Attribute)
                    and node.func.attr == name
                ):
                    out.append((f"{path.relative_to(REPO)}:{node.lineno}", node, fn))
    # a call inside a function is also reached from enclosing scopes: keep the innermost
    seen, unique = set(), []
    for where, node, fn in sorted(out, key=lambda t: -1 if t[2] is None else t[2].lineno, reverse=True):
        if id(node) not in seen:
            seen.add(id(node))
            unique.append((where, node, fn))
    return unique


def _source_of(arg: ast.expr, fn: ast.FunctionDef | None) -> str | None:
    """The function whose result ``arg`` is: a direct call, or a name assigned from one in ``fn``."""
    if isinstance(arg, ast.Call):
        f = arg.func
        return f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", None)
    if isinstance(arg, ast.Name) and fn is not None:
        for node in ast.walk(fn):
            if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == arg.id for t in node.targets):
                return _source_of(node.value, fn)
    return None


def test_every_custom_factor_callback_is_guarded():
    calls = _calls("CustomFactor")
    assert calls, "no CustomFactor found"
    for where, node, fn in calls:
        assert _source_of(node.args[2], fn) == "guarded", f"{where}: CustomFactor without guarded()"


def test_every_gaussian_noise_model_gets_a_validated_covariance():
    validated = {"validate_covariance", "random_walk_covariance", "constant_velocity_covariance"}
    calls = [c for c in _calls("Covariance")]
    assert calls
    for where, node, fn in calls:
        assert _source_of(node.args[0], fn) in validated, (
            f"{where}: Gaussian.Covariance of an unchecked matrix"
        )
    for where, node, fn in _calls("Sigmas"):
        assert _source_of(node.args[0], fn) == "_check_sigmas", (
            f"{where}: Diagonal.Sigmas of unchecked sigmas"
        )


BAD_COVARIANCES = {
    "singular": np.diag([1e-2] * 5 + [0.0]),
    "nan": np.full((6, 6), np.nan),
    "asymmetric": np.eye(6) + np.triu(np.ones((6, 6)), 1),
    "indefinite": np.diag([1.0, 1.0, 1.0, 1.0, 1.0, -1.0]),
    "wrong-shape": np.eye(3),
}


@pytest.mark.parametrize("name", list(BAD_COVARIANCES))
def test_bad_covariances_never_reach_gtsam(name):
    with pytest.raises(KosnetError, match="pose_covariance"):
        gaussian_prior_factor(1, np.eye(4), np.eye(4), BAD_COVARIANCES[name])


@pytest.mark.parametrize("dt", [math.nan, math.inf, 1e120])
def test_motion_noise_with_a_bad_time_step_is_refused(dt):
    with pytest.raises(KosnetError, match="dt_s"):
        constant_velocity_covariance(dt, 1.0, 0.1)
    if math.isfinite(dt):
        assert np.all(np.isfinite(random_walk_covariance(dt, 0.2, 0.02)))
    else:
        with pytest.raises(KosnetError, match="dt_s"):
            random_walk_covariance(dt, 0.2, 0.02)


@pytest.mark.parametrize("sigma", [math.nan, 0.0, -1.0, math.inf])
def test_prior_sigmas_are_checked(sigma):
    with pytest.raises(KosnetError, match="sigmas"):
        weak_pose_prior(1, np.eye(4), sigma, 1.0)
    with pytest.raises(KosnetError, match="sigmas"):
        velocity_prior(1, np.zeros(6), np.array([sigma] * 6))
    with pytest.raises(KosnetError, match="weak_prior_m"):
        FusionConfig(weak_prior_m=sigma)


def test_guard_refuses_a_missing_jacobian():
    cb = guarded("missing", lambda values, want: (np.zeros(6), None), 6, (6,))
    factor = gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(6), gtsam.KeyVector([1]), cb)
    values = gtsam.Values()
    values.insert(1, gtsam.Pose3())
    with pytest.raises(FactorError, match="Jacobians"):
        factor.linearize(values)


# ---------------------------------------------------------------------------------- Marginals
def _indeterminate(*_args, **_kwargs):
    raise RuntimeError("Indeterminate linear system")


def test_marginals_failure_falls_back_to_a_finite_covariance(mug, monkeypatch):
    scene = simulate_scene(mug, 3, np.random.default_rng(4))
    expected = fuse(scene.views)["mug"]
    monkeypatch.setattr(gtsam, "Marginals", _indeterminate)
    got = fuse(scene.views)["mug"]
    np.testing.assert_allclose(got.world_from_object, expected.world_from_object, atol=1e-9)
    assert np.all(np.isfinite(got.covariance)) and np.linalg.eigvalsh(got.covariance).min() > 0
    # the fallback is the same Laplace covariance, up to the eigenvalue floor
    np.testing.assert_allclose(got.covariance, expected.covariance, rtol=1e-3, atol=1e-9)


def test_tracker_survives_an_indeterminate_marginal(mug, monkeypatch):
    scene = simulate_scene(mug, 2, np.random.default_rng(5))
    monkeypatch.setattr(gtsam.IncrementalFixedLagSmoother, "marginalCovariance", _indeterminate)
    tracker = Tracker()
    for k in range(3):
        est = tracker.update(0.1 * k, scene.views)["mug"]
        assert np.all(np.isfinite(est.covariance)) and np.linalg.eigvalsh(est.covariance).min() > 0
        assert np.all(np.isfinite(est.world_from_object))


def test_symmetric_object_yaw_is_unobservable_yet_finite():
    can = load_object("can")
    est = fuse(simulate_scene(can, 2, np.random.default_rng(6)).views)["can"]
    w = np.linalg.eigvalsh(est.covariance)
    assert np.all(np.isfinite(est.covariance)) and w.min() > 0
    assert math.isclose(sum(est.yaw_posterior), 1.0, rel_tol=1e-9)


# ------------------------------------------------------------------------------- extreme poses
def _pose(v, d: float, roll: float = 0.0) -> np.ndarray:
    return look_at_pose(np.asarray(v, dtype=np.float64), d, roll)


def _at_pixel(u: float, v: float, d: float) -> np.ndarray:
    T = _pose([1, 0.3, 0.2], d)
    ray = np.array([(u - CAM.cx) / CAM.fx, (v - CAM.cy) / CAM.fy, 1.0])
    T[:3, 3] = ray / np.linalg.norm(ray) * d
    return T


def _extremes(mug) -> dict[str, np.ndarray]:
    R = mug.bounding_radius
    return {
        "near: 1e-9 outside the sphere": _pose([1, 0.3, 0.2], R * (1 + 1e-9)),
        "near: 1.5 radii": _pose([1, 0.3, 0.2], 1.5 * R),
        "far: 100 m": _pose([1, 0.3, 0.2], 100.0),
        "far: 1e6 m": _pose([1, 0.3, 0.2], 1e6),
        "pole +z": _pose([0, 0, 1], 0.5),
        "pole -z": _pose([0, 0, -1], 0.5),
        "pole + 1e-9": _pose([1e-9, 0, 1], 0.5),
        "x axis on the ray": _pose([1, 0, 0], 0.5),
        "-x axis on the ray": _pose([-1, 0, 0], 0.5),
        "azimuth wrap 2pi - 1e-12": _pose([1, -1e-12, 0.3], 0.5),
        "border top-left pixel": _at_pixel(0.0, 0.0, 0.6),
        "border bottom-right pixel": _at_pixel(639.0, 479.0, 0.6),
        "outside the image": _at_pixel(-300.0, 240.0, 0.6),
        "far outside the image": _at_pixel(1e5, 0.0, 0.6),
        "grazing 89.9 deg off axis": _at_pixel(CAM.cx + CAM.fx * math.tan(math.radians(89.9)), CAM.cy, 0.6),
    }


def _finite_kos(k) -> bool:
    values = [
        *k.center_px,
        *k.north_px,
        k.radius_px,
        k.distance,
        k.azimuth,
        k.elevation,
        k.inplane_x,
        k.inplane_z,
    ]
    return all(math.isfinite(float(x)) for x in values)


def test_extreme_poses_through_kos_and_fuse_are_finite_or_clear_errors(mug):
    rng = np.random.default_rng(0)
    outcomes = {}
    for name, T in _extremes(mug).items():
        try:
            k = kos_from_pose(T, CAM, mug)
        except KosnetError as err:
            outcomes[name] = f"kos: {err}"
            continue
        assert _finite_kos(k), name
        assert np.all(np.isfinite(pose_from_kos(k, CAM, mug))), name
        assert np.abs(pose_from_kos(k, CAM, mug) - T).max() < 1e-6 * max(1.0, k.distance), name
        try:
            det = simulate_detection(T, CAM, mug, rng)
            doc = {"schema": "kos-detections/1", "camera": CAM.to_json(), "detections": [det]}
            for likelihood in ("histogram", "gaussian"):
                est = fuse([doc, doc], likelihood=likelihood)["mug"]
                assert np.all(np.isfinite(est.world_from_object)), name
                assert np.all(np.isfinite(est.covariance)) and np.linalg.eigvalsh(est.covariance).min() > 0, (
                    name
                )
                assert all(math.isfinite(v["nll"]) for v in est.to_json()["views"]), name
            outcomes[name] = "fused"
        except KosnetError as err:  # a clear refusal (a radius or covariance out of range), never NaN
            assert str(err) and ":" in str(err), name
            outcomes[name] = f"refused: {err}"
    # The ordinary-but-extreme geometries do fuse.
    for name in (
        "pole +z",
        "pole -z",
        "x axis on the ray",
        "azimuth wrap 2pi - 1e-12",
        "border top-left pixel",
        "outside the image",
        "far: 100 m",
    ):
        assert outcomes[name] == "fused", (name, outcomes[name])
    assert outcomes["far outside the image"].startswith("kos:")


def test_extreme_poses_through_decode_are_finite_or_absent(mug):
    from kosnet.data.targets import InstanceTarget, kosnet_targets
    from kosnet.decode import decode_kosnet

    cam = CameraIntrinsics(160.0, 160.0, 63.5, 63.5, 128, 128)
    stds = {"elevation": math.radians(4), "azimuth": math.radians(4), "inplane_x": math.radians(4)}
    R = mug.bounding_radius
    corner = _pose([1, 0.3, 0.2], 0.5)
    ray = np.array([-cam.cx / cam.fx, -cam.cy / cam.fy, 1.0])  # through the top-left pixel centre
    corner[:3, 3] = ray / np.linalg.norm(ray) * 0.5
    poses = {
        "corner": corner,
        "near": _pose([1, 0.3, 0.2], 1.3 * R),
        "far": _pose([1, 0.3, 0.2], 8.0),
        "pole": _pose([0, 0, 1], 0.5),
        "x on ray": _pose([1, 0, 0], 0.5),
    }
    decoded = {}
    for name, T in poses.items():
        target = InstanceTarget.from_pose(T, cam, mug, keypoint_count=2, stds=stds)
        maps = kosnet_targets([target], (16, 16), 2)
        dets = decode_kosnet(maps, [mug], cam)
        for det in dets:
            assert np.all(np.isfinite(det.cam_from_object)), name
            assert np.all(np.isfinite(det.pose_covariance)), name
            assert np.linalg.eigvalsh(det.pose_covariance).min() > 0, name
        decoded[name] = len(dets)
    # Singular angles decode; an object centred on the corner pixel or filling the image may be
    # missed (a recall limit, docs/reliability.md), but never decodes to NaN.
    assert decoded["pole"] == decoded["x on ray"] == decoded["far"] == 1, decoded


@pytest.mark.parametrize("value", [np.nan, np.inf])
def test_non_finite_network_output_is_an_error_not_a_detection(mug, value):
    from kosnet.data.targets import InstanceTarget, kosnet_targets
    from kosnet.decode import decode_kosnet

    cam = CameraIntrinsics(160.0, 160.0, 63.5, 63.5, 128, 128)
    stds = {"elevation": 0.07, "azimuth": 0.07, "inplane_x": 0.07}
    maps = kosnet_targets(
        [InstanceTarget.from_pose(_pose([1, 0.3, 0.2], 0.5), cam, mug, keypoint_count=2, stds=stds)],
        (16, 16),
        2,
    )
    for head in ("keypoints", "azimuth"):
        bad = {k: v.copy() for k, v in maps.items()}
        bad[head][0, 3, 5] = value
        with pytest.raises(KosnetError, match=f"maps.{head}: expected finite"):
            decode_kosnet(bad, [mug], cam)
    with pytest.raises(KosnetError, match="maps.circle"):
        decode_kosnet({k: v for k, v in maps.items() if k != "circle"}, [mug], cam)
