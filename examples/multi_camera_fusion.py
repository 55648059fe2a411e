"""Multi-camera fusion: render a mug seen by several cameras, detect it in each view, fuse with GTSAM.

    python examples/multi_camera_fusion.py                       # headless, prints the errors
    python examples/multi_camera_fusion.py --save fusion.rrd     # and records everything for Rerun
    python examples/multi_camera_fusion.py --spawn               # opens a viewer where one is installed

The same pipeline as ``kosnet demo`` (:mod:`kosnet.demo`); this script shows how to drive it from Python.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

from fusion.rerun_viz import add_rerun_args
from kosnet.demo import DemoConfig, format_table, run_demo
from kosnet.errors import KosnetError


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--views", type=int, default=4, help="number of cameras (the last one hides the handle)"
    )
    parser.add_argument("--weights", default="kosnet-small")
    parser.add_argument("--likelihood", choices=("histogram", "gaussian"), default="histogram")
    parser.add_argument("--out", default=None, help="folder for summary.json (default: a temporary folder)")
    add_rerun_args(parser)
    args = parser.parse_args(argv)

    azimuths = tuple(10.0 + 360.0 * i / args.views for i in range(args.views - 1)) + (270.0,)
    cfg = DemoConfig(
        seed=args.seed, weights=args.weights, likelihood=args.likelihood, view_azimuths_deg=azimuths
    )
    with tempfile.TemporaryDirectory(prefix="kosnet_fusion_") as tmp:
        out = Path(args.out) if args.out else Path(tmp)
        try:
            summary = run_demo(cfg, out, rrd=args.save is not None, spawn=args.spawn)
        except KosnetError as err:
            print(f"multi_camera_fusion: error: {err}", file=sys.stderr)
            return 2
        if args.save is not None:
            (out / "demo.rrd").replace(args.save)
    print(format_table(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
