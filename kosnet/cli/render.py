"""``kosnet render``: a domain-randomised synthetic BOP dataset with KOS labels (docs/data.md).

Example::

    kosnet render --out data/synth --objects mug,plate --scenes 1000 --images-per-scene 8
    kosnet render --out data/synth --objects mug --scenes 100 --images-per-scene 4 --resolution 400x400 \\
        --workers 2 --uncertainty spike --backgrounds ~/images --json
    # one SLURM array task of 16:
    kosnet render --out /shared/synth --objects mug --scenes 10000 --images-per-scene 6 \\
        --shard-index $SLURM_ARRAY_TASK_ID --num-shards 16

Re-running the same command resumes: finished scenes are skipped, unfinished ones are redone, and the
result has the same bytes as an uninterrupted run.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from kosnet.errors import KosnetError, field_error

__all__ = ["add_arguments", "run", "parse_resolution"]


def parse_resolution(text: str) -> tuple[int, int]:
    """``"640x480"`` -> (640, 480)."""
    try:
        w, h = (int(v) for v in str(text).lower().split("x"))
    except ValueError:
        raise field_error(KosnetError, "--resolution", "WxH, e.g. 128x128", text) from None
    if not (8 <= w <= 8192 and 8 <= h <= 8192):
        raise field_error(KosnetError, "--resolution", "WxH with each side in [8, 8192]", text)
    return w, h


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``kosnet render``."""
    parser.add_argument(
        "--out", required=True, metavar="DIR", help="dataset folder (created; resumed if it exists)"
    )
    parser.add_argument(
        "--objects", required=True, metavar="NAMES", help="comma-separated built-ins or mesh files"
    )
    parser.add_argument(
        "--scenes", required=True, type=int, metavar="N", help="number of scenes (arrangements)"
    )
    parser.add_argument("--images-per-scene", required=True, type=int, metavar="M", help="cameras per scene")
    parser.add_argument("--resolution", default="128x128", metavar="WxH", help="image size (default 128x128)")
    parser.add_argument("--split", default="train", help="split folder name (default train)")
    parser.add_argument("--seed", type=int, default=0, help="dataset seed (default 0)")
    parser.add_argument("--workers", type=int, default=1, help="render processes (default 1)")
    parser.add_argument(
        "--shard-index", type=int, default=0, metavar="I", help="this shard (scene_id %% n == i)"
    )
    parser.add_argument("--num-shards", type=int, default=1, metavar="N", help="number of shards (default 1)")
    parser.add_argument(
        "--uncertainty",
        choices=("fd", "spike"),
        default="fd",
        help="angle spreads: finite differences (default) or the constant 3 deg spike",
    )
    parser.add_argument(
        "--backgrounds",
        default=None,
        metavar="DIR",
        help="folder of background images (default: procedural backgrounds)",
    )
    parser.add_argument("--json", action="store_true", help="print a JSON summary")


def run(args: argparse.Namespace) -> int:
    """Render, then print a one-line (or JSON) summary."""
    from kosnet.data.generator import RenderConfig, parse_objects, render_dataset

    if args.scenes < 0:
        raise field_error(KosnetError, "--scenes", "an integer >= 0", args.scenes)
    if args.images_per_scene < 1:
        raise field_error(KosnetError, "--images-per-scene", "an integer >= 1", args.images_per_scene)
    if args.workers < 1:
        raise field_error(KosnetError, "--workers", "an integer >= 1", args.workers)
    if args.backgrounds is not None and not Path(args.backgrounds).expanduser().is_dir():
        raise field_error(KosnetError, "--backgrounds", "an existing folder of images", args.backgrounds)
    config = RenderConfig(
        out=Path(args.out),
        objects=parse_objects(args.objects),
        scenes=args.scenes,
        images_per_scene=args.images_per_scene,
        resolution=parse_resolution(args.resolution),
        split=args.split,
        seed=args.seed,
        uncertainty=args.uncertainty,
        backgrounds=Path(args.backgrounds) if args.backgrounds else None,
    )
    summary = render_dataset(
        config, workers=args.workers, shard_index=args.shard_index, num_shards=args.num_shards
    )
    if args.json:
        from kosnet.cli._common import print_json

        print_json(summary.to_json())
    else:
        print(
            f"{summary.out}/{summary.split}: {summary.scenes_rendered} scenes rendered "
            f"({summary.images_rendered} images, {summary.images_per_s:.1f} images/s), "
            f"{summary.scenes_skipped} already done, shard {summary.shard_index}/{summary.num_shards}"
        )
    return 0
