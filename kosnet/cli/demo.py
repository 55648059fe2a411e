"""``kosnet demo [--out DIR]``: the main job, end to end on a built-in mug (see :mod:`kosnet.demo`)."""

from __future__ import annotations

import argparse

from kosnet.cli._common import print_json

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--out", default="demo_out", help="folder for summary.json, views.json, fused.json and demo.rrd"
    )
    p.add_argument("--seed", type=int, default=0, help="scene randomisation seed")
    p.add_argument(
        "--weights",
        default="kosnet-kp7-small",
        help="shipped name or .safetensors path (default kosnet-kp7-small, the best shipped network)",
    )
    p.add_argument("--views", type=int, default=4, help="number of cameras (2 to 8)")
    p.add_argument("--likelihood", choices=("histogram", "gaussian"), default="histogram")
    p.add_argument("--no-rrd", action="store_true", help="do not write demo.rrd")
    p.add_argument("--spawn", action="store_true", help="open a Rerun viewer")
    p.add_argument("--json", action="store_true", help="print summary.json instead of the table")


def run(args: argparse.Namespace) -> int:
    from kosnet.demo import DemoConfig, format_table, run_demo
    from kosnet.errors import KosnetError

    if not 2 <= args.views <= 8:
        raise KosnetError(f"--views: expected 2 to 8 cameras, found {args.views}", field="views")
    base = DemoConfig().view_azimuths_deg
    azimuths = (
        base
        if args.views == len(base)
        else tuple(10.0 + 360.0 * i / args.views for i in range(args.views - 1)) + (270.0,)
    )
    cfg = DemoConfig(
        seed=args.seed, weights=args.weights, likelihood=args.likelihood, view_azimuths_deg=azimuths
    )
    summary = run_demo(cfg, args.out, rrd=not args.no_rrd, spawn=args.spawn)
    if args.json:
        print_json(summary)
    else:
        print(format_table(summary))
        print(
            f"runtime {summary['runtime_s']:.1f} s; wrote {args.out}/summary.json"
            + ("" if args.no_rrd else f" and {args.out}/demo.rrd")
        )
    return 0
