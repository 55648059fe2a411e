"""``kosnet eval DATA``: ADD/ADI AUC per object, recall, and azimuth calibration on a BOP dataset."""

from __future__ import annotations

import argparse

from kosnet.cli._common import (
    add_refine_argument,
    add_zoom_argument,
    print_json,
    progress,
    refine_from_args,
    zoom_from_args,
)

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("data", help="BOP dataset folder (or one split folder)")
    p.add_argument(
        "--split", default=None, help="split folder (test, train_pbr, ...) when DATA holds several"
    )
    p.add_argument("--weights", default="kosnet-small", help="shipped name or .safetensors path")
    p.add_argument("--precision", choices=("bf16", "fp32"), default="fp32")
    add_zoom_argument(p)
    add_refine_argument(p)
    p.add_argument("--max-images", type=int, default=None, help="evaluate at most this many images")
    p.add_argument(
        "--min-visib", type=float, default=0.1, help="skip instances less visible than this (BOP: 0.1)"
    )
    p.add_argument("--plots", metavar="DIR", help="write precision-vs-threshold and histogram PNGs here")
    p.add_argument("--json", action="store_true", help="print JSON only")


def run(args: argparse.Namespace) -> int:
    from kosnet.data.bop import BopDataset
    from kosnet.decode.evaluation import evaluate, write_plots
    from kosnet.decode.predictor import Predictor
    from kosnet.errors import KosnetError

    if args.max_images is not None and args.max_images < 1:
        raise KosnetError(
            f"--max-images: expected a positive integer, found {args.max_images}", field="max_images"
        )
    if not 0.0 <= args.min_visib <= 1.0:
        raise KosnetError(
            f"--min-visib: expected a fraction in [0, 1], found {args.min_visib}", field="min_visib"
        )
    dataset = BopDataset(args.data, args.split)
    predictor = Predictor(
        args.weights, precision=args.precision, zoom=zoom_from_args(args), edge_refine=refine_from_args(args)
    )
    saved = []

    def on_image(rec, pred):  # noqa: ANN001, ANN202 - a few histogram pictures for the report
        if args.plots and len(saved) < 4 and pred.view.detections:
            from pathlib import Path

            from kosnet.decode.overlay import write_overlay

            path = Path(args.plots) / f"peaks_{rec.scene_id:06d}_{rec.im_id:06d}.png"
            truth = {}
            if rec.instances and rec.instances[0].kos is not None:
                k = rec.instances[0].kos
                truth = {"elevation": k.elevation, "azimuth": k.azimuth, "inplane_x": k.inplane_x}
            write_overlay(path, rec.load_rgb(), pred, predictor, truth)
            saved.append(path)

    n = len(dataset) if args.max_images is None else min(args.max_images, len(dataset))
    result = evaluate(
        predictor,
        dataset,
        min_visib_fract=args.min_visib,
        max_images=args.max_images,
        progress=lambda it: progress(it, desc="eval", total=n, unit="img"),
        on_image=on_image,
    )
    doc = result.to_json()
    if args.plots:
        doc["plots"] = [str(p) for p in write_plots(result, args.plots) + saved]
    if args.json:
        print_json(doc)
        return 0
    print(f"{'object':<10} {'metric':<6} {'AUC ADD':>8} {'AUC ADI':>8} {'recall':>7} {'n':>5}")
    for name, s in doc["objects"].items():
        print(
            f"{name:<10} {s['metric']:<6} {s['auc_add']:>8.3f} {s['auc_adi']:>8.3f} "
            f"{s['recall']:>7.3f} {s['n']:>5}"
        )
    cal = doc["calibration"]
    if cal["n"]:
        print(
            f"azimuth calibration: coverage_90 = {cal['coverage_90']:.3f}, "
            f"nll = {cal['nll']:.3f} (n = {cal['n']})"
        )
    from kosnet.decode.evaluation import BUDGET_KEYS

    print("median errors of matched instances:")
    print(f"{'object':<10} " + " ".join(f"{k:>14}" for k in BUDGET_KEYS))
    for name, s in doc["objects"].items():
        budget = s.get("error_budget") or {}
        cells = [("-" if budget.get(k) is None else f"{budget[k]:.2f}") for k in BUDGET_KEYS]
        print(f"{name:<10} " + " ".join(f"{c:>14}" for c in cells))
    return 0
