"""``kosnet uncertainty``: the finite-difference information and angle spreads of one pose.

Example::

    kosnet uncertainty --object mug --pose POSE.json --camera CAM.json
    kosnet uncertainty --object mug --pose POSE.json --camera CAM.json --background 0.78,0.12,0.10 --json
    kosnet uncertainty --object mug --pose POSE.json --camera CAM.json --occluder box OCC_POSE.json

POSE.json is ``{"cam_from_object": 4x4}`` (metres); CAM.json is a camera object
``{"fx", "fy", "cx", "cy", "width", "height"}``. The finite differences are rendered at ``--fd-size``
pixels on the camera's longer side (128 by default, the size the defaults are calibrated at); at any
size the differences are averaged onto the same 128-pixel analysis grid, so the information is a
property of the pose, not of the resolution (docs/uncertainty.md).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import warnings
from typing import Any

import numpy as np

from kosnet.errors import KosnetError, field_error
from kosnet.uncertainty import (
    ANGLE_NAMES,
    DEFAULT_GRID_PX,
    DEFAULT_PIXEL_SIGMA,
    DEFAULT_SSAA,
    DEFAULT_STEP_M,
    DEFAULT_STEP_RAD,
    NoInformationWarning,
    UncertaintyError,
)

__all__ = ["add_arguments", "run", "parse_color"]

_DEFAULT_BACKGROUND = "0.5,0.5,0.5"
# The renders are supersampled up to 4x per side, and GL framebuffers stop at 16384 pixels; the
# differences are averaged onto a 128-pixel grid anyway, so larger sizes would add nothing.
MAX_FD_SIZE_PX = 4096


def parse_color(text: str, field: str = "--background") -> tuple[float, float, float]:
    """``"R,G,B"`` with floats in [0, 1] -> (r, g, b)."""
    try:
        values = tuple(float(x) for x in str(text).split(","))
    except ValueError:
        raise field_error(UncertaintyError, field, "R,G,B with floats in [0, 1]", text) from None
    if len(values) != 3 or not all(math.isfinite(v) and 0.0 <= v <= 1.0 for v in values):
        raise field_error(UncertaintyError, field, "R,G,B with floats in [0, 1]", text)
    return values  # type: ignore[return-value]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``kosnet uncertainty``."""
    parser.add_argument("--object", required=True, metavar="NAME_OR_MESH", help="built-in name or mesh file")
    parser.add_argument("--pose", required=True, metavar="POSE.json", help='{"cam_from_object": 4x4}, metres')
    parser.add_argument("--camera", required=True, metavar="CAM.json", help="camera intrinsics object")
    parser.add_argument("--json", action="store_true", help="print one JSON document instead of tables")
    parser.add_argument(
        "--background",
        default=_DEFAULT_BACKGROUND,
        metavar="R,G,B",
        help="flat background colour, floats in [0, 1]",
    )
    parser.add_argument(
        "--color", default=None, metavar="R,G,B", help="albedo of the object (default: its own)"
    )
    parser.add_argument(
        "--occluder",
        nargs=2,
        action="append",
        default=[],
        metavar=("NAME_OR_MESH", "POSE.json"),
        help="another object in the scene at a cam_from_object pose (repeatable)",
    )
    parser.add_argument(
        "--scale", type=float, default=1.0, help="scale of mesh files (0.001 for millimetres)"
    )
    parser.add_argument(
        "--symmetry", default=None, choices=("none", "continuous_z", "box"), help="override symmetry"
    )
    parser.add_argument(
        "--pixel-sigma", type=float, default=DEFAULT_PIXEL_SIGMA, help="per-measurement sigma"
    )
    parser.add_argument("--step-rad", type=float, default=DEFAULT_STEP_RAD, help="rotation step, radians")
    parser.add_argument("--step-m", type=float, default=DEFAULT_STEP_M, help="translation step, metres")
    parser.add_argument("--ssaa", type=int, default=DEFAULT_SSAA, help="supersampling factor of the renders")
    parser.add_argument(
        "--fd-size",
        type=int,
        default=DEFAULT_GRID_PX,
        help=f"render the differences at this many pixels on the longer side, 8 to {MAX_FD_SIZE_PX} "
        "(0: the camera's own size)",
    )


def _matrix_text(M: np.ndarray, labels: tuple[str, ...]) -> str:
    head = " " * 8 + "".join(f"{lab:>12}" for lab in labels)
    rows = [f"{lab:>8}" + "".join(f"{x:12.4g}" for x in row) for lab, row in zip(labels, M, strict=True)]
    return "\n".join([head, *rows])


def _compute(args: argparse.Namespace) -> dict[str, Any]:
    from kosnet.geometry import kos_from_pose
    from kosnet.objects import load_object
    from kosnet.render import Renderer, Scene, SceneObject
    from kosnet.schema.files import read_camera_file, read_pose_file
    from kosnet.uncertainty import angle_stds, fd_camera, pose_covariance, pose_information

    camera = read_camera_file(args.camera)
    pose = read_pose_file(args.pose)
    obj = load_object(args.object, symmetry=args.symmetry, scale=args.scale)
    color = None if args.color is None else parse_color(args.color, "--color")
    background = parse_color(args.background)
    fd_size = args.fd_size
    if isinstance(fd_size, bool) or fd_size < 0 or 0 < fd_size < 8 or fd_size > MAX_FD_SIZE_PX:
        expected = f"0 (the camera's size) or an integer in [8, {MAX_FD_SIZE_PX}]"
        raise field_error(UncertaintyError, "--fd-size", expected, fd_size)
    kos = kos_from_pose(pose, camera, obj)  # validates: in front of the camera, outside the sphere
    objects = [SceneObject(obj, pose, color=color)]
    for i, (name, occ_pose_path) in enumerate(args.occluder):
        try:
            occ = load_object(name, scale=args.scale)
        except KosnetError as err:
            raise type(err)(f"--occluder[{i}]: {err}", field=f"occluder[{i}]") from None
        objects.append(SceneObject(occ, read_pose_file(occ_pose_path)))
    fd_cam = camera if args.fd_size == 0 else fd_camera(camera, args.fd_size)
    # Poses are in metres and do not change with the image size; only the intrinsics do.
    renderer = Renderer(fd_cam)
    scene = Scene(objects, background=background)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", NoInformationWarning)
        L = pose_information(
            renderer,
            scene,
            0,
            pixel_sigma=args.pixel_sigma,
            step_rad=args.step_rad,
            step_m=args.step_m,
            ssaa=args.ssaa,
            grid_px=DEFAULT_GRID_PX,
        )
    messages = [str(w.message) for w in caught if issubclass(w.category, NoInformationWarning)]
    stds = angle_stds(L, pose, camera, obj)
    C = pose_covariance(L, obj)
    return {
        "object": obj.name,
        "camera": camera.to_json(),
        "cam_from_object": pose.tolist(),
        "kos": kos.to_json(),
        "settings": {
            "pixel_sigma": float(args.pixel_sigma),
            "step_rad": float(args.step_rad),
            "step_m": float(args.step_m),
            "ssaa": int(args.ssaa),
            "fd_size": [fd_cam.width, fd_cam.height],
            "background": list(background),
            "occluders": [name for name, _ in args.occluder],
            "tangent": "[omega_x, omega_y, omega_z, v_x, v_y, v_z], right perturbation (GTSAM Pose3)",
        },
        "information": L.tolist(),
        "covariance": C.tolist(),
        "angle_stds_rad": {**{k: stds[k] for k in ANGLE_NAMES}, "raw": stds["raw"]},
        "angle_stds_deg": {
            **{k: math.degrees(stds[k]) for k in ANGLE_NAMES},
            "raw": {k: math.degrees(v) for k, v in stds["raw"].items()},
        },
        "warnings": messages,
    }


def run(args: argparse.Namespace) -> int:
    """Run ``kosnet uncertainty``; prints the report (JSON with ``--json``). Returns 0."""
    report = _compute(args)
    for message in report["warnings"]:
        print(f"kosnet uncertainty: warning: {message}", file=sys.stderr)
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    labels = ("w_x", "w_y", "w_z", "v_x", "v_y", "v_z")
    s = report["settings"]
    print(
        f"object {report['object']}: FD at {s['fd_size'][0]}x{s['fd_size'][1]} px, ssaa {s['ssaa']}, "
        f"pixel_sigma {s['pixel_sigma']:g}, step {s['step_rad']:g} rad / {s['step_m']:g} m"
    )
    print("tangent: [omega (rad), v (m)], right perturbation cam_from_object * Exp(xi) (GTSAM)")
    print("\ninformation Lambda (rad^-2, rad^-1 m^-1, m^-2):")
    print(_matrix_text(np.asarray(report["information"]), labels))
    print("\ncovariance (Lambda_sym + prior)^-1 (rad^2, rad m, m^2):")
    print(_matrix_text(np.asarray(report["covariance"]), labels))
    deg = report["angle_stds_deg"]
    print("\nangle standard deviations (degrees):")
    print(f"{'':>12}{'symmetry':>10}{'raw FD':>10}")
    for k in ANGLE_NAMES:
        print(f"{k:>12}{deg[k]:10.2f}{deg['raw'][k]:10.2f}")
    return 0
