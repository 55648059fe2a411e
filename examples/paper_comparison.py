"""The paper's comparison (Fig. 4) on a held-out synthetic test set: KOSNet against the DOPE baseline.

    kosnet render --out runs/data_test --split test --objects mug,plate --scenes 75 \
        --images-per-scene 4 --resolution 128x128 --seed 777
    python examples/paper_comparison.py runs/data_test --out docs/images

Writes ``comparison_add.png`` / ``comparison_adi.png`` (accuracy against the ADD / ADI threshold, one
curve per object and network, AUC in the legend) and ``comparison.json`` (the numbers of both networks,
the same as ``kosnet eval --json`` gives for each).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "data",
        nargs="?",
        default=None,
        help="BOP test dataset rendered with seeds never used in training (default: render a tiny one)",
    )
    parser.add_argument(
        "--weights", default="kosnet-small,dope-small", help="comma-separated weights to compare"
    )
    parser.add_argument("--out", default="comparison", help="folder for the PNGs and comparison.json")
    parser.add_argument("--max-images", type=int, default=None)
    parser.add_argument(
        "--no-north-arm", action="store_true", help="decode without the north arm's elevation evidence"
    )
    parser.add_argument(
        "--crossings",
        choices=("auto", "on", "off"),
        default="auto",
        help="KP7's box-crossing azimuth evidence (auto: each network's sidecar setting)",
    )
    parser.add_argument(
        "--zoom",
        default="auto",
        metavar="auto|off|Z1,Z2[,mirror]",
        help="second looks through magnified (and with 'mirror' mirrored) crops "
        "(auto: each network's sidecar setting)",
    )
    parser.add_argument(
        "--seed", type=int, default=777, help="seed of the tiny test set rendered when DATA is omitted"
    )
    args = parser.parse_args(argv)
    from kosnet.errors import KosnetError

    try:
        return _run(args, parser)
    except KosnetError as err:
        print(f"paper_comparison: error: {err}", file=sys.stderr)
        return 2


def _run(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from tqdm import tqdm

    from kosnet.data.bop import BopDataset
    from kosnet.decode.evaluation import evaluate
    from kosnet.decode.predictor import Predictor
    from kosnet.decode.zoom import parse_zoom
    from kosnet.metrics.plots import plot_accuracy_curves

    data = args.data
    if data is None:
        from kosnet.data.generator import render_scratch_dataset

        data = render_scratch_dataset(("mug", "plate"), scenes=2, seed=args.seed, prefix="kosnet_test_")
    dataset = BopDataset(data)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results, curves = {}, {"add": {}, "adi": {}}
    from dataclasses import replace

    for weights in args.weights.split(","):
        # the decoder settings of its sidecar, then these flags
        predictor = Predictor(weights, zoom=parse_zoom(args.zoom))
        sidecar_crossings = predictor.decode_config.use_crossings
        crossings = args.crossings == "on" or (args.crossings == "auto" and sidecar_crossings)
        predictor.decode_config = replace(
            predictor.decode_config, use_north_arm=not args.no_north_arm, use_crossings=crossings
        )
        res = evaluate(
            predictor,
            dataset,
            max_images=args.max_images,
            progress=lambda it, w=weights: tqdm(it, desc=Path(w).stem, unit="img", disable=None),
        )
        results[weights] = res.to_json()
        for name, r in res.objects.items():
            curves["add"][f"{name} ({weights})"] = r.add_m
            curves["adi"][f"{name} ({weights})"] = r.adi_m
    for metric, errors in curves.items():
        plot_accuracy_curves(errors, out / f"comparison_{metric}.png", metric=metric.upper())
    (out / "comparison.json").write_text(json.dumps(results, indent=2) + "\n")
    for weights, doc in results.items():
        for name, s in doc["objects"].items():
            print(
                f"{weights:<14} {name:<8} AUC ADD {s['auc_add']:.3f}  AUC ADI {s['auc_adi']:.3f}  "
                f"recall {s['recall']:.3f}  n {s['n']}"
            )
        cal = doc["calibration"]
        if cal["n"]:
            print(f"{weights:<14} azimuth coverage_90 {cal['coverage_90']:.3f}  nll {cal['nll']:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
