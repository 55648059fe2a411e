"""Look at a BOP dataset in Rerun: cameras, images, ground-truth meshes and circles, KOS labels, and
(optionally) the network's belief maps and detections.

    kosnet render --out /tmp/ds --objects mug --scenes 1 --images-per-scene 3
    python examples/rerun_visualization.py /tmp/ds --save ds.rrd
    python examples/rerun_visualization.py /tmp/ds --weights kosnet-small --save ds.rrd

With no DATA argument it renders a tiny dataset into a temporary folder first.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
from pathlib import Path

from fusion.rerun_viz import RerunLogger, add_rerun_args, default_blueprint, open_recording
from kosnet.errors import KosnetError


def log_dataset(
    data: str | Path, log: RerunLogger, *, weights: str | None = None, max_images: int = 12
) -> int:
    """Log up to ``max_images`` images of a BOP dataset (and predictions when ``weights`` is given)."""
    from kosnet.data.bop import BopDataset
    from kosnet.geometry import kos_from_pose

    ds = BopDataset(data)
    predictor = None
    if weights is not None:
        from kosnet.decode.predictor import Predictor

        predictor = Predictor(weights)
    count = 0
    for i, rec in enumerate(ds):
        if i >= max_images:
            break
        log.set_frame(i)
        cam = f"cam_s{rec.scene_id}"
        log.clear(f"world/{cam}/image/detection")
        rgb = rec.load_rgb()
        log.camera(cam, rec.camera, rec.world_from_camera, rgb)
        for inst in rec.instances:
            obj = ds.models[inst.obj_id]
            kos = inst.kos if inst.kos is not None else kos_from_pose(inst.cam_from_obj, rec.camera, obj)
            label = f"{inst.name}_{inst.gt_index}"
            log.detection_overlay(
                cam, label, kos.center_px, kos.radius_px, kos.north_px, color=(60, 120, 255), tag="truth"
            )
            log.object_mesh(
                f"{label}/truth", obj, rec.world_from_camera @ inst.cam_from_obj, color=(60, 200, 90)
            )
            if inst.angle_stds is not None:
                log.scalar(f"labels/{label}/azimuth_std_deg", math.degrees(float(inst.angle_stds["azimuth"])))
        if predictor is not None:
            from kosnet.decode.overlay import belief_layers, map_to_image

            pred = predictor.predict(rgb, rec.camera, world_from_camera=rec.world_from_camera)
            if "keypoints" in pred.maps:
                size = (rec.camera.width, rec.camera.height)
                log.beliefs(
                    cam, {k: map_to_image(m, pred, size) for k, m in belief_layers(pred.maps).items()}, size
                )
            for j, d in enumerate(pred.view.detections):
                log.detection_overlay(cam, f"{d.object}_{j}", d.center_px, d.radius_px, d.north_px)
                log.histogram(f"detections/{d.object}_{j}/azimuth", d.azimuth_hist)
        count += 1
    return count


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "data", nargs="?", default=None, help="BOP dataset folder (default: render a tiny one)"
    )
    parser.add_argument("--weights", default=None, help="also run this network (shipped name or path)")
    parser.add_argument("--max-images", type=int, default=8)
    parser.add_argument(
        "--seed", type=int, default=0, help="seed of the tiny dataset rendered when DATA is omitted"
    )
    add_rerun_args(parser)
    args = parser.parse_args(argv)

    with tempfile.TemporaryDirectory(prefix="kosnet_ds_") as tmp:
        data = args.data
        if data is None:
            from kosnet.data.generator import RenderConfig, render_dataset

            data = Path(tmp)
            render_dataset(
                RenderConfig(
                    out=data,
                    objects=("mug",),
                    scenes=1,
                    images_per_scene=3,
                    resolution=(128, 128),
                    seed=args.seed,
                    uncertainty="spike",
                ),
                in_process=True,
            )
        rec = open_recording(
            "kosnet_dataset", save=args.save, spawn=args.spawn, blueprint=default_blueprint([])
        )
        log = RerunLogger(rec, save=args.save)
        log.world_axes()
        try:
            n = log_dataset(data, log, weights=args.weights, max_images=args.max_images)
        except KosnetError as err:
            print(f"rerun_visualization: error: {err}", file=sys.stderr)
            return 2
        finally:
            log.close()
    print(
        f"logged {n} images of {data}"
        + (f" to {args.save}" if args.save else " (nothing saved: use --save FILE.rrd)")
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
