"""Decode time per image: belief maps -> detections with poses and Gaussian covariances (numpy).

Maps are the real training targets of a 128x128 image with 1 to 3 mugs (an oracle network), so the
decoder does the work it does on a trained network's output.

The ``predict`` rows time the whole ``Predictor.predict`` of the shipped KP7 network on a rendered
128x128 image of three mugs, with one look (the baseline) and with the second looks of
:mod:`kosnet.decode.zoom` (the shipped ones, with their mirror images and the edge refinement of
:mod:`kosnet.decode.refine` when the sidecar sets them, and the same without each), in turn, so that
drifting load hits all alike.
"""

from __future__ import annotations

import math
import statistics
import time
from dataclasses import replace


def run(quick: bool = False) -> list[dict]:
    import numpy as np

    from kosnet.data.targets import InstanceTarget, kosnet_targets
    from kosnet.decode import decode_kosnet
    from kosnet.geometry import CameraIntrinsics
    from kosnet.geometry.kos import viewpoint_vector
    from kosnet.objects import load_object

    cam = CameraIntrinsics(154.0, 154.0, 63.5, 63.5, 128, 128)
    mug = load_object("mug")
    rows = []
    for n in (1, 3):
        rng = np.random.default_rng(n)
        insts = []
        for i in range(n):
            v = viewpoint_vector(rng.uniform(0, 2 * math.pi), rng.uniform(0, 1))
            z = -v
            x = np.cross(z, [0, 0, 1.0])
            x /= np.linalg.norm(x)
            y = np.cross(z, x)
            T = np.eye(4)
            T[:3, :3] = np.stack([x, y, z], 1).T
            T[:3, 3] = [(-0.12 + 0.12 * i) if n > 1 else 0.0, 0.0, 0.6]
            insts.append(
                InstanceTarget.from_pose(
                    T, cam, mug, stds={"elevation": 0.07, "azimuth": 0.07, "inplane_x": 0.07}
                )
            )
        maps = kosnet_targets(insts, (16, 16))
        reps = 20 if quick else 100
        times = []
        for _ in range(reps):
            t = time.perf_counter()
            dets = decode_kosnet(maps, [mug], cam)
            times.append(time.perf_counter() - t)
        rows.append(
            {
                "name": "decode_kosnet",
                "instances": n,
                "detections": len(dets),
                "median_ms": 1000 * statistics.median(times),
                "p90_ms": 1000 * sorted(times)[int(0.9 * len(times))],
            }
        )
    rows.extend(_predict_rows(quick))
    return rows


def _predict_rows(quick: bool) -> list[dict]:
    import numpy as np

    from kosnet.decode.predictor import Predictor
    from kosnet.decode.refine import EdgeRefineConfig
    from kosnet.decode.zoom import ZoomConfig
    from kosnet.geometry import CameraIntrinsics
    from kosnet.geometry.kos import viewpoint_vector
    from kosnet.objects import load_object
    from kosnet.render import Renderer, Scene, SceneObject

    cam = CameraIntrinsics(154.0, 154.0, 63.5, 63.5, 128, 128)
    mug = load_object("mug")
    objects = []
    for i, az in enumerate((0.5, 2.0, 4.0)):
        z = -viewpoint_vector(az, 0.5)
        x = np.cross(z, [0, 0, 1.0])
        x /= np.linalg.norm(x)
        T = np.eye(4)
        T[:3, :3] = np.stack([x, np.cross(z, x), z], 1).T
        T[:3, 3] = [-0.15 + 0.15 * i, 0.02 * i, 0.65]
        objects.append(SceneObject(mug, T, color=mug.color))
    image = Renderer(cam).render(Scene(objects=objects, background=(0.4, 0.42, 0.45))).rgb
    predictors = {
        "one look": Predictor("kosnet-kp7-small", zoom=ZoomConfig(), edge_refine=EdgeRefineConfig()),
        "zoom 1.4,1.8": Predictor(
            "kosnet-kp7-small", zoom=ZoomConfig(zooms=(1.4, 1.8)), edge_refine=EdgeRefineConfig()
        ),
    }
    shipped = Predictor("kosnet-kp7-small")  # the sidecar's looks
    cfg = shipped.zoom_config
    if cfg.enabled and (cfg.zooms, cfg.mirror) != ((1.4, 1.8), False):
        label = ",".join([*(f"{z:g}" for z in cfg.zooms), *(["mirror"] if cfg.mirror else [])])
        predictors[f"zoom {label} (shipped)"] = shipped
        if shipped.edge_refine.enabled:  # the same without the edge refinement, for its cost
            predictors[f"zoom {label}, no edge refinement"] = Predictor(
                "kosnet-kp7-small", edge_refine=EdgeRefineConfig()
            )
        if shipped.decode_config.use_crossings:  # the same without KP7's crossings, for their cost
            predictors[f"zoom {label}, no crossings"] = Predictor(
                "kosnet-kp7-small", decode=replace(shipped.decode_config, use_crossings=False)
            )
        if cfg.mirror:  # the same looks without their mirror images, for the mirror's cost
            predictors[f"zoom {label.removesuffix(',mirror')}, no edge refinement"] = Predictor(
                "kosnet-kp7-small", zoom=replace(cfg, mirror=False), edge_refine=EdgeRefineConfig()
            )
    times: dict[str, list[float]] = {k: [] for k in predictors}
    found: dict[str, int] = {}
    for _ in range(5 if quick else 30):
        for key, predictor in predictors.items():
            t = time.perf_counter()
            found[key] = len(predictor.predict(image, cam).view.detections)
            times[key].append(time.perf_counter() - t)
    base = statistics.median(times["one look"])
    return [
        {
            "name": "predict",
            "looks": key,
            "detections": found[key],
            "median_ms": 1000 * statistics.median(t),
            "ratio_to_one_look": statistics.median(t) / base,
        }
        for key, t in times.items()
    ]


if __name__ == "__main__":
    for r in run():
        print(r)
