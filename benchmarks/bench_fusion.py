"""Fusion and tracking speed: the KOS histogram factor against native Gaussian priors, same views.

``python -m benchmarks.bench_fusion [--quick] [--json]`` prints one row per view count (1, 2, 4, 8,
16): the median and 90th-percentile wall time of ``fusion.fuse`` on already-parsed views (the whole
solve: likelihood set-up, multi-hypothesis initialisation, Levenberg-Marquardt, Marginals, yaw
posterior), for the histogram likelihood, for ``likelihood="gaussian"`` (the same pipeline with one
native ``PriorFactorPose3`` per view), and for a bare GTSAM solve of those native priors alone
(graph, LM from the first prior, Marginals), all on the same synthetic scenes, interleaved so that
load from other processes hits all three alike; the histogram solve's process CPU time is reported
beside its wall time, since on a shared machine wall time includes other jobs' share of the cores.
The tracking rows time ``Tracker.update`` over a two-camera sequence, each motion model alone: the
median per-frame cost, and the ratio of the median over the last 100 frames to that
over frames 50-150 of 1000 (300 with ``--quick``; the growth).

The relinearisation rows (``--only relinearize``) run the constant-velocity tracker over 300 frames
with several iSAM2 relinearisation settings (pose / velocity threshold, skip), in lockstep, and
report the median update time and the median rotation and translation errors against the simulated
truth (docs/tracking.md).

The comparison rows (``--only comparison``) set the histogram likelihood beside the Gaussian priors on
the same scenes: clean views, two hidden-handle views and one seeing view, all three hidden, and the
symmetric can (the table in docs/fusion.md).

Targets (issues 8 and 9): median 4-view solve <= 20 ms; median tracker update <= 20 ms (aim 5 ms);
growth over 1000 frames <= 1.5x.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from typing import Any

import numpy as np

VIEW_COUNTS = (1, 2, 4, 8, 16)


def _native_prior_solve(views: list[Any]) -> None:
    """GTSAM alone: one PriorFactorPose3 per view, LM, Marginals (the floor of any Python pipeline)."""
    import gtsam

    key = gtsam.symbol("x", 0)
    graph = gtsam.NonlinearFactorGraph()
    first = None
    for v in views:
        d = v.detections[0]
        mean = gtsam.Pose3(np.asarray(v.world_from_camera) @ np.asarray(d.cam_from_object))
        first = first or mean
        graph.add(
            gtsam.PriorFactorPose3(
                key, mean, gtsam.noiseModel.Gaussian.Covariance(np.asarray(d.pose_covariance))
            )
        )
    values = gtsam.Values()
    values.insert(key, first)
    result = gtsam.LevenbergMarquardtOptimizer(graph, values, gtsam.LevenbergMarquardtParams()).optimize()
    gtsam.Marginals(graph, result).marginalCovariance(key)


def run_fusion(quick: bool = False) -> list[dict[str, Any]]:
    """One row per view count: ``views``, ``scenes``, ``histogram_ms`` / ``_p90_ms``, ``gaussian_ms`` /
    ``_p90_ms``, ``native_prior_ms`` and ``median_rotation_error_deg`` of the histogram estimates."""
    from fusion import fuse
    from fusion.simulate import simulate_scene
    from kosnet.geometry.se3 import rotation_angle
    from kosnet.objects import load_object
    from kosnet.schema import parse_views

    mug = load_object("mug")
    n_scenes = 12 if quick else 40
    rows = []
    for n_views in VIEW_COUNTS:
        scenes = [
            simulate_scene(mug, n_views, np.random.default_rng(100 * n_views + s)) for s in range(n_scenes)
        ]
        parsed = [parse_views(sc.views) for sc in scenes]
        fuse(parsed[0])  # warm caches (object model, spline operators)
        t_h, t_g, t_n, err, cpu_h = [], [], [], [], []
        for sc, views in zip(scenes, parsed, strict=True):
            c0 = time.process_time()
            t0 = time.perf_counter()
            est = fuse(views)["mug"]
            t1 = time.perf_counter()
            cpu_h.append(time.process_time() - c0)
            fuse(views, likelihood="gaussian")
            t2 = time.perf_counter()
            _native_prior_solve(views)
            t3 = time.perf_counter()
            t_h.append(t1 - t0)
            t_g.append(t2 - t1)
            t_n.append(t3 - t2)
            err.append(np.degrees(rotation_angle(est.world_from_object[:3, :3], sc.truth["mug"][:3, :3])))
        rows.append(
            {
                "name": f"fuse_{n_views}_views",
                "views": n_views,
                "scenes": n_scenes,
                "histogram_ms": 1e3 * statistics.median(t_h),
                "histogram_p90_ms": 1e3 * float(np.percentile(t_h, 90)),
                "histogram_cpu_ms": 1e3 * statistics.median(cpu_h),
                "gaussian_ms": 1e3 * statistics.median(t_g),
                "gaussian_p90_ms": 1e3 * float(np.percentile(t_g, 90)),
                "native_prior_ms": 1e3 * statistics.median(t_n),
                "median_rotation_error_deg": float(np.median(err)),
            }
        )
    return rows


SCENARIOS = (
    ("clean", "mug", ()),
    ("two_hidden_one_seeing", "mug", (0, 1)),
    ("all_hidden", "mug", (0, 1, 2)),
    ("symmetric_can", "can", ()),
)


def _yaw_score(est: Any, truth: np.ndarray) -> tuple[bool, float]:
    """(true yaw bin inside the 90% credible set, -log posterior of the true yaw bin)."""
    from kosnet.geometry.se3 import inverse

    D = inverse(est.world_from_object) @ truth
    k = int(round((np.arctan2(D[1, 0], D[0, 0]) % (2 * np.pi)) / np.radians(5.0))) % 72
    order = np.argsort(-est.yaw_posterior)
    credible = order[: np.searchsorted(np.cumsum(est.yaw_posterior[order]), 0.9) + 1]
    return bool(k in credible), float(-np.log(max(est.yaw_posterior[k], 1e-300)))


def run_comparison(quick: bool = False) -> list[dict[str, Any]]:
    """Histogram likelihood against Gaussian priors on the same 3-view scenes (docs/fusion.md).

    One row per scenario and likelihood: median / p90 rotation error (deg; for the can, of the axis),
    median position error (mm), mean NEES (for the can, over the 5 directions other than the yaw),
    the share of scenes whose true yaw is in the 90% credible set of ``yaw_posterior`` and the mean
    negative log posterior of the true yaw bin (mugs only), and the median solve time.
    """
    from fusion import fuse
    from fusion.simulate import simulate_scene
    from kosnet.geometry.se3 import local, rotation_angle
    from kosnet.objects import load_object

    n = 12 if quick else 40
    rows = []
    for name, obj_name, hidden in SCENARIOS:
        obj = load_object(obj_name)
        scenes = [
            simulate_scene(obj, 3, np.random.default_rng(7000 + s), hidden_views=hidden) for s in range(n)
        ]
        for lik in ("histogram", "gaussian"):
            rot, pos, nees, cover, logs, times = [], [], [], [], [], []
            for sc in scenes:
                t0 = time.perf_counter()
                est = fuse(sc.views, likelihood=lik)[obj_name]
                times.append(time.perf_counter() - t0)
                X, T = est.world_from_object, sc.truth[obj_name]
                if obj_name == "can":
                    rot.append(float(np.degrees(np.arccos(np.clip(X[:3, 2] @ T[:3, 2], -1.0, 1.0)))))
                    keep = [0, 1, 3, 4, 5]
                else:
                    rot.append(float(np.degrees(rotation_angle(X[:3, :3], T[:3, :3]))))
                    keep = list(range(6))
                    c, lg = _yaw_score(est, T)
                    cover.append(c)
                    logs.append(lg)
                e = local(X, T)[keep]
                nees.append(float(e @ np.linalg.solve(est.covariance[np.ix_(keep, keep)], e)))
                pos.append(1e3 * float(np.linalg.norm(X[:3, 3] - T[:3, 3])))
            rows.append(
                {
                    "name": f"compare_{name}_{lik}",
                    "scenes": n,
                    "median_rotation_deg": float(np.median(rot)),
                    "p90_rotation_deg": float(np.percentile(rot, 90)),
                    "median_position_mm": float(np.median(pos)),
                    "mean_nees": float(np.mean(nees)),
                    "yaw_90_coverage": float(np.mean(cover)) if cover else float("nan"),
                    "yaw_log_score": float(np.mean(logs)) if logs else float("nan"),
                    "median_ms": 1e3 * statistics.median(times),
                }
            )
    return rows


def _two_camera_sequence(n_frames: int) -> tuple[Any, list[tuple[float, Any]]]:
    """A simulated mug seen by two cameras, no gaps: (the sequence, [(t, parsed views)] per frame)."""
    from fusion.simulate import simulate_sequence
    from kosnet.objects import load_object
    from kosnet.schema import parse_views

    seq = simulate_sequence(
        load_object("mug"), n_frames, np.random.default_rng(5), n_cameras=2, gap_frames=()
    )
    return seq, [(f["t"], parse_views(f["views"])) for f in seq.frames]


def run_tracking(quick: bool = False) -> list[dict[str, Any]]:
    """Tracker update cost over a long two-camera sequence, for both motion models.

    Each tracker runs alone over the whole sequence: the target is an absolute cost, and two
    trackers in lockstep evict each other's data from the caches (20-40% slower per update).
    """
    from fusion import Tracker

    n_frames = 300 if quick else 1000
    _, frames = _two_camera_sequence(n_frames)
    rows = []
    for motion in ("random_walk", "constant_velocity"):
        tracker = Tracker(motion=motion)
        times, cpu = [], []
        for t, views in frames:
            t0, c0 = time.perf_counter(), time.process_time()
            tracker.update(t, views)
            times.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
        early = times[50:150]
        late = times[-100:]
        rows.append(
            {
                "name": f"track_{motion}",
                "frames": n_frames,
                "median_update_ms": 1e3 * statistics.median(times[10:]),
                "median_update_cpu_ms": 1e3 * statistics.median(cpu[10:]),
                "p90_update_ms": 1e3 * float(np.percentile(times[10:], 90)),
                "growth": statistics.median(late) / statistics.median(early),
                "variables": tracker.graph_size()["variables"],
                "factors": tracker.graph_size()["factors"],
            }
        )
    return rows


RELINEARIZE_SETTINGS = ((0.01, 0.1, 1), (0.02, 0.3, 1), (0.03, 0.3, 1), (0.02, 0.3, 3), (0.02, 0.3, 10))
"""(pose threshold, velocity threshold, skip) iSAM2 relinearisation settings compared by
:func:`run_relinearize` (the default is (0.02, 0.3, 3))."""


def run_relinearize(quick: bool = False) -> list[dict[str, Any]]:
    """Constant-velocity tracking cost and accuracy for each of ``RELINEARIZE_SETTINGS``, the
    trackers in lockstep (frame k of each in turn), so that drifting load hits all alike; each update
    costs 20-40% more than alone (the trackers share the caches), so compare these rows with each
    other, not with the ``track_*`` rows."""
    from fusion import Tracker
    from fusion.tracking import TrackerConfig
    from kosnet.geometry.se3 import rotation_angle

    n_frames = 150 if quick else 300
    seq, frames = _two_camera_sequence(n_frames)
    trackers = [
        Tracker(
            motion="constant_velocity",
            config=TrackerConfig(
                relinearize_threshold=pose_thr, relinearize_velocity_threshold=vel_thr, relinearize_skip=skip
            ),
        )
        for pose_thr, vel_thr, skip in RELINEARIZE_SETTINGS
    ]
    cpu: list[list[float]] = [[] for _ in trackers]
    rot: list[list[float]] = [[] for _ in trackers]
    trans: list[list[float]] = [[] for _ in trackers]
    for i, (t, views) in enumerate(frames):
        truth = seq.truth[i].get("mug")
        for j, tracker in enumerate(trackers):
            c0 = time.process_time()
            est = tracker.update(t, views)
            cpu[j].append(time.process_time() - c0)
            if truth is not None and "mug" in est:
                T = np.asarray(est["mug"].world_from_object)
                rot[j].append(float(np.degrees(rotation_angle(T[:3, :3], truth[:3, :3]))))
                trans[j].append(1e3 * float(np.linalg.norm(T[:3, 3] - truth[:3, 3])))
    return [
        {
            "name": "track_relinearize",
            "pose_threshold": pose_thr,
            "velocity_threshold": vel_thr,
            "skip": skip,
            "frames": n_frames,
            "median_update_cpu_ms": 1e3 * statistics.median(cpu[j][10:]),
            "median_rotation_error_deg": statistics.median(rot[j]),
            "median_translation_error_mm": statistics.median(trans[j]),
        }
        for j, (pose_thr, vel_thr, skip) in enumerate(RELINEARIZE_SETTINGS)
    ]


def run(quick: bool = False) -> list[dict[str, Any]]:
    """All fusion, tracking, relinearisation and likelihood-comparison rows (see the module docstring)."""
    return run_fusion(quick) + run_tracking(quick) + run_relinearize(quick) + run_comparison(quick)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer scenes and frames")
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")
    parser.add_argument(
        "--only", choices=("fusion", "tracking", "relinearize", "comparison"), help="run one part"
    )
    args = parser.parse_args(argv)
    if args.only == "fusion":
        rows = run_fusion(args.quick)
    elif args.only == "tracking":
        rows = run_tracking(args.quick)
    elif args.only == "relinearize":
        rows = run_relinearize(args.quick)
    elif args.only == "comparison":
        rows = run_comparison(args.quick)
    else:
        rows = run(args.quick)
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    for row in rows:
        print("  ".join(f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
