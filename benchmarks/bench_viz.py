"""Rerun logging cost per frame: one 128x128 camera image with three belief overlays, a detection
overlay, three histograms, the object mesh, covariance ellipsoids and two scalars, into an .rrd file."""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path


def run(quick: bool = False) -> list[dict]:
    import numpy as np

    from fusion.rerun_viz import RerunLogger, open_recording
    from kosnet.geometry import CameraIntrinsics
    from kosnet.objects import load_object

    cam = CameraIntrinsics(154.0, 154.0, 63.5, 63.5, 128, 128)
    mug = load_object("mug")
    rng = np.random.default_rng(0)
    image = rng.integers(0, 255, (128, 128, 3), dtype=np.uint8)
    maps = {k: rng.random((16, 16)) for k in ("center", "north", "circle")}
    frames = 20 if quick else 100
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.rrd"
        log = RerunLogger(open_recording("bench", save=path), save=path)
        times = []
        for i in range(frames):
            t = time.perf_counter()
            log.set_frame(i, i / 30.0)
            log.camera("cam0", cam, np.eye(4), image)
            log.beliefs("cam0", maps, (128, 128))
            log.detection_overlay("cam0", "mug", np.array([64.0, 64.0]), 20.0, np.array([64.0, 50.0]))
            for h in ("elevation", "azimuth", "inplane_x"):
                log.histogram(f"mug/{h}", rng.random(72))
            log.object_mesh("mug/estimate", mug, np.eye(4))
            log.covariance("mug", np.eye(4), np.eye(6) * 1e-3)
            log.scalar("rotation_deg", 1.0)
            log.scalar("translation_cm", 1.0)
            times.append(time.perf_counter() - t)
        t = time.perf_counter()
        log.close()
        close_s = time.perf_counter() - t
        size = path.stat().st_size
    return [
        {
            "name": "rerun_frame",
            "frames": frames,
            "median_ms": 1000 * statistics.median(times),
            "close_s": close_s,
            "rrd_bytes_per_frame": size / frames,
        }
    ]


if __name__ == "__main__":
    for r in run():
        print(r)
