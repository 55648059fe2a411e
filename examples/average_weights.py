"""Average trained networks' weights into one (SWA, model soups), BatchNorm statistics recomputed.

    python examples/average_weights.py OUT.safetensors runs/kp7_p9/model_step*.safetensors \\
        --bn-data runs/data_train2 --blur-sigma 0.1,0.64 --zoom-p 0.6 --zoom-range 1,2.6 \\
        --decode-from kosnet-kp7-small

The inputs must share an ancestor: snapshots of one run (``kosnet train --snapshot-every N``) or runs
fine-tuned from one network (:mod:`kosnet.train.averaging`). With ``--bn-data`` every BatchNorm
layer's running statistics are estimated again from ``--bn-images`` training images under the
augmentation given (pass the flags the inputs were trained with). ``--decode-from`` copies the
``decode``, ``zoom`` and ``edge_refine`` entries of a sidecar (a shipped name or a file; default:
the first input's) into the new one; fit them again with ``examples/fit_decode.py`` when the average
is to ship. The sidecar records the inputs (path, sha256, factor) and the BatchNorm update.
"""

from __future__ import annotations

import argparse
import math
import shlex
import sys
from pathlib import Path
from typing import Any


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", help="the averaged network's .safetensors file (its .json beside it)")
    parser.add_argument("inputs", nargs="+", help=".safetensors files of one architecture")
    parser.add_argument("--factors", help="comma-separated weights, one per input (default: equal)")
    parser.add_argument("--bn-data", metavar="DIR", help="BOP training data for the BatchNorm statistics")
    parser.add_argument("--split", default=None, help="split folder of --bn-data when it holds several")
    parser.add_argument("--bn-images", type=int, default=1024, help="images for the BatchNorm statistics")
    parser.add_argument(
        "--uncertainty", choices=("fd", "spike"), default="fd", help="labels of --bn-data (as in train)"
    )
    parser.add_argument("--blur-sigma", default=None, metavar="LO,HI", help="as kosnet train's")
    parser.add_argument("--zoom-p", type=float, default=0.0, help="as kosnet train's")
    parser.add_argument("--zoom-range", default=None, metavar="LO,HI", help="as kosnet train's")
    parser.add_argument("--flip-p", type=float, default=0.0, help="as kosnet train's")
    parser.add_argument("--seed", type=int, default=0, help="seed of the images drawn and their augmentation")
    parser.add_argument("--decode-from", default=None, help="name or file to copy decode settings from")
    args = parser.parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)
    from kosnet.errors import KosnetError

    try:
        return _run(args)
    except KosnetError as err:
        print(f"average_weights: error: {err}", file=sys.stderr)
        return 2


def _pair(text: str, flag: str, like: str) -> tuple[float, float]:
    from kosnet.errors import KosnetError, field_error

    try:
        lo, hi = (float(v) for v in text.split(","))
    except ValueError:
        raise field_error(KosnetError, flag, f"two numbers LO,HI like {like}", text) from None
    return lo, hi


def _factors(text: str | None) -> list[float] | None:
    from kosnet.errors import KosnetError, field_error

    if text is None:
        return None
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise field_error(KosnetError, "--factors", "comma-separated numbers like 1,1,2", text) from None
    if not all(math.isfinite(v) for v in values):
        raise field_error(KosnetError, "--factors", "finite numbers", text)
    return values


def _augment(args: argparse.Namespace) -> Any:
    from kosnet.data.augment import AugmentConfig

    settings: dict[str, Any] = {"zoom_p": args.zoom_p, "flip_p": args.flip_p}
    if args.blur_sigma is not None:
        settings["blur_sigma_range"] = _pair(args.blur_sigma, "--blur-sigma", "0.1,0.64")
    if args.zoom_range is not None:
        settings["zoom_range"] = _pair(args.zoom_range, "--zoom-range", "1,2")
    return AugmentConfig(**settings)


def _run(args: argparse.Namespace) -> int:
    from dataclasses import asdict

    from kosnet.errors import KosnetError, field_error
    from kosnet.model.shipped import resolve_weights
    from kosnet.model.weights import read_weights_meta, save_weights
    from kosnet.train.averaging import average_weights, recompute_batchnorm

    out = Path(args.out)
    if out.suffix != ".safetensors":
        raise field_error(KosnetError, "out", "a path ending in .safetensors", args.out)
    inputs = [resolve_weights(p, field="inputs") for p in args.inputs]
    factors = _factors(args.factors)
    model, metas = average_weights(inputs, factors)
    extra: dict[str, Any] = {
        "averaged_from": [
            {"path": str(p), "sha256": m["sha256"], "factor": f, "train_command": m.get("train_command")}
            for p, m, f in zip(inputs, metas, factors or [1.0] * len(inputs), strict=True)
        ]
    }
    if args.bn_data is not None:
        from kosnet.data.dataset import BopKosDataset

        augment = _augment(args)
        meta = metas[0]
        dataset = BopKosDataset(
            args.bn_data,
            args.split,
            arch=meta["arch"],
            objects=tuple(meta["objects"]),
            input_size=tuple(meta["input_size"]),
            stride=8,
            uncertainty=args.uncertainty,
            augment=augment,
            seed=args.seed,
        )
        seen = recompute_batchnorm(model, dataset, images=args.bn_images, seed=args.seed)
        extra["bn_update"] = {
            "data": args.bn_data, "images": seen, "seed": args.seed, "augment": asdict(augment)
        }
    decode_source = inputs[0]
    if args.decode_from:
        decode_source = resolve_weights(args.decode_from, field="--decode-from")
    decode_meta = read_weights_meta(decode_source)
    for key in ("decode", "zoom", "edge_refine"):
        if key in decode_meta:
            extra[key] = decode_meta[key]
    extra["decode_from"] = str(decode_source)
    command = shlex.join(["python", "examples/average_weights.py", *args.argv])
    save_weights(
        model,
        out,
        input_size=metas[0]["input_size"],
        train_command=command,
        data_seeds=metas[0].get("data_seeds"),
        metrics={},
        extra=extra,
    )
    bn = f" (BatchNorm from {extra['bn_update']['images']} images)" if "bn_update" in extra else ""
    print(f"averaged {len(inputs)} networks into {out}{bn}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
