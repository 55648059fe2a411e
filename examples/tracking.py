"""Tracking: a mug moving in front of two cameras, with an occlusion gap, tracked over time.

    python examples/tracking.py                                  # headless, prints the errors
    python examples/tracking.py --save tracking.rrd              # and records everything for Rerun
    python examples/tracking.py --motion random_walk --spawn     # opens a viewer where one is installed

The detections are synthetic (:func:`fusion.simulate.simulate_sequence`): what a calibrated network
would output for a mug drifting at about 5 cm/s and turning at 20 deg/s in front of static cameras.
Whenever a camera looks at the back of the body the handle is hidden, and that camera's azimuth
histogram is a flat band; during the gap no camera detects anything. :class:`fusion.Tracker` (a
fixed-lag smoother with a motion model, docs/tracking.md) is compared with :func:`fusion.fuse` run on
each frame alone, which has no estimate in the gap.

The recording holds the cameras (``world/cam<i>``: Transform3D + Pinhole, with the detections' and the
truth's bounding circles under ``image``), the mug's true, tracked and per-frame meshes
(``world/mug/truth``, ``world/mug/estimate``, ``world/mug/per_frame``), the tracker's covariance
ellipsoids (``world/mug/position_cov``, ``rotation_cov``), the yaw posterior and each camera's azimuth
histogram (``charts/...``), and the errors over time (``errors/...``), on the ``frame`` and ``time``
timelines.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from fusion import Tracker, fuse
from fusion.rerun_viz import RerunLogger, add_rerun_args, default_blueprint, open_recording
from fusion.simulate import DEFAULT_CAMERA, SyntheticSequence, simulate_sequence
from fusion.tracking import MOTION_MODELS
from kosnet.geometry import kos_from_pose
from kosnet.geometry.se3 import inverse
from kosnet.metrics import rotation_error, translation_error
from kosnet.objects import ObjectModel, load_object
from kosnet.schema import FusedEstimate, parse_views


@dataclass
class FrameResult:
    """One frame: the truth, the tracker's estimate and the per-frame fusion (None in a gap).

    Errors are in degrees (rotation, symmetry-aware) and metres (translation); None without an estimate.
    """

    t: float
    truth: np.ndarray
    tracked: FusedEstimate
    per_frame: FusedEstimate | None
    tracked_err: tuple[float, float]
    per_frame_err: tuple[float, float] | None

    @property
    def detected(self) -> bool:
        """Whether any camera detected the object in this frame."""
        return self.per_frame is not None


def pose_error(est: np.ndarray, truth: np.ndarray, obj: ObjectModel) -> tuple[float, float]:
    """(rotation error in degrees, modulo the object's symmetry; translation error in metres)."""
    return (
        math.degrees(rotation_error(est[:3, :3], truth[:3, :3], obj.symmetry)),
        translation_error(est[:3, 3], truth[:3, 3]),
    )


def track_sequence(
    seq: SyntheticSequence,
    obj: ObjectModel,
    *,
    motion: str = "constant_velocity",
    lag_s: float = 1.0,
    likelihood: str = "histogram",
) -> list[FrameResult]:
    """Run the tracker and per-frame fusion over the sequence (no logging here)."""
    objects = {obj.name: obj}
    tracker = Tracker(objects, motion=motion, lag_s=lag_s, likelihood=likelihood)
    results = []
    for frame, truth in zip(seq.frames, seq.truth, strict=True):
        views = parse_views(frame["views"])
        tracked = tracker.update(frame["t"], views)[obj.name]
        per_frame = fuse(views, objects, likelihood=likelihood).get(obj.name) if views else None
        X = truth[obj.name]
        results.append(
            FrameResult(
                t=float(frame["t"]),
                truth=X,
                tracked=tracked,
                per_frame=per_frame,
                tracked_err=pose_error(tracked.world_from_object, X, obj),
                per_frame_err=None if per_frame is None else pose_error(per_frame.world_from_object, X, obj),
            )
        )
    return results


def summarize(results: list[FrameResult]) -> dict[str, Any]:
    """Median errors of both methods over the frames with detections, and the tracker's in the gaps."""
    seen = [r for r in results if r.detected]
    gap = [r for r in results if not r.detected]

    def medians(errs: list[tuple[float, float]]) -> dict[str, float | None]:
        if not errs:
            return {"rotation_error_deg": None, "translation_error_m": None}
        a = np.asarray(errs)
        return {
            "rotation_error_deg": float(np.median(a[:, 0])),
            "translation_error_m": float(np.median(a[:, 1])),
        }

    return {
        "frames": len(results),
        "detected_frames": len(seen),
        "tracker": medians([r.tracked_err for r in seen]),
        "per_frame": medians([r.per_frame_err for r in seen if r.per_frame_err is not None]),
        "tracker_in_gap": medians([r.tracked_err for r in gap]),
    }


def format_summary(summary: dict[str, Any]) -> str:
    """The printed comparison, honest whichever way it goes."""

    def row(label: str, m: dict[str, float | None], count: str) -> str:
        if m["rotation_error_deg"] is None:
            return f"{label:<22} {'-':>14} {'-':>17} {count:>10}"
        rot, trans_mm = m["rotation_error_deg"], 1e3 * m["translation_error_m"]
        return f"{label:<22} {rot:>14.2f} {trans_mm:>17.2f} {count:>10}"

    n, d = summary["frames"], summary["detected_frames"]
    lines = [
        f"{'median error':<22} {'rotation (deg)':>14} {'translation (mm)':>17} {'frames':>10}",
        row("per-frame fuse", summary["per_frame"], f"{d}/{n}"),
        row("tracker", summary["tracker"], f"{d}/{n}"),
        row("tracker, in the gap", summary["tracker_in_gap"], f"{n - d}/{n}"),
    ]
    tr, pf = summary["tracker"], summary["per_frame"]
    if tr["rotation_error_deg"] is not None and pf["rotation_error_deg"] is not None:
        for key, what in (("rotation_error_deg", "rotation"), ("translation_error_m", "translation")):
            change = 100.0 * (tr[key] / max(pf[key], 1e-12) - 1.0)
            verdict = "lower" if change < 0 else "NOT lower"
            lines.append(f"tracker median {what} error is {verdict} than per-frame fusion ({change:+.0f}%)")
    if n > d:
        lines.append(
            f"per-frame fusion has no estimate in {n - d} frames without detections; the tracker predicts"
        )
    return "\n".join(lines)


def log_sequence(
    log: RerunLogger, seq: SyntheticSequence, obj: ObjectModel, results: list[FrameResult]
) -> None:
    """Log the cameras, meshes, covariances, histograms and errors of every frame."""
    if not log.enabled:
        return
    names = [f"cam{c}" for c in range(len(seq.world_from_camera))]
    name = obj.name
    log.world_axes()
    log.set_frame(0, 0.0)
    for cam, W in zip(names, seq.world_from_camera, strict=True):
        log.camera(cam, DEFAULT_CAMERA, W)
    per_frame_shown = False
    for k, (frame, r) in enumerate(zip(seq.frames, results, strict=True)):
        log.set_frame(k, r.t)
        X = r.tracked.world_from_object
        if k == 0:
            log.object_mesh(f"{name}/truth", obj, r.truth, color=(60, 200, 90))
            log.object_mesh(f"{name}/estimate", obj, X, color=(220, 60, 50))
        else:
            log.object_pose(f"{name}/truth", r.truth)
            log.object_pose(f"{name}/estimate", X)
        log.covariance(name, X, r.tracked.covariance, radius_m=obj.bounding_radius)
        log.histogram("yaw_posterior", r.tracked.yaw_posterior)
        rot, trans = r.tracked_err
        log.scalar("errors/rotation_deg/tracker", rot)
        log.scalar("errors/translation_mm/tracker", 1e3 * trans)
        log.scalar(
            "errors/position_sigma_mm/tracker", 1e3 * math.sqrt(float(np.trace(r.tracked.covariance[3:, 3:])))
        )
        if r.per_frame is not None and r.per_frame_err is not None:
            if per_frame_shown:
                log.object_pose(f"{name}/per_frame", r.per_frame.world_from_object)
            else:
                log.object_mesh(
                    f"{name}/per_frame", obj, r.per_frame.world_from_object, color=(120, 140, 230)
                )
                per_frame_shown = True
            log.scalar("errors/rotation_deg/per_frame", r.per_frame_err[0])
            log.scalar("errors/translation_mm/per_frame", 1e3 * r.per_frame_err[1])
        elif per_frame_shown:
            log.clear(f"world/{name}/per_frame")
            per_frame_shown = False
        views = frame["views"]  # one document per camera, in camera order; none in a gap
        for c, (cam, W) in enumerate(zip(names, seq.world_from_camera, strict=True)):
            truth_kos = kos_from_pose(inverse(W) @ r.truth, DEFAULT_CAMERA, obj)
            log.detection_overlay(
                cam,
                name,
                truth_kos.center_px,
                truth_kos.radius_px,
                truth_kos.north_px,
                color=(60, 120, 255),
                tag="truth",
            )
            dets = [d for d in views[c]["detections"] if d["object"] == name] if c < len(views) else []
            if dets:
                d = dets[0]
                log.detection_overlay(
                    cam,
                    name,
                    np.asarray(d["center_px"]),
                    d["radius_px"],
                    np.asarray(d["north_px"]) if "north_px" in d else None,
                )
                log.histogram(f"{cam}/azimuth", np.asarray(d["azimuth_hist"]))
            else:
                log.clear(f"world/{cam}/image/detection")
                log.clear(f"charts/{cam}/azimuth")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--frames", type=int, default=120, help="number of frames")
    parser.add_argument("--fps", type=float, default=30.0, help="frame rate, Hz")
    parser.add_argument("--cameras", type=int, default=2, help="number of static cameras")
    parser.add_argument(
        "--gap",
        type=int,
        nargs=2,
        metavar=("START", "END"),
        default=(60, 80),
        help="frames [START, END) without detections (an occlusion); END <= START for none",
    )
    parser.add_argument("--motion", choices=MOTION_MODELS, default="constant_velocity")
    parser.add_argument("--lag", type=float, default=1.0, help="smoothing window, seconds")
    parser.add_argument("--likelihood", choices=("histogram", "gaussian"), default="histogram")
    add_rerun_args(parser)
    args = parser.parse_args(argv)
    if args.frames < 2 or args.cameras < 1 or args.fps <= 0:
        parser.error("--frames must be >= 2, --cameras >= 1 and --fps > 0")

    mug = load_object("mug")
    gap = ((args.gap[0], args.gap[1]),) if args.gap[1] > args.gap[0] else ()
    seq = simulate_sequence(
        mug,
        args.frames,
        np.random.default_rng(args.seed),
        n_cameras=args.cameras,
        fps=args.fps,
        gap_frames=gap,
        camera=DEFAULT_CAMERA,
        pose_prior=args.likelihood == "gaussian",
    )
    results = track_sequence(seq, mug, motion=args.motion, lag_s=args.lag, likelihood=args.likelihood)
    summary = summarize(results)

    names = [f"cam{c}" for c in range(args.cameras)]
    blueprint = (
        default_blueprint(names, ["yaw_posterior"] + [f"{n}/azimuth" for n in names])
        if (args.save or args.spawn)
        else None
    )
    log = RerunLogger(
        open_recording("kosnet_tracking", save=args.save, spawn=args.spawn, blueprint=blueprint),
        save=args.save,
    )
    log_sequence(log, seq, mug, results)
    table = format_summary(summary)
    log.text("summary", "```\n" + table + "\n```")
    log.close()

    missing = [k for k, r in enumerate(results) if not r.detected]
    gap_text = f"no detections in frames {missing[0]}-{missing[-1]}" if missing else "no gap"
    print(
        f"tracking a mug over {args.frames} frames at {args.fps:g} Hz, {args.cameras} cameras, {gap_text}, "
        f"motion {args.motion}"
    )
    print(table)
    print(f"wrote {args.save}" if args.save else "nothing saved (use --save FILE.rrd)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
