"""Synthetic data throughput: labelled 128x128 images per second per worker, with 1 and 2 workers.

``python -m benchmarks.bench_data [--quick] [--json]`` renders a fresh dataset of the built-in mug
(1 to 3 foreground instances per scene, and exactly 3 in a last row; up to 10 distractors, the
support plane, a procedural background, finite-difference labels for every foreground instance)
with ``render_dataset``, the code behind ``kosnet render``: in a spawn pool of 1 and then 2 workers
(each with ``LP_NUM_THREADS=1``), and once in-process (llvmpipe's default threads). Each row gives:

- ``images_per_s_per_worker``: images / seconds a worker spent rendering and writing its scenes;
- ``images_per_s``: images / wall-clock seconds of the whole call (pool start-up included);
- ``foreground_per_image``: the mean number of labelled foreground instances.

Target (issue 5): >= 5 labelled images/s per worker. On a shared 2-core machine the 2-worker figure
is bounded by the cores the other processes leave.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

TARGET_PER_WORKER = 5.0
RESOLUTION = (128, 128)


def _foreground_per_image(split_dir: Path) -> float:
    counts = []
    for gt in split_dir.glob("*/scene_gt.json"):
        counts.extend(len(v) for v in json.loads(gt.read_text()).values())
    return sum(counts) / len(counts) if counts else 0.0


def _measure(
    workers: int,
    scenes_per_worker: int,
    images_per_scene: int,
    in_process: bool,
    instances: tuple[int, int] = (1, 3),
) -> dict:
    from kosnet.data.generator import RenderConfig, render_dataset
    from kosnet.data.randomize import RandomizationRanges

    with tempfile.TemporaryDirectory(prefix="bench_data_") as tmp:
        config = RenderConfig(
            out=Path(tmp),
            objects=("mug",),
            scenes=workers * scenes_per_worker,
            images_per_scene=images_per_scene,
            resolution=RESOLUTION,
            seed=123,
            ranges=RandomizationRanges(instances_per_object=instances),
        )
        summary = render_dataset(config, workers=workers, progress=False, in_process=in_process)
        fg = _foreground_per_image(config.split_dir)
    return {
        "name": "render_dataset",
        "mode": "in-process" if in_process else "spawn pool",
        "workers": workers,
        "width": RESOLUTION[0],
        "height": RESOLUTION[1],
        "images": summary.images_rendered,
        "foreground_per_image": round(fg, 2),
        "images_per_s_per_worker": round(summary.images_per_s_per_worker, 2),
        "images_per_s": round(summary.images_per_s, 2),
        "seconds": round(summary.seconds, 2),
        "target_per_worker": TARGET_PER_WORKER,
        "meets_target": summary.images_per_s_per_worker >= TARGET_PER_WORKER,
    }


def run(quick: bool = False) -> list[dict]:
    """Time the generator with 1 and 2 pool workers, and in-process.

    Args:
        quick: 2 scenes of 4 images per worker (about 20 s in all) instead of 6.

    Returns:
        One row per configuration (see the module notes for the fields).
    """
    per_worker = 2 if quick else 6
    rows = [_measure(1, per_worker, 4, in_process=True)]
    for workers in (1, 2):
        rows.append(_measure(workers, per_worker, 4, in_process=False))
    rows.append(_measure(1, per_worker, 4, in_process=False, instances=(3, 3)))  # the worst case: 3 labels
    pool = {r["workers"]: r for r in rows[1:3]}
    scaling = pool[2]["images_per_s"] / pool[1]["images_per_s"] if pool[1]["images_per_s"] > 0 else 0.0
    for r in rows:
        r["scaling_2_vs_1_workers"] = round(scaling, 2)
    return rows


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="shorter timings")
    parser.add_argument("--json", action="store_true", help="print the rows as JSON")
    args = parser.parse_args(argv)
    rows = run(quick=args.quick)
    if args.json:
        print(json.dumps(rows, indent=2))
        return
    header = f"{'mode':<11} {'workers':>7} {'fg/img':>6} {'img/s/worker':>12} {'img/s':>6} {'s':>6}"
    print(header + "  target >= 5/worker")
    for r in rows:
        print(
            f"{r['mode']:<11} {r['workers']:>7} {r['foreground_per_image']:>6} "
            f"{r['images_per_s_per_worker']:>12} "
            f"{r['images_per_s']:>6} {r['seconds']:>6}  {'ok' if r['meets_target'] else 'MISSED'}"
        )
    print(f"scaling, 2 vs 1 pool workers (wall clock): {rows[0]['scaling_2_vs_1_workers']}x")


if __name__ == "__main__":
    main()
