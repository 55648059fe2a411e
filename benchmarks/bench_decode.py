"""Decode time per image: belief maps -> detections with poses and Gaussian covariances (numpy).

Maps are the real training targets of a 128x128 image with 1 to 3 mugs (an oracle network), so the
decoder does the work it does on a trained network's output.
"""

from __future__ import annotations

import math
import statistics
import time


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
    return rows


if __name__ == "__main__":
    for r in run():
        print(r)
