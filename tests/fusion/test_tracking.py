"""Tracker: better than per-frame fusion, gaps, ambiguity that resolves, bounded graphs, recovery."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from fusion import Tracker, TrackerConfig, fuse
from fusion.simulate import ring_cameras, simulate_sequence, simulate_view
from fusion.tracking import _cap_rotation
from kosnet.errors import KosnetError
from kosnet.geometry.se3 import exp_se3, inverse, local, rotation_angle
from kosnet.schema import parse_views, read_sequence

DEG = math.pi / 180.0


def _err(X, truth):
    return rotation_angle(X[:3, :3], truth[:3, :3]) / DEG, float(np.linalg.norm(X[:3, 3] - truth[:3, 3]))


def _run(tracker, seq, name="mug"):
    out = []
    for frame in seq.frames:
        est = tracker.update(frame["t"], frame["views"])
        out.append(est)
    return out


@pytest.fixture(scope="module")
def sequence():
    from kosnet.objects import load_object

    return simulate_sequence(
        load_object("mug"), 150, np.random.default_rng(0), n_cameras=2, gap_frames=((60, 80),)
    )


@pytest.mark.parametrize("motion", ["random_walk", "constant_velocity"])
def test_tracking_beats_per_frame_fusion_and_every_frame_has_an_estimate(sequence, motion):
    out = _run(Tracker(motion=motion), sequence)
    tr_rot, tr_pos, fr_rot, fr_pos = [], [], [], []
    for k, (frame, est, truth) in enumerate(zip(sequence.frames, out, sequence.truth, strict=True)):
        assert list(est) == ["mug"], k  # gaps included
        assert est["mug"].t == frame["t"]
        assert len(est["mug"].views) == len(frame["views"])
        if not frame["views"]:
            continue
        r, p = _err(est["mug"].world_from_object, truth["mug"])
        tr_rot.append(r)
        tr_pos.append(p)
        r, p = _err(fuse(parse_views(frame["views"]))["mug"].world_from_object, truth["mug"])
        fr_rot.append(r)
        fr_pos.append(p)
    assert np.median(tr_rot) <= 0.9 * np.median(fr_rot), (np.median(tr_rot), np.median(fr_rot))
    # Translation: random walk 1.74 mm against per-frame 1.91 mm (constant velocity 1.48 mm). The
    # margin was 0.88 before per-frame fusion also started from each view's own translation
    # (1.99 -> 1.91 mm); the tracker itself did not change.
    assert np.median(tr_pos) <= 0.95 * np.median(fr_pos), (np.median(tr_pos), np.median(fr_pos))


def test_covariance_grows_across_a_gap_and_shrinks_after(sequence):
    out = _run(Tracker(motion="constant_velocity"), sequence)
    sd = np.array([math.sqrt(np.trace(e["mug"].covariance[3:, 3:])) for e in out])
    gap = sd[60:80]
    assert np.all(np.diff(gap) > 0.0)
    assert gap[-1] > 5.0 * sd[59]
    assert sd[85] < 0.3 * gap[-1]
    # The prediction stays honest: the truth is inside the grown covariance.
    nees = []
    for k in range(60, 80):
        e = local(out[k]["mug"].world_from_object, sequence.truth[k]["mug"])
        nees.append(e @ np.linalg.solve(out[k]["mug"].covariance, e))
    assert np.mean(nees) < 12.0
    assert all(not v.inlier and v.nll == 0.0 for v in out[70]["mug"].views)


def test_hidden_handle_start_is_ambiguous_until_the_handle_appears(mug):
    seq = simulate_sequence(
        mug,
        120,
        np.random.default_rng(3),
        gap_frames=(),
        upright=True,
        start_yaw_rad=140 * DEG,
        yaw_rate_rad_s=-40 * DEG,
        camera_azimuths_rad=(0.0, 40 * DEG),
    )
    seen = next(k for k, h in enumerate(seq.hidden) if not all(h))  # first frame a camera sees the handle
    assert 30 < seen < 60
    out = _run(Tracker(), seq)
    covered = []
    for k in range(5, seen - 2):
        est = out[k]["mug"]
        assert est.yaw_posterior.max() < 0.2, k  # the hidden phase is reported as ambiguous
        D = inverse(est.world_from_object) @ seq.truth[k]["mug"]
        b = int(round((math.atan2(D[1, 0], D[0, 0]) % (2 * math.pi)) / (5 * DEG))) % 72
        covered.append(est.yaw_posterior[b] > 0.2 * est.yaw_posterior.max())
    assert np.mean(covered) > 0.9  # and the truth stays inside what it reports
    after = [_err(out[k]["mug"].world_from_object, seq.truth[k]["mug"])[0] for k in range(seen + 10, 120)]
    assert np.median(after) <= 3.0 and max(after) <= 6.0
    assert min(out[k]["mug"].yaw_posterior.max() for k in range(seen + 10, 120)) > 0.5


def test_graph_stays_bounded_over_a_long_sequence(mug):
    seq = simulate_sequence(mug, 240, np.random.default_rng(4), gap_frames=((100, 110),))
    for motion in ("random_walk", "constant_velocity"):
        tracker = Tracker(motion=motion, lag_s=0.5)
        sizes = []
        for k, frame in enumerate(seq.frames):
            tracker.update(frame["t"], frame["views"])
            if k >= 40:
                sizes.append((tracker.graph_size()["variables"], tracker.graph_size()["factors"]))
        sizes = np.array(sizes)
        per_state = 2 if motion == "constant_velocity" else 1
        assert sizes[:, 0].max() <= per_state * (0.5 * 30 + 3)
        assert sizes[:, 1].max() <= 2 * (0.5 * 30 + 3) + 2
        assert sizes[-50:, 1].max() <= sizes[:50, 1].max() + 2


def test_long_loss_restarts_the_track_from_the_next_detection(mug):
    seq = simulate_sequence(mug, 110, np.random.default_rng(6), gap_frames=((40, 85),), speed_m_s=0.1)
    tracker = Tracker(motion="constant_velocity")
    out = _run(tracker, seq)
    assert tracker.tracks["mug"].restarts == 2  # the first start, and after the 1.5 s loss
    r, p = _err(out[86]["mug"].world_from_object, seq.truth[86]["mug"])
    assert r < 8.0 and p < 0.01


@pytest.mark.parametrize("motion", ["random_walk", "constant_velocity"])
def test_a_long_occlusion_coasts_with_a_bounded_rotation_and_the_next_detection_restarts(mug, motion):
    seq = simulate_sequence(mug, 6, np.random.default_rng(16), gap_frames=())
    tracker = Tracker(motion=motion)
    for frame in seq.frames[:5]:
        tracker.update(frame["t"], frame["views"])
    t, sigma_m = seq.frames[4]["t"], []
    for _ in range(30 * 20):  # 20 s unseen at 30 Hz; iSAM2 gave out after 5.6 s of constant velocity
        t += 1.0 / 30.0
        est = tracker.update(t, [])["mug"]
        sd = np.sqrt(np.diag(est.covariance))
        assert np.all(np.isfinite(est.world_from_object)) and np.all(np.isfinite(sd))
        assert np.all(sd[:3] <= math.pi / math.sqrt(3.0) + 1e-9)  # a uniform angle's spread at most
        assert np.all(np.linalg.eigvalsh(est.covariance) > 0.0)
        sigma_m.append(sd[3])
    assert np.all(np.diff(sigma_m) >= -1e-12) and sigma_m[-1] > 3.0 * sigma_m[0]
    track = tracker.tracks["mug"]
    assert track.anchor is not None and track.updates <= 5 + 31  # the smoother stopped at ~1 s
    out = tracker.update(t + 0.1, seq.frames[5]["views"])
    assert list(out) == ["mug"] and track.restarts == 2 and track.anchor is None
    r, p = _err(out["mug"].world_from_object, seq.truth[5]["mug"])
    assert r < 8.0 and p < 0.01


def test_a_smoother_that_gives_out_while_predicting_coasts_instead_of_raising(mug):
    # reinit_after_s longer than the gap keeps the smoother predicting; after 5.6 s of constant
    # velocity iSAM2 raises an indeterminate system (GTSAM 4.2), which the track takes as lost.
    seq = simulate_sequence(mug, 6, np.random.default_rng(16), gap_frames=())
    tracker = Tracker(motion="constant_velocity", config=TrackerConfig(reinit_after_s=100.0))
    for frame in seq.frames[:5]:
        tracker.update(frame["t"], frame["views"])
    t = seq.frames[4]["t"]
    for _ in range(30 * 8):
        t += 1.0 / 30.0
        est = tracker.update(t, [])["mug"]
        assert np.all(np.isfinite(est.covariance))
    track = tracker.tracks["mug"]
    assert track.anchor is not None  # coasting, though unseen for less than reinit_after_s
    tracker.update(t + 0.1, seq.frames[5]["views"])
    assert track.restarts == 2 and track.anchor is None


def test_constant_velocity_tracks_at_1khz_and_a_smoother_that_gives_out_restarts_with_a_warning(mug, caplog):
    seq = simulate_sequence(mug, 12, np.random.default_rng(21), gap_frames=())
    tracker = Tracker(motion="constant_velocity")
    for k, frame in enumerate(seq.frames):  # 1 ms apart: iSAM2 raised at the second frame before
        out = tracker.update(k * 1e-3, frame["views"])
    assert tracker.tracks["mug"].restarts == 1 and tracker.tracks["mug"].smoother_failures == 0
    assert _err(out["mug"].world_from_object, seq.truth[-1]["mug"])[1] < 0.01
    # Without the floor (or with far smaller densities) iSAM2 gives out; the track restarts from
    # each frame's own MAP, says so once, and never raises.
    exact = TrackerConfig(min_motion_noise_dt_s=1e-9)
    tracker = Tracker(motion="constant_velocity", config=exact)
    with caplog.at_level("WARNING", logger="fusion.tracking"):
        for k, frame in enumerate(seq.frames[:4]):
            out = tracker.update(k * 1e-3, frame["views"])
    track = tracker.tracks["mug"]
    assert track.smoother_failures >= 1 and track.restarts == 1 + track.smoother_failures
    assert sum("iSAM2 found the system indeterminate" in r.message for r in caplog.records) == 1
    assert _err(out["mug"].world_from_object, seq.truth[3]["mug"])[1] < 0.01


def test_a_lost_track_is_reacquired_where_its_object_reappears(mug):
    rng = np.random.default_rng(17)
    cams = ring_cameras(np.zeros(3), 2, rng, distance_m=(1.2, 1.3))
    here, there = np.eye(4), np.eye(4)
    there[:3, 3] = [0.4, 0.0, 0.0]  # moved 0.4 m while out of sight for 2 s (> reinit_after_s)
    tracker, t = Tracker(), 0.0
    for pose, frames in ((here, 10), (there, 10)):
        for _ in range(frames):
            out = tracker.update(t, [simulate_view(W, [(mug, pose)], rng) for W in cams])
            t += 1.0 / 30.0
        t += 2.0
    assert list(out) == ["mug"] and tracker.tracks["mug"].restarts == 2
    assert np.linalg.norm(out["mug"].world_from_object[:3, 3] - there[:3, 3]) < 0.01


def test_tracks_match_by_the_detections_object_key_not_the_models_name(mug):
    seq = simulate_sequence(mug, 8, np.random.default_rng(18), gap_frames=())
    tracker = Tracker(objects={"cup": mug})
    for frame in seq.frames:
        views = [dict(v, detections=[dict(d, object="cup") for d in v["detections"]]) for v in frame["views"]]
        out = tracker.update(frame["t"], views)
    assert list(out) == ["cup"] and tracker.graph_size()["tracks"] == 1


def test_a_refused_frame_leaves_the_tracker_unchanged_and_numpy_times_work(mug, can):
    seq = simulate_sequence(
        mug,
        3,
        np.random.default_rng(19),
        gap_frames=(),
        companions=((can, (0.2, 0.0, 0.0)),),
        pose_prior=True,
    )
    tracker = Tracker(likelihood="gaussian")
    tracker.update(np.float32(0.0), seq.frames[0]["views"])
    updates = {name: tr.updates for name, tr in tracker.tracks.items()}
    frame = seq.frames[1]
    def without_can_prior(view):
        dets = [dict(d, pose_covariance=None) if d["object"] == "can" else d for d in view["detections"]]
        return dict(view, detections=dets)

    broken = [without_can_prior(v) for v in frame["views"]]
    with pytest.raises(KosnetError, match="pose_covariance"):
        tracker.update(np.int64(1), broken)
    assert tracker.t == 0.0 and {n: tr.updates for n, tr in tracker.tracks.items()} == updates
    assert sorted(tracker.update(np.int64(1), frame["views"])) == ["can", "mug"]
    for bad in (np.bool_(True), True, "1.5", np.float64("nan")):
        with pytest.raises(KosnetError, match="t: expected a finite time"):
            tracker.update(bad, [])


def test_coasting_caps_the_rotation_block_and_keeps_the_covariance_positive():
    rng = np.random.default_rng(20)
    A = rng.normal(size=(6, 6))
    cov = A @ A.T + np.diag([40.0, 9.0, 0.5, 0.1, 0.2, 0.3])
    capped = _cap_rotation(cov)
    cap = math.pi**2 / 3.0
    assert np.allclose(capped[3:, 3:], cov[3:, 3:])
    lam = np.linalg.eigvalsh(capped[:3, :3])
    assert lam.max() <= cap * (1 + 1e-9) and np.all(np.linalg.eigvalsh(capped) > 0.0)
    # Eigen-directions below the cap keep their variance; a small block is returned unchanged.
    small = np.diag([0.1, 0.2, 0.3, 1.0, 1.0, 1.0])
    assert np.array_equal(_cap_rotation(small), small)


def test_gross_outlier_frames_are_refused_and_a_moved_object_is_reacquired(mug):
    rng = np.random.default_rng(7)
    seq = simulate_sequence(mug, 90, rng, gap_frames=())
    flip = exp_se3(np.array([0.0, 2.2, 0.8, 0.0, 0.0, 0.0]))  # a 134-degree turn about the centre

    def views_of(k, pose):
        return [simulate_view(W, [(mug, pose)], rng, pose_prior=False) for W in seq.world_from_camera]

    tracker = Tracker()
    errs, inliers = [], []
    for k, (frame, truth) in enumerate(zip(seq.frames, seq.truth, strict=True)):
        X = truth["mug"]
        if k == 30:  # both cameras agree on a wrong orientation for one frame
            views = views_of(k, X @ flip)
        elif k >= 60:  # the object really is turned over from frame 60 on
            X = X @ flip
            views = views_of(k, X)
        else:
            views = frame["views"]
        est = tracker.update(frame["t"], views)["mug"]
        errs.append(_err(est.world_from_object, X)[0])
        inliers.append(all(v.inlier for v in est.views))
    assert max(errs[31:60]) < 8.0  # the outlier frame did not derail the track
    assert not inliers[30]
    assert tracker.tracks["mug"].restarts == 2  # the start, and the re-acquisition after the turn
    assert max(errs[66:]) < 8.0


def test_several_objects_and_instances_are_tracked_by_name(mug, can):
    seq = simulate_sequence(
        mug,
        40,
        np.random.default_rng(8),
        gap_frames=((20, 25),),
        companions=((can, (0.2, 0.0, 0.0)), (mug, (-0.2, 0.05, 0.0))),
    )
    tracker = Tracker()
    out = _run(tracker, seq)
    assert sorted(out[-1]) == ["can", "mug", "mug#2"]
    assert all(sorted(o) == ["can", "mug", "mug#2"] for o in out[1:])
    for name in ("can", "mug#2"):
        truth = seq.truth[-1][name]
        assert np.linalg.norm(out[-1][name].world_from_object[:3, 3] - truth[:3, 3]) < 0.01


def test_time_must_increase_and_views_are_validated(mug):
    seq = simulate_sequence(mug, 3, np.random.default_rng(9), gap_frames=())
    tracker = Tracker()
    tracker.update(0.0, seq.frames[0]["views"])
    with pytest.raises(KosnetError, match="t: expected a time after the previous frame's 0.0"):
        tracker.update(0.0, seq.frames[1]["views"])
    with pytest.raises(KosnetError, match=r"views\[0\]\.detections\[0\]\.score"):
        tracker.update(
            0.1,
            [
                dict(
                    seq.frames[1]["views"][0],
                    detections=[dict(seq.frames[1]["views"][0]["detections"][0], score=2.0)],
                )
            ],
        )
    for bad in (dict(motion="ballistic"), dict(lag_s=0.0), dict(likelihood="both")):
        (name,) = bad
        with pytest.raises(KosnetError, match=f"^{name}: expected ") as info:
            Tracker(**bad)
        assert info.value.field == name
    with pytest.raises(KosnetError, match="random_walk_m"):
        TrackerConfig(random_walk_m=-1.0)
    for name, value in (
        ("relinearize_skip", 0),
        ("relinearize_skip", 2.5),
        ("reinit_after_frames", True),
        ("relinearize_threshold", 0.0),
        ("relinearize_velocity_threshold", float("nan")),
        ("association_gate", float("nan")),
        ("association_gate", -1.0),
        ("yaw_window_frames", 0),
        ("yaw_gaussian_below_rad", 0.0),
        ("switch_margin_nats", float("inf")),
        ("drop_after_s", -1.0),
        ("fusion", {}),
    ):
        with pytest.raises(KosnetError, match=f"tracker.{name}"):
            TrackerConfig(**{name: value})


def test_gaussian_likelihood_tracks_too(mug):
    seq = simulate_sequence(mug, 40, np.random.default_rng(10), gap_frames=(), pose_prior=True)
    out = _run(Tracker(likelihood="gaussian"), seq)
    errs = [
        _err(o["mug"].world_from_object, t["mug"])[0] for o, t in zip(out[10:], seq.truth[10:], strict=True)
    ]
    assert np.median(errs) < 5.0


def test_kosnet_track_writes_one_line_per_instance_per_frame_and_names_bad_lines(tmp_path, mug, can):
    seq = simulate_sequence(
        mug, 12, np.random.default_rng(11), gap_frames=((4, 6),), companions=((can, (0.2, 0.0, 0.0)),)
    )
    good = tmp_path / "seq.jsonl"
    good.write_text("".join(json.dumps(f) + "\n" for f in seq.frames))
    assert [f.t for f in read_sequence(good)] == [f["t"] for f in seq.frames]
    proc = subprocess.run(
        [sys.executable, "-m", "kosnet", "track", str(good), "--json"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    docs = [json.loads(line) for line in proc.stdout.splitlines()]
    assert len(docs) == 2 * 12 and {d["object"] for d in docs} == {"mug", "can"}
    assert all(d["schema"] == "kos-fused/1" and "t" in d for d in docs)
    lines = good.read_text().splitlines()
    lines[2] = lines[2].replace('"azimuth_hist": [', '"azimuth_hist": [-1.0, ', 1)
    bad = tmp_path / "bad.jsonl"
    bad.write_text("\n".join(lines) + "\n")
    proc = subprocess.run(
        [sys.executable, "-m", "kosnet", "track", str(bad)], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0
    assert "bad.jsonl: line 3: views[0].detections[0].azimuth_hist" in proc.stderr
