"""Average trained networks' weights into one (SWA, model soups), BatchNorm statistics re-estimated.

    python examples/average_weights.py OUT.safetensors runs/kp7_p9/model_step*.safetensors \\
        --bn-data runs/data_train2 --blur-sigma 0.1,0.64 --zoom-p 0.6 --zoom-range 1,2.6 \\
        --decode-from kosnet-kp7-small

The inputs must share an ancestor: snapshots of one run (``kosnet train --snapshot-every N``) or runs
fine-tuned from one network (:mod:`kosnet.train.averaging`). With ``--bn-data`` every BatchNorm
layer's running statistics are estimated again from ``--bn-images`` training images under the
augmentation given (pass the flags the inputs were trained with, ``--no-augment`` included); without
it they are the weighted mean of the inputs' statistics, which the averaged weights do not produce.
``--decode-from`` copies the ``decode``, ``zoom`` and ``edge_refine`` entries of a sidecar (a shipped
name or a file; default: the first input's) into the new one; fit them again with
``examples/fit_decode.py`` when the average is to ship. The sidecar records the inputs (path,
sha256, factor, training command and data), the BatchNorm update and which settings were copied.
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
    parser.add_argument("--bn-images", type=int, default=None, help="images for the BatchNorm statistics")
    parser.add_argument(
        "--uncertainty", choices=("fd", "spike"), default="fd", help="labels of --bn-data (as in train)"
    )
    parser.add_argument("--no-augment", action="store_true", help="as kosnet train's")
    parser.add_argument("--blur-sigma", default=None, metavar="LO,HI", help="as kosnet train's")
    parser.add_argument("--zoom-p", type=float, default=None, help="as kosnet train's")
    parser.add_argument("--zoom-range", default=None, metavar="LO,HI", help="as kosnet train's")
    parser.add_argument("--flip-p", type=float, default=None, help="as kosnet train's")
    parser.add_argument("--seed", type=int, default=None, help="seed of the images drawn, augmented")
    parser.add_argument("--decode-from", default=None, help="name or file to copy decode settings from")
    args = parser.parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)
    from kosnet.errors import KosnetError

    try:
        return _run(args)
    except KosnetError as err:
        print(f"average_weights: error: {err}", file=sys.stderr)
        return 2
    except OSError as err:  # an output folder that cannot be made or written
        print(f"average_weights: error: out: cannot write {args.out}: {err}", file=sys.stderr)
        return 2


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
    """The dataset's ``augment``, built from the flags by ``kosnet train``'s own builder; an error
    names the flag."""
    from kosnet.errors import KosnetError
    from kosnet.train.cli import augment_from_args
    from kosnet.train.config import TrainConfigError

    try:
        return augment_from_args(args)
    except TrainConfigError as err:
        flag = "--" + (err.field or "augment").replace("_", "-")
        raise KosnetError(f"{flag}: {err}", field=flag) from None


def _check_flags(args: argparse.Namespace) -> None:
    """Every flag checked before any network is loaded."""
    from kosnet.errors import KosnetError, check_seed, field_error

    bn_only = {
        "--bn-images": args.bn_images,
        "--seed": args.seed,
        "--blur-sigma": args.blur_sigma,
        "--zoom-p": args.zoom_p,
        "--zoom-range": args.zoom_range,
        "--flip-p": args.flip_p,
        "--no-augment": args.no_augment or None,
        "--split": args.split,
    }
    if args.bn_data is None:
        given = [flag for flag, value in bn_only.items() if value is not None]
        if given:
            raise field_error(KosnetError, given[0], "to be given only with --bn-data", bn_only[given[0]])
        return
    augment_flags = ("--blur-sigma", "--zoom-p", "--zoom-range", "--flip-p")
    if args.no_augment and any(bn_only[f] is not None for f in augment_flags):
        raise field_error(KosnetError, "--no-augment", "no augmentation flags beside it", "some")
    args.bn_images = 1024 if args.bn_images is None else args.bn_images
    if args.bn_images < 1:
        raise field_error(KosnetError, "--bn-images", "an integer >= 1", args.bn_images)
    args.seed = check_seed(KosnetError, "--seed", 0 if args.seed is None else args.seed)
    args.augment = _augment(args)
    if not Path(args.bn_data).is_dir():
        raise field_error(KosnetError, "--bn-data", "a BOP dataset folder", args.bn_data)


def _run(args: argparse.Namespace) -> int:
    from dataclasses import asdict

    from kosnet.errors import KosnetError, field_error
    from kosnet.model.shipped import resolve_weights
    from kosnet.model.weights import read_weights_meta, save_weights
    from kosnet.train.averaging import average_weights, recompute_batchnorm
    from kosnet.train.cli import data_seeds

    out = Path(args.out)
    if out.suffix != ".safetensors":
        raise field_error(KosnetError, "out", "a path ending in .safetensors", args.out)
    _check_flags(args)
    factors = _factors(args.factors)
    inputs = [resolve_weights(p, field="inputs") for p in args.inputs]
    for path in inputs:
        if path.resolve() == out.resolve():
            raise field_error(KosnetError, "out", "a path other than the inputs", args.out)
    decode_meta = None
    if args.decode_from:
        decode_meta = read_weights_meta(resolve_weights(args.decode_from, field="--decode-from"))
    model, metas = average_weights(inputs, factors)
    extra: dict[str, Any] = {
        "stride": int(getattr(model, "stride", 8)),
        "averaged_from": [
            {
                "path": str(p),
                "sha256": m["sha256"],
                "factor": f,
                "train_command": m.get("train_command"),
                "data_seeds": m.get("data_seeds"),
            }
            for p, m, f in zip(inputs, metas, factors or [1.0] * len(inputs), strict=True)
        ],
    }
    bn_seeds = None
    if args.bn_data is not None:
        from kosnet.data.dataset import BopKosDataset

        meta = metas[0]
        dataset = BopKosDataset(
            args.bn_data,
            args.split,
            arch=meta["arch"],
            objects=tuple(meta["objects"]),
            input_size=tuple(meta["input_size"]),
            stride=8,
            uncertainty=args.uncertainty,
            augment=args.augment,
            seed=args.seed,
        )
        seen = recompute_batchnorm(model, dataset, images=args.bn_images, seed=args.seed)
        bn_seeds = data_seeds(args.bn_data, args.split, args.seed)
        augment = args.augment if not isinstance(args.augment, bool) else None
        extra["bn_update"] = {
            "data_seeds": bn_seeds,
            "images": seen,
            "batch_size": 32,
            "uncertainty": args.uncertainty,
            "augment": asdict(augment) if augment is not None else args.augment,
        }
    if decode_meta is None:
        decode_meta, source = metas[0], str(inputs[0])
    else:
        source = args.decode_from
    copied = [key for key in ("decode", "zoom", "edge_refine") if key in decode_meta]
    for key in copied:
        extra[key] = decode_meta[key]
    extra["decode_from"] = {"source": source, "copied": copied}
    command = shlex.join(["python", "examples/average_weights.py", *args.argv])
    save_weights(
        model,
        out,
        input_size=metas[0]["input_size"],
        train_command=command,
        data_seeds=bn_seeds,
        metrics={},
        extra=extra,
    )
    if "bn_update" in extra:
        note = f" (BatchNorm statistics from {extra['bn_update']['images']} images)"
    else:
        note = " (BatchNorm statistics averaged too: give --bn-data to estimate them again)"
    print(f"averaged {len(inputs)} networks into {out}{note}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
