"""``kosnet fuse VIEWS.json [--likelihood histogram|gaussian]``: multi-view fusion with GTSAM.

Reads a JSON list of kos-detections/1 documents (one per calibrated view of a static scene) and prints
a JSON list of kos-fused/1 documents, one per object instance (``mug``, ``mug#2``, ...). Torch-free.

Example:
    kosnet fuse views.json --likelihood histogram --json > fused.json
"""

from __future__ import annotations

import argparse

from kosnet.cli._common import print_json
from kosnet.errors import KosnetError

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "views", metavar="VIEWS.json", help="a JSON list of kos-detections/1 documents (or one document)"
    )
    p.add_argument(
        "--likelihood",
        choices=("histogram", "gaussian"),
        default="histogram",
        help="the KOS histogram likelihood factor (default) or each detection's Gaussian pose prior",
    )
    p.add_argument(
        "--temperature", type=float, default=1.0, help="calibration: divide every NLL term by this"
    )
    p.add_argument(
        "--outlier-prob", type=float, default=0.05, help="prior probability that a detection is an outlier"
    )
    p.add_argument("--json", action="store_true", help="print the kos-fused/1 list as JSON (the default)")


def run(args: argparse.Namespace) -> int:
    """Fuse the views and print the estimates; returns 0 (input errors raise KosnetError)."""
    from fusion import Calibration, FusionConfig, fuse
    from kosnet.schema.files import read_views_file

    views = read_views_file(args.views)
    config = FusionConfig(
        calibration=Calibration(temperature=args.temperature), outlier_prob=args.outlier_prob
    )
    try:
        estimates = fuse(views, likelihood=args.likelihood, config=config)
    except KosnetError as err:  # valid documents that fusion refuses (an unknown object): say which file
        raise type(err)(f"{args.views}: {err}", field=err.field) from None
    print_json([est.to_json() for est in estimates.values()])
    return 0
