"""fuse(): accuracy, calibrated covariances, ambiguity, symmetry, outliers, instances, references."""

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fusion import FusionConfig, fuse
from fusion.grid import grid_map, grid_yaw_posterior
from fusion.multiview import build_problem
from fusion.simulate import NoiseLevels, simulate_scene, simulate_view
from kosnet.errors import KosnetError, ObjectError, SchemaError
from kosnet.geometry import kos_from_pose
from kosnet.geometry.se3 import inverse, local, rotation_angle
from kosnet.schema import FusedEstimate, parse_fused, parse_views

DEG = math.pi / 180.0


def _errors(est, truth):
    X = est.world_from_object
    rot = rotation_angle(X[:3, :3], truth[:3, :3]) / DEG
    trans = float(np.linalg.norm(X[:3, 3] - truth[:3, 3]))
    axis = math.degrees(math.acos(float(np.clip(X[:3, 2] @ truth[:3, 2], -1.0, 1.0))))
    e = local(X, truth)
    return rot, trans, axis, float(e @ np.linalg.solve(est.covariance, e))


def _max_abs_elevation(scene, obj):
    out = 0.0
    for view, W in zip(scene.views, scene.world_from_camera, strict=True):
        k = kos_from_pose(inverse(W) @ scene.truth[obj.name], parse_views([view])[0].camera, obj)
        out = max(out, abs(k.elevation))
    return out


@pytest.mark.parametrize("likelihood", ["histogram", "gaussian"])
def test_exact_measurements_recover_the_ground_truth(mug, likelihood):
    # Fine bins remove the 5-degree bins' interpolation bias (~0.03 deg); views are kept away from
    # the poles, where the reflected elevation spline is biased within a bin of +-90 deg.
    checked = 0
    for seed in range(12):
        scene = simulate_scene(
            mug, 3, np.random.default_rng(seed), noise_scale=0.0, bin_counts=(180, 360, 360)
        )
        if _max_abs_elevation(scene, mug) > 80 * DEG:
            continue
        est = fuse(scene.views, likelihood=likelihood)["mug"]
        rot, trans, _, _ = _errors(est, scene.truth["mug"])
        assert rot * DEG < 1e-5 and trans < 1e-5, (seed, rot, trans)
        checked += 1
    assert checked >= 6


def test_three_views_accuracy_and_nees_over_100_seeds(mug):
    rot, trans, nees = [], [], []
    for seed in range(100):
        scene = simulate_scene(mug, 3, np.random.default_rng(1000 + seed))
        est = fuse(scene.views)["mug"]
        r, t, _, n = _errors(est, scene.truth["mug"])
        rot.append(r)
        trans.append(t)
        nees.append(n)
        assert all(v.inlier for v in est.views)
    assert np.median(rot) <= 3.0
    assert np.median(trans) <= 0.01
    assert 3.0 <= np.mean(nees) <= 12.0, np.mean(nees)


def test_two_hidden_handle_views_and_one_seeing_view(mug):
    rot, peak = [], []
    for seed in range(40):
        scene = simulate_scene(mug, 3, np.random.default_rng(2000 + seed), hidden_views=(0, 1))
        est = fuse(scene.views)["mug"]
        rot.append(_errors(est, scene.truth["mug"])[0])
        peak.append(est.yaw_posterior.max())
    assert np.percentile(rot, 90) <= 10.0
    assert np.median(peak) > 0.3  # peaked: the seeing view resolves the arc


def test_hidden_handle_in_every_view_gives_a_broad_yaw_posterior(mug):
    scene = simulate_scene(mug, 3, np.random.default_rng(5), hidden_views=(0, 1, 2))
    est = fuse(scene.views)["mug"]
    # The arcs (+-60 deg each) intersect in at least 20 deg: many bins share the mass.
    assert est.yaw_posterior.max() < 0.2
    assert np.sum(est.yaw_posterior > 0.25 * est.yaw_posterior.max()) >= 5
    assert math.sqrt(est.covariance[2, 2]) > 10 * DEG


def test_symmetric_can_position_axis_and_flat_yaw(can):
    pos, axis = [], []
    for seed in range(30):
        scene = simulate_scene(can, 3, np.random.default_rng(3000 + seed))
        est = fuse(scene.views)["can"]
        _, t, a, _ = _errors(est, scene.truth["can"])
        pos.append(t)
        axis.append(a)
        np.testing.assert_allclose(est.yaw_posterior, 1.0 / 72.0, atol=1e-9)
        # The unobservable yaw gets the weak prior's uniform-like spread, not a crash.
        assert math.sqrt(est.covariance[2, 2]) == pytest.approx(math.pi / math.sqrt(3.0), rel=0.05)
    assert max(pos) <= 0.01
    assert np.median(axis) <= 5.0 and np.percentile(axis, 90) <= 5.0


def test_an_outlier_view_is_flagged_and_ignored(mug):
    robust, plain = [], []
    for seed in range(20):
        scene = simulate_scene(mug, 4, np.random.default_rng(4000 + seed), outlier_views=(3,))
        est = fuse(scene.views)["mug"]
        assert [v.inlier for v in est.views] == [True, True, True, False]
        assert est.views[3].nll > max(v.nll for v in est.views[:3])
        robust.append(_errors(est, scene.truth["mug"])[0])
        naive = fuse(scene.views, config=FusionConfig(outlier_prob=0.0))["mug"]
        plain.append(_errors(naive, scene.truth["mug"])[0])
    assert np.median(robust) <= 3.5
    assert np.median(plain) > 2.0 * np.median(robust)


def test_gaussian_outlier_view_is_flagged_too(mug):
    for seed in range(10):
        scene = simulate_scene(mug, 4, np.random.default_rng(4500 + seed), outlier_views=(1,))
        est = fuse(scene.views, likelihood="gaussian")["mug"]
        assert not est.views[1].inlier
        assert _errors(est, scene.truth["mug"])[0] < 8.0


def test_two_instances_are_associated_by_3d_consistency(mug):
    rng = np.random.default_rng(8)
    base = simulate_scene(mug, 3, rng)
    X1 = base.truth["mug"]
    X2 = X1.copy()
    X2[:3, 3] += [0.16, -0.05, 0.0]
    views = []
    for k, W in enumerate(base.world_from_camera):
        inst = [(mug, X1), (mug, X2)] if k < 2 else [(mug, X2)]  # the last view misses the first mug
        views.append(simulate_view(W, inst[::-1] if k == 1 else inst, rng))
    out = fuse(views)
    assert sorted(out) == ["mug", "mug#2"]
    # "mug" is the instance seen in all three views.
    assert np.linalg.norm(out["mug"].world_from_object[:3, 3] - X2[:3, 3]) < 0.01
    assert np.linalg.norm(out["mug#2"].world_from_object[:3, 3] - X1[:3, 3]) < 0.01
    assert [v.inlier for v in out["mug#2"].views] == [True, True, False]
    assert out["mug#2"].views[2].nll == 0.0


def test_map_and_yaw_posterior_match_the_brute_force_grid(mug):
    scene = simulate_scene(mug, 3, np.random.default_rng(21), hidden_views=(0, 1, 2))
    views = parse_views(scene.views)
    est = fuse(views)["mug"]
    problem = build_problem(
        [(v, v.detections[0], f"views[{i}]") for i, v in enumerate(views)],
        _mug(),
        "histogram",
        FusionConfig(),
    )
    X = est.world_from_object
    nll_map = float(problem.nll(X[None])[0])
    sd = np.sqrt(np.diag(est.covariance))
    sd[2] = min(sd[2], 5 * DEG)
    # No grid point around the MAP is better than the MAP.
    _, nll_grid = grid_map(problem, X, 2.0 * sd, points=7)
    assert nll_grid >= nll_map - 1e-7
    # The Laplace yaw posterior agrees with brute-force integration over the other five directions.
    ref = grid_yaw_posterior(problem, X, 3.0 * np.sqrt(np.diag(est.covariance))[[0, 1, 3, 4, 5]], points=5)
    tv = 0.5 * np.abs(ref - est.yaw_posterior).sum()
    assert tv < 0.1, tv


def _mug():
    from fusion.multiview import resolve_object

    return resolve_object("mug", None, "object")


def _yaw_truth_score(est, truth, level=0.9):
    """(truth's yaw bin inside the 90% credible set, -log posterior of that bin)."""
    D = inverse(est.world_from_object) @ truth
    k = int(round((math.atan2(D[1, 0], D[0, 0]) % (2 * math.pi)) / (5 * DEG))) % 72
    order = np.argsort(-est.yaw_posterior)
    credible = order[: np.searchsorted(np.cumsum(est.yaw_posterior[order]), level) + 1]
    return k in credible, -math.log(max(est.yaw_posterior[k], 1e-300))


def test_gaussian_prior_fails_where_the_histogram_does_not(mug, can):
    """The comparison in docs/fusion.md: hidden handles and symmetry break the Gaussian summary."""
    score = {"histogram": [], "gaussian": []}
    for seed in range(30):
        scene = simulate_scene(mug, 3, np.random.default_rng(7000 + seed), hidden_views=(0, 1, 2))
        for lik in score:
            est = fuse(scene.views, likelihood=lik)["mug"]
            score[lik].append(
                _yaw_truth_score(est, scene.truth["mug"]) + (_errors(est, scene.truth["mug"])[3],)
            )
    hist, gauss = np.array(score["histogram"]), np.array(score["gaussian"])
    # The histogram's yaw posterior is calibrated; the Gaussian's 90% set misses the truth often.
    assert hist[:, 0].mean() >= 0.85 and gauss[:, 0].mean() <= 0.8
    assert gauss[:, 1].mean() > hist[:, 1].mean() + 1.0  # log score of the true yaw, nats
    assert np.mean(hist[:, 2]) < 12.0 < np.mean(gauss[:, 2])  # NEES
    scene = simulate_scene(can, 3, np.random.default_rng(7))
    gauss_can = fuse(scene.views, likelihood="gaussian")["can"]
    hist_can = fuse(scene.views)["can"]
    assert gauss_can.yaw_posterior.max() > 3.0 / 72.0  # a Gaussian cannot be flat over the circle
    assert hist_can.yaw_posterior.max() == pytest.approx(1.0 / 72.0)


def test_documents_view_objects_and_fits(mug):
    scene = simulate_scene(mug, 2, np.random.default_rng(9))
    empty = dict(scene.views[0], detections=[])
    docs = scene.views + [empty]
    a = fuse(docs)["mug"]
    b = fuse(parse_views(docs))["mug"]
    np.testing.assert_allclose(a.world_from_object, b.world_from_object)
    assert len(a.views) == 3 and a.views[2].nll == 0.0 and not a.views[2].inlier
    doc = a.to_json()
    assert doc["schema"] == "kos-fused/1" and doc["object"] == "mug"
    assert isinstance(parse_fused(doc), FusedEstimate)
    assert sum(doc["yaw_posterior"]) == pytest.approx(1.0)
    assert fuse([]) == {} and fuse([empty]) == {}
    assert list(fuse(scene.views[0])) == ["mug"]  # one document


def test_input_errors_name_the_field(mug):
    scene = simulate_scene(mug, 2, np.random.default_rng(10))
    bad = [dict(v) for v in scene.views]
    bad[1] = dict(bad[1], detections=[dict(bad[1]["detections"][0], radius_px=-3.0)])
    with pytest.raises(SchemaError, match=r"views\[1\]\.detections\[0\]\.radius_px"):
        fuse(bad)
    no_prior = [
        dict(v, detections=[{k: x for k, x in v["detections"][0].items() if k != "pose_covariance"}])
        for v in scene.views
    ]
    with pytest.raises(SchemaError, match=r"views\[0\]\.detections\[0\]\.pose_covariance"):
        fuse(no_prior, likelihood="gaussian")
    unknown = [dict(v, detections=[dict(v["detections"][0], object="teapot")]) for v in scene.views]
    with pytest.raises(ObjectError, match=r"views\[0\]\.detections\[0\]\.object: unknown object 'teapot'"):
        fuse(unknown)
    with pytest.raises(KosnetError, match="likelihood"):
        fuse(scene.views, likelihood="both")


@pytest.mark.parametrize(
    "setting, value",
    [
        ("outlier_prob", 1.0),
        ("outlier_prob", float("nan")),
        ("refine_hypotheses", 0),
        ("max_iterations", 2.5),
        ("yaw_gauss_newton_steps", -1),  # was a LinAlgError from deep inside
        ("singular_width_rad", float("nan")),  # was an IndexError
        ("distinct_rad", 0.0),
        ("association_floor_fraction", float("nan")),  # silently split one mug into three
        ("association_gate", True),
        ("calibration", {"temperature": 2.0}),
    ],
)
def test_fusion_settings_are_validated_by_name(setting, value):
    with pytest.raises(KosnetError, match=f"^{setting}: expected"):
        FusionConfig(**{setting: value})


def test_calibration_settings_are_validated_by_name():
    from fusion import Calibration

    for name, value in (("temperature", True), ("temperature", 0.0), ("north", -1.0), ("azimuth", "1")):
        with pytest.raises(KosnetError, match=f"^calibration.{name}: expected"):
            Calibration(**{name: value})
    assert Calibration(temperature=np.float32(2.0)).temperature == 2.0


@pytest.mark.parametrize(
    ("name", "value"),
    [("temperature", 1e-300), ("temperature", 1e-7), ("temperature", 1e6), ("temperature", 1e300),
     ("center", 1e6), ("inplane_x", 1e300)],
)
def test_calibrations_whose_arithmetic_would_overflow_are_refused(name, value):
    from fusion import Calibration

    low = "1e-06" if name == "temperature" else "0"
    expected = rf"^calibration.{name}: expected a finite number >= {low} and < 1e\+06, found"
    with pytest.raises(KosnetError, match=expected):
        Calibration(**{name: value})


def test_the_most_extreme_calibrations_allowed_fuse_without_runtime_warnings(mug):
    import warnings

    from fusion import Calibration

    scene = simulate_scene(mug, 4, np.random.default_rng(4000), outlier_views=(3,))
    sharpest = Calibration(temperature=1e-6, center=999999.0, north=999999.0, radius=999999.0,
                           elevation=999999.0, azimuth=999999.0, inplane_x=999999.0)
    for cal in (sharpest, Calibration(temperature=999999.0)):
        with warnings.catch_warnings():
            warnings.simplefilter("error", RuntimeWarning)  # temperature 1e-300 overflowed here
            est = fuse(scene.views, config=FusionConfig(calibration=cal))["mug"]
        assert np.all(np.isfinite(est.world_from_object))


def test_custom_objects_and_noise_levels(mug):
    rng = np.random.default_rng(12)
    noise = NoiseLevels(center_px=0.5, radius_px=0.3, north_px=0.7, angle_rad=2 * DEG)
    scene = simulate_scene(mug, 3, rng, noise=noise)
    est = fuse(scene.views, objects={"mug": mug})["mug"]
    assert _errors(est, scene.truth["mug"])[0] < 3.0


def test_fusion_imports_without_torch_moderngl_or_rerun():
    code = "import fusion, fusion.multiview, fusion.tracking, fusion.simulate, fusion.grid\n"
    code += "import kosnet.cli.fuse, kosnet.cli.track\n"
    code += "import sys; print(','.join(m for m in ('torch', 'moderngl', 'rerun') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == ""


def test_views_with_different_bin_counts_fuse_together(mug):
    rng = np.random.default_rng(13)
    a = simulate_scene(mug, 3, rng)
    X = a.truth["mug"]
    fine = simulate_view(a.world_from_camera[0], [(mug, X)], rng, bin_counts=(180, 360, 360))
    coarse = simulate_view(a.world_from_camera[1], [(mug, X)], rng, bin_counts=(18, 36, 36))
    est = fuse([fine, coarse, a.views[2]])["mug"]
    rot, trans, _, _ = _errors(est, X)
    assert rot < 6.0 and trans < 0.01


@pytest.mark.parametrize("seed", [2, 4])
def test_real_network_views_with_false_detections_fuse_onto_the_object(seed):
    """Regression cases from `kosnet demo --seed 2/4` (four views, KP7 network): two views hold a
    second, false mug detection that the association put in the largest cluster. Seed 4: that
    cluster's triangulated centre is 9.5 cm off, and starting only there left every detection an
    outlier (the solver stopped after one step); starting from each view's own pose as well finds the
    object. Seed 2: the largest cluster is the false one; the instance with the most inlier views
    now takes the plain name."""
    doc = json.loads((Path(__file__).parent / "data" / f"demo_seed{seed}_views.json").read_text())
    truth = np.asarray(doc["world_from_object_true"])
    out = fuse(doc["views"])
    est = out["mug"]
    assert np.linalg.norm(est.world_from_object[:3, 3] - truth[:3, 3]) < 0.01
    assert rotation_angle(est.world_from_object[:3, :3], truth[:3, :3]) < np.radians(20)
    n_inliers = sum(v.inlier for v in est.views)
    assert n_inliers >= 2
    for other in (k for k in out if k != "mug"):
        assert sum(v.inlier for v in out[other].views) <= n_inliers
