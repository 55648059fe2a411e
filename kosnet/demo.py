"""The end-to-end demo (``kosnet demo``, ``make demo``, ``examples/multi_camera_fusion.py``).

A built-in mug stands on a procedural background and is seen by several calibrated cameras around it,
one of them from the side where the body hides the handle. Every view is rendered, the shipped network
detects the mug in each, and GTSAM fuses the views. The per-view and fused errors are printed and
written to ``summary.json``; ``demo.rrd`` holds the whole pipeline for Rerun.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from kosnet.errors import KosnetError, check_seed
from kosnet.geometry import CameraIntrinsics
from kosnet.geometry.se3 import inverse, rot_z
from kosnet.metrics import add, rotation_error, translation_error
from kosnet.objects import ObjectModel, load_object

__all__ = ["DemoConfig", "DemoView", "look_at", "demo_views", "pose_errors", "run_demo", "format_table"]


@dataclass(frozen=True)
class DemoConfig:
    """Demo settings.

    Attributes:
        seed: randomises the background, distractors, lights and the mug's yaw.
        view_azimuths_deg: camera azimuths in the mug's frame (270 deg looks at the side opposite the
            handle, which the body hides).
        elevation_deg: camera elevation above the table.
        distance_m: camera distance from the mug.
        width, height: image size; focal length ``focal_scale * width``.
        weights: shipped name or path of the network.
        likelihood: ``"histogram"`` or ``"gaussian"`` fusion.
        distractors: number of random distractor objects on the table.
    """

    seed: int = 0
    view_azimuths_deg: tuple[float, ...] = (10.0, 100.0, 190.0, 270.0)
    elevation_deg: float = 30.0
    distance_m: float = 0.55
    width: int = 256
    height: int = 256
    focal_scale: float = 1.2
    weights: str = "kosnet-kp7-small"
    likelihood: str = "histogram"
    distractors: int = 3
    object_name: str = "mug"

    def __post_init__(self) -> None:
        check_seed(KosnetError, "seed", self.seed)


@dataclass
class DemoView:
    """One rendered view with its ground truth."""

    name: str
    camera: CameraIntrinsics
    world_from_cam: np.ndarray
    cam_from_obj: np.ndarray
    rgb: np.ndarray
    handle_hidden: bool = False
    extras: dict[str, Any] = field(default_factory=dict)


def look_at(
    eye_world: np.ndarray, target_world: np.ndarray, up_world: tuple[float, float, float] = (0.0, 0.0, 1.0)
) -> np.ndarray:
    """world_from_cam of an OpenCV camera at ``eye_world`` looking at ``target_world`` (y points down)."""
    z = np.asarray(target_world, dtype=np.float64) - np.asarray(eye_world, dtype=np.float64)
    z /= np.linalg.norm(z)
    x = np.cross(z, up_world)
    if np.linalg.norm(x) < 1e-9:
        x = np.cross(z, [1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], axis=1)
    T[:3, 3] = eye_world
    return T


def demo_views(cfg: DemoConfig, obj: ObjectModel) -> tuple[np.ndarray, list[DemoView]]:
    """Render the demo scene: (world_from_obj, views)."""
    from kosnet.render import Renderer, Scene, SceneObject, procedural_background, random_distractor
    from kosnet.render.scene import DirectionalLight

    rng = np.random.default_rng(cfg.seed)
    yaw = float(rng.uniform(0.0, 2.0 * math.pi))
    world_from_obj = rot_z(yaw)
    world_from_obj[:3, 3] = [0.0, 0.0, -obj.bbox[0, 2]]  # standing on the table z = 0
    target = world_from_obj[:3, 3]
    f = cfg.focal_scale * cfg.width
    camera = CameraIntrinsics(f, f, (cfg.width - 1) / 2.0, (cfg.height - 1) / 2.0, cfg.width, cfg.height)
    renderer = Renderer(camera, ssaa=2)
    background = procedural_background(rng, cfg.width, cfg.height)
    # Distractors on the table around the mug, outside its footprint.
    distractors = []
    for _ in range(cfg.distractors):
        mesh, material = random_distractor(rng, size_m=(0.03, 0.08))
        ang = rng.uniform(0, 2 * math.pi)
        r = rng.uniform(0.13, 0.2)
        T = np.eye(4)
        T[:3, 3] = [r * math.cos(ang), r * math.sin(ang), float(-mesh.bounds[0, 2])]
        distractors.append((mesh, material, T))
    el = math.radians(cfg.elevation_deg)
    views = []
    for i, az_deg in enumerate(cfg.view_azimuths_deg):
        az = yaw + math.radians(az_deg)
        eye = target + cfg.distance_m * np.array(
            [math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)]
        )
        world_from_cam = look_at(eye, target)
        cam_from_world = inverse(world_from_cam)
        objects = [SceneObject(obj, cam_from_world @ world_from_obj, color=obj.color)]
        objects += [SceneObject(m, cam_from_world @ T, material=mat) for m, mat, T in distractors]
        scene = Scene(
            objects=objects,
            background=background,
            lights=(DirectionalLight(direction=(-0.4, 0.5, 1.0), intensity=0.9),),
            ambient=0.35,
        )
        rgb = renderer.render(scene).rgb
        hidden = abs(((az_deg - 270.0) + 180.0) % 360.0 - 180.0) < 30.0
        views.append(
            DemoView(f"cam{i}", camera, world_from_cam, cam_from_world @ world_from_obj, rgb, hidden)
        )
    return world_from_obj, views


def pose_errors(
    world_from_obj_est: np.ndarray, world_from_obj_true: np.ndarray, obj: ObjectModel, points: np.ndarray
) -> dict[str, float]:
    """ADD (m), rotation error (deg, symmetry-aware) and translation error (m)."""
    return {
        "add_m": float(add(world_from_obj_est, world_from_obj_true, points)),
        "rotation_error_deg": float(
            math.degrees(
                rotation_error(world_from_obj_est[:3, :3], world_from_obj_true[:3, :3], obj.symmetry)
            )
        ),
        "translation_error_m": float(
            translation_error(world_from_obj_est[:3, 3], world_from_obj_true[:3, 3])
        ),
    }


def format_table(summary: dict[str, Any]) -> str:
    """The printed comparison of per-view and fused errors."""
    lines = [f"{'view':<14} {'ADD (cm)':>9} {'rot (deg)':>10} {'trans (cm)':>11}"]
    for v in summary["views"]:
        label = v["name"] + (" (hidden)" if v.get("handle_hidden") else "")
        if v.get("add_m") is None:
            lines.append(f"{label:<14} {'no detection':>32}")
            continue
        lines.append(
            f"{label:<14} {100 * v['add_m']:>9.2f} {v['rotation_error_deg']:>10.2f} "
            f"{100 * v['translation_error_m']:>11.2f}"
        )
    f = summary["fused"]
    if f.get("add_m") is None:
        lines.append(f"{'fused':<14} {'no estimate':>32}")
    else:
        lines.append(
            f"{'fused':<14} {100 * f['add_m']:>9.2f} {f['rotation_error_deg']:>10.2f} "
            f"{100 * f['translation_error_m']:>11.2f}"
        )
    per_view = [v["add_m"] for v in summary["views"] if v.get("add_m") is not None]
    if per_view and f.get("add_m") is not None:
        med = float(np.median(per_view))
        verdict = "better than" if f["add_m"] < med else "NOT better than"
        lines.append(
            f"fused ADD {100 * f['add_m']:.2f} cm is {verdict} the median single view ({100 * med:.2f} cm)"
        )
    return "\n".join(lines)


def run_demo(
    cfg: DemoConfig, out_dir: str | Path, *, rrd: bool = True, spawn: bool = False
) -> dict[str, Any]:
    """Render, detect, fuse, report. Writes ``summary.json`` (and ``demo.rrd``) into ``out_dir``."""
    from fusion import fuse
    from fusion.rerun_viz import RerunLogger, check_recording_path, default_blueprint, open_recording
    from kosnet.decode.overlay import belief_layers, map_to_image
    from kosnet.decode.predictor import Predictor
    from kosnet.schema.jsonio import write_json_atomic

    start = time.perf_counter()
    out = Path(out_dir)
    rrd_path = out / "demo.rrd" if rrd else None
    if rrd_path is not None:  # before any work: a run that cannot publish its recording fails now
        check_recording_path(rrd_path, option="demo.rrd")
    out.mkdir(parents=True, exist_ok=True)
    obj = load_object(cfg.object_name)
    predictor = Predictor(cfg.weights)
    predictor.object_model(cfg.object_name)
    world_from_obj, views = demo_views(cfg, obj)
    points = obj.points(1000)
    names = [v.name for v in views]
    log = RerunLogger(
        open_recording(
            "kosnet_demo",
            save=rrd_path,
            spawn=spawn,
            blueprint=default_blueprint(names, ["yaw_posterior"] + [f"{n}/azimuth" for n in names]),
        ),
        save=rrd_path,
    )
    try:
        log.world_axes()
        log.set_frame(0)
        log.object_mesh(f"{cfg.object_name}/truth", obj, world_from_obj, color=(60, 200, 90))
        docs, view_rows = [], []
        for v in views:
            pred = predictor.predict(
                v.rgb, v.camera, world_from_camera=v.world_from_cam, objects=[cfg.object_name]
            )
            docs.append(pred.view)
            log.camera(v.name, v.camera, v.world_from_cam, v.rgb)
            if "keypoints" in pred.maps:
                size = (v.camera.width, v.camera.height)
                layers = belief_layers(pred.maps)
                log.beliefs(v.name, {k: map_to_image(m, pred, size) for k, m in layers.items()}, size)
            row: dict[str, Any] = {
                "name": v.name,
                "handle_hidden": v.handle_hidden,
                "add_m": None,
                "rotation_error_deg": None,
                "translation_error_m": None,
            }
            dets = sorted(pred.view.detections, key=lambda d: -d.score)
            if dets and dets[0].cam_from_object is not None:
                d = dets[0]
                row.update(pose_errors(v.world_from_cam @ d.cam_from_object, world_from_obj, obj, points))
                log.detection_overlay(v.name, cfg.object_name, d.center_px, d.radius_px, d.north_px)
                log.histogram(f"{v.name}/azimuth", d.azimuth_hist)
                log.histogram(f"{v.name}/elevation", d.elevation_hist)
                log.histogram(f"{v.name}/inplane_x", d.inplane_x_hist)
            view_rows.append(row)
        fused_row: dict[str, Any] = {"add_m": None, "rotation_error_deg": None, "translation_error_m": None}
        fused_docs = []
        try:
            estimates = fuse(docs, {cfg.object_name: obj}, likelihood=cfg.likelihood)
        except Exception as err:  # noqa: BLE001 - report, never crash the demo
            estimates = {}
            fused_row["error"] = str(err)
        est = estimates.get(cfg.object_name)
        if est is not None:
            fused_row.update(pose_errors(est.world_from_object, world_from_obj, obj, points))
            fused_row.update(
                {
                    "iterations": est.iterations,
                    "time_s": est.time_s,
                    "inliers": [vf.inlier for vf in est.views],
                }
            )
            log.object_mesh(f"{cfg.object_name}/estimate", obj, est.world_from_object, color=(220, 60, 50))
            log.covariance(
                cfg.object_name, est.world_from_object, est.covariance, radius_m=obj.bounding_radius
            )
            log.histogram("yaw_posterior", est.yaw_posterior)
            fused_docs = [e.to_json() for e in estimates.values()]
        for i, row in enumerate(view_rows):
            log.set_frame(i)
            if row["add_m"] is not None:
                log.scalar("view_add_cm", 100 * row["add_m"])
        summary = {
            "weights": cfg.weights,
            "seed": cfg.seed,
            "likelihood": cfg.likelihood,
            "views": view_rows,
            "fused": fused_row,
            "runtime_s": time.perf_counter() - start,
        }
        write_json_atomic(out / "views.json", [d.to_json() for d in docs])
        write_json_atomic(out / "fused.json", fused_docs)
        log.text("summary", "```\n" + format_table(summary) + "\n```")
        log.close()
    except BaseException:
        log.discard()  # an error, Ctrl-C or SIGTERM: no demo.rrd, and no demo.rrd.partial
        raise
    summary["runtime_s"] = time.perf_counter() - start
    write_json_atomic(out / "summary.json", summary)
    return summary
