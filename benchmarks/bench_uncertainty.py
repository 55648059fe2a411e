"""Finite-difference information: cost per sample, and the sensitivity of the spreads to the settings.

``python -m benchmarks.bench_uncertainty [--quick] [--json]`` times one information matrix at 128 x 128
(``pose_information``: one batch of 12 renders, supersampled 4x, float read-back, the differences and
J^T J; by default only the target's window is rendered, and once more with ``crop=False``) against 12
single ``Renderer.render`` calls of the same scene (uint8 rgb + depth + instance), interleaved over
several rounds, keeping the median.

``python -m benchmarks.bench_uncertainty --sensitivity`` prints the table of docs/uncertainty.md: the
azimuth spread of the reference mug poses (handle visible, sideways, hidden), of the mug on its own
colour, of the symmetric can (raw FD) and the lateral / depth translation spreads, for a range of
steps, supersampling factors, pixel sigmas and mesh tessellations.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import time
import warnings
from typing import Any

import numpy as np

_GREY = (0.45, 0.5, 0.55)


def _setup() -> dict[str, Any]:
    from kosnet.objects import load_object
    from kosnet.render import Renderer
    from kosnet.uncertainty import orbit_pose, reference_camera

    camera = reference_camera()
    return {
        "camera": camera,
        "renderer": Renderer(camera),
        "mug": load_object("mug"),
        "can": load_object("can"),
        "visible": orbit_pose(math.radians(30.0), math.radians(20.0), 0.5),
        "sideways": orbit_pose(0.0, math.radians(20.0), 0.5),
        "hidden": orbit_pose(math.radians(270.0), math.radians(20.0), 0.5),
    }


def _scene(obj: Any, pose: np.ndarray, background: Any = _GREY, extra: tuple = ()) -> Any:
    from kosnet.render import Scene, SceneObject

    return Scene([SceneObject(obj, pose), *extra], background=background)


def _median_time(fn: Any, rounds: int) -> float:
    fn()  # warm-up: uploads, framebuffers, shader variants
    times = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def run(quick: bool = False) -> list[dict[str, Any]]:
    """Time FD information per sample at 128 x 128 against 12 single renders.

    Returns:
        one dict per case: ``name``, ``seconds_per_sample`` (FD, the default target window),
        ``seconds_per_sample_full_frame`` (FD with ``crop=False``), ``seconds_12_single`` (12 x
        ``Renderer.render`` at the same supersampling), ``ratio`` (FD / 12 single) and the set-up.
    """
    import trimesh

    from kosnet.render import SceneObject
    from kosnet.uncertainty import DEFAULT_SSAA, RENDERS_PER_SAMPLE, pose_information

    s = _setup()
    r = s["renderer"]
    rounds = 3 if quick else 15
    clutter = tuple(
        SceneObject(trimesh.creation.box(extents=(0.05, 0.04, 0.06)), _offset(s["visible"], dx, dy))
        for dx, dy in ((-0.12, 0.1), (0.12, -0.1), (0.12, 0.1))
    )
    cases = {
        "mug": _scene(s["mug"], s["visible"]),
        "mug + 3 distractors": _scene(s["mug"], s["visible"], extra=clutter),
    }
    rows = []
    for name, sc in cases.items():
        fd_times, full_times, single_times = [], [], []
        fd = lambda sc=sc: pose_information(r, sc, 0)  # noqa: E731
        full = lambda sc=sc: pose_information(r, sc, 0, crop=False)  # noqa: E731
        single = lambda sc=sc: [r.render(sc, ssaa=DEFAULT_SSAA) for _ in range(RENDERS_PER_SAMPLE)]  # noqa: E731
        for _ in range(rounds):  # interleaved, so that load from other processes hits all three
            fd_times.append(_median_time(fd, 1))
            full_times.append(_median_time(full, 1))
            single_times.append(_median_time(single, 1))
        t_fd, t_single = statistics.median(fd_times), statistics.median(single_times)
        rows.append(
            {
                "name": f"fd_information_128 ({name})",
                "seconds_per_sample": t_fd,
                "seconds_per_sample_full_frame": statistics.median(full_times),
                "seconds_12_single": t_single,
                "ratio": t_fd / t_single,
                "renders_per_sample": RENDERS_PER_SAMPLE,
                "ssaa": DEFAULT_SSAA,
                "triangles": int(sum(len(o.mesh.faces) for o in sc.objects)),
                "rounds": rounds,
            }
        )
    return rows


def _offset(pose: np.ndarray, dx: float, dy: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = pose[:3, 3] + [dx, dy, 0.05]
    return T


def _spreads(s: dict[str, Any], mug: Any, **kw: Any) -> dict[str, float]:
    """Azimuth spreads (deg) of the reference cases and translation spreads (mm) at one setting."""
    from kosnet.uncertainty import angle_stds, pose_covariance, pose_information

    r, cam = s["renderer"], s["camera"]
    out = {}
    for key in ("visible", "sideways", "hidden"):
        L = pose_information(r, _scene(mug, s[key]), 0, **kw)
        out[key] = math.degrees(angle_stds(L, s[key], cam, mug)["azimuth"])
        if key == "visible":
            R = s[key][:3, :3]
            C = R @ pose_covariance(L, mug)[3:, 3:] @ R.T  # camera axes
            out["lateral_mm"] = 1000 * math.sqrt(C[0, 0])
            out["depth_mm"] = 1000 * math.sqrt(C[2, 2])
            L_vis = L
    L = pose_information(r, _scene(mug, s["visible"], background=mug.color), 0, **kw)
    out["camouflage"] = math.degrees(angle_stds(L, s["visible"], cam, mug)["azimuth"])
    L = pose_information(r, _scene(s["can"], s["visible"]), 0, **kw)
    out["can_raw"] = math.degrees(angle_stds(L, s["visible"], cam, s["can"])["raw"]["azimuth"])
    out["_L"] = L_vis  # type: ignore[assignment]
    return out


def sensitivity() -> list[dict[str, Any]]:
    """The sensitivity table: one row per setting, the defaults first."""
    from kosnet.objects import ObjectModel
    from kosnet.objects.procedural import mug_mesh
    from kosnet.uncertainty import DEFAULT_PIXEL_SIGMA, DEFAULT_SSAA, DEFAULT_STEP_M, DEFAULT_STEP_RAD

    s = _setup()
    mug = s["mug"]
    settings: list[tuple[str, dict[str, Any], Any]] = [("defaults", {}, mug)]
    settings += [
        (f"step_rad {v:g}", {"step_rad": v}, mug) for v in (0.005, 0.01, 0.02, 0.1) if v != DEFAULT_STEP_RAD
    ]
    settings += [(f"step_m {v:g}", {"step_m": v}, mug) for v in (0.0005, 0.001, 0.005) if v != DEFAULT_STEP_M]
    settings += [(f"ssaa {v}", {"ssaa": v}, mug) for v in (1, 2, 8) if v != DEFAULT_SSAA]
    settings += [
        (f"pixel_sigma {v:g}", {"pixel_sigma": v}, mug) for v in (0.5, 2.0) if v != DEFAULT_PIXEL_SIGMA
    ]
    for sections in (96, 192):
        fine = ObjectModel("mug", mug_mesh(sections), mug.symmetry, mug.color)
        settings.append((f"mug mesh {sections} sections", {}, fine))
    rows = []
    base_L = None
    for name, kw, obj in settings:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            out = _spreads(s, obj, **kw)
        L = out.pop("_L")
        if base_L is None:
            base_L = L
        for key, sl in (("dLambda_rot", slice(0, 3)), ("dLambda_trans", slice(3, 6))):
            out[key] = float(np.linalg.norm((L - base_L)[sl, sl]) / np.linalg.norm(base_L[sl, sl]))
        out["hidden/visible"] = out["hidden"] / out["visible"]
        out["camouflage/visible"] = out["camouflage"] / out["visible"]
        rows.append({"setting": name, **out})
    return rows


def _markdown(rows: list[dict[str, Any]]) -> str:
    cols = [
        ("setting", "setting", "{}"),
        ("visible", "visible", "{:.2f}"),
        ("sideways", "sideways", "{:.2f}"),
        ("hidden", "hidden", "{:.1f}"),
        ("hidden/visible", "hidden / visible", "{:.1f}"),
        ("camouflage/visible", "camouflage / visible", "{:.2f}"),
        ("can_raw", "can raw", "{:.1f}"),
        ("lateral_mm", "lateral mm", "{:.2f}"),
        ("depth_mm", "depth mm", "{:.2f}"),
        ("dLambda_rot", "dLambda rot", "{:.2f}"),
        ("dLambda_trans", "dLambda trans", "{:.2f}"),
    ]
    lines = ["| " + " | ".join(c[1] for c in cols) + " |", "|" + "---|" * len(cols)]
    for row in rows:
        lines.append("| " + " | ".join(fmt.format(row[key]) for key, _, fmt in cols) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer rounds")
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")
    parser.add_argument(
        "--sensitivity", action="store_true", help="the sensitivity table of docs/uncertainty.md"
    )
    args = parser.parse_args(argv)
    rows = sensitivity() if args.sensitivity else run(args.quick)
    if args.json:
        print(json.dumps(rows, indent=2))
    elif args.sensitivity:
        print(_markdown(rows))
    else:
        for row in rows:
            print(
                f"{row['name']}: {1000 * row['seconds_per_sample']:.1f} ms per sample "
                "(12 renders, one batch; "
                f"{1000 * row['seconds_per_sample_full_frame']:.1f} ms full frame), "
                f"12 single renders {1000 * row['seconds_12_single']:.1f} ms, ratio {row['ratio']:.2f}, "
                f"{row['triangles']} triangles"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
