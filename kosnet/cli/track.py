"""``kosnet track SEQUENCE.jsonl [--likelihood ...] [--motion ...]``: fixed-lag tracking with GTSAM.

Reads JSON Lines, one ``{"t": seconds, "views": [kos-detections/1 documents]}`` per line, and writes
JSON Lines: one kos-fused/1 document (with ``t``) per tracked instance per frame, gaps included. A
malformed line stops the run with a one-line error naming the file and the line. Torch-free.

Example:
    kosnet track seq.jsonl --motion constant_velocity --lag 1.0 --json > tracks.jsonl
"""

from __future__ import annotations

import argparse
import sys

from kosnet.errors import KosnetError

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "sequence", metavar="SEQUENCE.jsonl", help='JSON Lines: {"t": seconds, "views": [documents]} per line'
    )
    p.add_argument(
        "--likelihood", choices=("histogram", "gaussian"), default="histogram", help="per-frame evidence"
    )
    p.add_argument(
        "--motion", choices=("random_walk", "constant_velocity"), default="random_walk", help="motion model"
    )
    p.add_argument("--lag", type=float, default=1.0, metavar="SECONDS", help="fixed-lag smoothing window")
    p.add_argument("--json", action="store_true", help="print JSON Lines (the default)")


def run(args: argparse.Namespace) -> int:
    """Track through the sequence, printing one line per instance per frame; returns 0."""
    from fusion import Tracker
    from kosnet.schema import iter_sequence
    from kosnet.schema.jsonio import dumps

    tracker = Tracker(motion=args.motion, lag_s=args.lag, likelihood=args.likelihood)
    out = sys.stdout
    for frame in iter_sequence(args.sequence):
        try:
            estimates = tracker.update(frame.t, frame.views)
        except KosnetError as err:  # valid JSON the tracker refuses (an unknown object): say where
            raise type(err)(f"{args.sequence}: frame t={frame.t!r}: {err}", field=err.field) from None
        for est in estimates.values():
            out.write(dumps(est.to_json()) + "\n")
        out.flush()
    return 0
