"""``kosnet train``: argument parsing and the call into :func:`kosnet.train.loop.train`.

``add_arguments`` is torch-free (it is called to build ``kosnet --help``); ``run`` imports the
training stack and the dataset (``kosnet.data.dataset.BopKosDataset``) when it runs.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path
from typing import Any

from kosnet.errors import KosnetError, field_error
from kosnet.model.config import ARCHS, CONFIGS
from kosnet.train.config import HEADS, PRECISIONS, TrainConfig, TrainConfigError

__all__ = ["add_arguments", "run", "config_from_args", "data_seeds", "DEFAULT_INPUT_SIZE"]

DEFAULT_INPUT_SIZE = {"small": (128, 128), "paper": (400, 400)}
"""Training resolution (W, H) per model config when --input-size is not given."""

DEFAULT_EPOCHS = 60.0  # paper IV-A: 60 epochs on synthetic data


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``kosnet train`` options to ``parser``."""
    parser.add_argument("--data", required=True, metavar="DIR", help="BOP-format dataset with KOS labels")
    parser.add_argument(
        "--out", required=True, metavar="OUT", help="run folder (resumed when it has checkpoint.pt)"
    )
    parser.add_argument(
        "--config",
        choices=sorted(CONFIGS),
        default=None,
        help="network size (default: small, or that of --init)",
    )
    parser.add_argument(
        "--arch", choices=ARCHS, default=None, help="network (default: kosnet-kp2, or that of --init)"
    )
    parser.add_argument(
        "--objects",
        default=None,
        metavar="A,B",
        help="object names, one channel block each (default: those of --init, else the dataset's)",
    )
    length = parser.add_mutually_exclusive_group()
    length.add_argument("--steps", type=int, default=None, metavar="N", help="optimiser steps")
    length.add_argument(
        "--epochs",
        type=float,
        default=None,
        metavar="N",
        help=f"epochs (default {DEFAULT_EPOCHS:g} when --steps is not given)",
    )
    parser.add_argument(
        "--batch-size", type=int, default=32, metavar="B", help="global batch (split over processes)"
    )
    parser.add_argument("--lr", type=float, default=0.0016, help="Adam learning rate (default 0.0016)")
    parser.add_argument("--lr-decay", type=float, default=0.3, help="learning-rate factor per decay period")
    parser.add_argument(
        "--lr-decay-epochs", type=float, default=20.0, metavar="E", help="decay period in epochs"
    )
    parser.add_argument(
        "--lr-decay-steps",
        type=int,
        default=None,
        metavar="N",
        help="decay period in steps (overrides --lr-decay-epochs)",
    )
    parser.add_argument("--weight-decay", type=float, default=0.0, help="Adam L2 penalty (default 0)")
    parser.add_argument(
        "--loss-weight",
        action="append",
        default=[],
        metavar="HEAD=W",
        help=f"per-head loss factor, repeatable; heads: {', '.join(HEADS)}",
    )
    parser.add_argument(
        "--angle-ce",
        type=float,
        default=0.0,
        metavar="W",
        help="weight of the centre-weighted angle cross-entropy beside the L2 (default 0: L2 only)",
    )
    parser.add_argument("--seed", type=int, default=0, metavar="S")
    parser.add_argument(
        "--precision",
        choices=PRECISIONS,
        default="auto",
        help="autocast precision (default auto: bf16 where the device runs it natively, else fp32)",
    )
    parser.add_argument("--no-channels-last", action="store_true", help="keep NCHW memory layout")
    parser.add_argument(
        "--init", default=None, metavar="WEIGHTS", help="start from trained weights (fine-tuning)"
    )
    parser.add_argument(
        "--backbone-weights",
        default=None,
        metavar="FILE",
        help="local torchvision VGG-19-BN state dict (ImageNet init, paper config only)",
    )
    parser.add_argument(
        "--input-size",
        default=None,
        metavar="WxH",
        help="training resolution (default 128x128 for small, 400x400 for paper)",
    )
    parser.add_argument("--split", default=None, help="dataset split folder (default: the only one)")
    parser.add_argument(
        "--uncertainty",
        choices=("fd", "spike"),
        default="fd",
        help="angle-target spreads: finite-difference labels or the constant 3 deg",
    )
    parser.add_argument("--no-augment", action="store_true", help="turn off image augmentation")
    parser.add_argument(
        "--blur-sigma",
        default=None,
        metavar="LO,HI",
        help="range of the augmentation's Gaussian-blur sigma in input pixels (default 0.1,2.0: the "
        "paper's, for 400x400 inputs; 0.1,0.64 keeps its relative blur at 128x128)",
    )
    parser.add_argument(
        "--zoom-p",
        type=float,
        default=0.0,
        metavar="P",
        help="probability of the zoom augmentation: a crop magnified about a random instance "
        "(default 0: off; docs/training.md)",
    )
    parser.add_argument(
        "--zoom-range",
        default=None,
        metavar="LO,HI",
        help="the zoom augmentation's magnification range (default 1,2)",
    )
    parser.add_argument(
        "--flip-p",
        type=float,
        default=0.0,
        metavar="P",
        help="probability of the left-right flip augmentation, its poses mirrored (objects that are their "
        "own mirror image only; default 0: off; docs/training.md)",
    )
    parser.add_argument("--workers", type=int, default=0, metavar="W", help="DataLoader worker processes")
    parser.add_argument(
        "--checkpoint-every", type=int, default=500, metavar="N", help="steps between checkpoints"
    )
    parser.add_argument("--log-every", type=int, default=10, metavar="N", help="steps between log messages")
    parser.add_argument(
        "--snapshot-every",
        type=int,
        default=None,
        metavar="N",
        help="also keep the weights every N steps as OUT/model_stepNNNNNN.safetensors (learning curves)",
    )
    parser.add_argument("--device", choices=("auto", "cpu", "cuda"), default="auto")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument(
        "--rerun",
        default=None,
        metavar="OUT.rrd",
        help="record losses, training samples and predictions to a Rerun file",
    )
    parser.add_argument(
        "--rerun-every", type=int, default=50, metavar="N", help="steps between recorded samples (default 50)"
    )
    parser.add_argument("--json", action="store_true", help="print the result as JSON")


def _parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise field_error(TrainConfigError, "input_size", "WxH, e.g. 128x128", text) from None
    if w <= 0 or h <= 0 or w % 8 or h % 8:
        raise field_error(TrainConfigError, "input_size", "positive multiples of 8", text)
    return w, h


def _pair(text: str, field: str, example: str) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in text.split(","))
    except ValueError:
        raise field_error(TrainConfigError, field, f"LO,HI, e.g. {example}", text) from None
    return lo, hi


def augment_from_args(args: argparse.Namespace) -> Any:
    """The dataset's ``augment``: False (``--no-augment``), True (the paper's augmentations) or an
    :class:`~kosnet.data.augment.AugmentConfig` with the ``--blur-sigma LO,HI`` range, the zoom
    (``--zoom-p``, ``--zoom-range``) and the flip (``--flip-p``)."""
    if args.no_augment:
        return False
    zoom_p = getattr(args, "zoom_p", 0.0) or 0.0
    zoom_range = getattr(args, "zoom_range", None)
    flip_p = getattr(args, "flip_p", 0.0) or 0.0
    if args.blur_sigma is None and zoom_p == 0.0 and zoom_range is None and flip_p == 0.0:
        return True
    from kosnet.data.augment import AugmentConfig

    settings: dict[str, Any] = {}
    if args.blur_sigma is not None:
        settings["blur_sigma_range"] = _pair(args.blur_sigma, "blur_sigma", "0.1,0.64")
    try:
        AugmentConfig(**settings)
    except KosnetError as err:
        raise field_error(TrainConfigError, "blur_sigma", "0 < LO <= HI, finite", args.blur_sigma) from err
    if not (isinstance(zoom_p, float) and 0.0 <= zoom_p <= 1.0):
        raise field_error(TrainConfigError, "zoom_p", "a probability in [0, 1]", zoom_p)
    settings["zoom_p"] = zoom_p
    if not (isinstance(flip_p, float) and 0.0 <= flip_p <= 1.0):
        raise field_error(TrainConfigError, "flip_p", "a probability in [0, 1]", flip_p)
    settings["flip_p"] = flip_p
    if zoom_range is not None:
        settings["zoom_range"] = _pair(zoom_range, "zoom_range", "1,2")
    try:
        return AugmentConfig(**settings)
    except KosnetError as err:
        raise field_error(TrainConfigError, "zoom_range", "1 <= LO <= HI <= 8", zoom_range) from err


def _parse_loss_weights(items: list[str]) -> dict[str, float]:
    weights = {}
    for item in items:
        head, sep, value = item.partition("=")
        try:
            weights[head] = float(value)
        except ValueError:
            raise field_error(TrainConfigError, "loss_weight", "HEAD=NUMBER", item) from None
        if not sep:
            raise field_error(TrainConfigError, "loss_weight", "HEAD=NUMBER", item)
    return weights


def config_from_args(
    args: argparse.Namespace, objects: tuple[str, ...], init_meta: dict | None
) -> TrainConfig:
    """The :class:`TrainConfig` for parsed arguments (arch / config defaulting to those of --init)."""
    meta = init_meta or {}
    steps = args.steps
    epochs = args.epochs if args.epochs is not None or steps is not None else DEFAULT_EPOCHS
    return TrainConfig(
        arch=args.arch or meta.get("arch", "kosnet-kp2"),
        model_config=args.config or meta.get("config", "small"),
        objects=objects,
        steps=steps,
        epochs=epochs,
        batch_size=args.batch_size,
        lr=args.lr,
        lr_decay=args.lr_decay,
        lr_decay_every_epochs=args.lr_decay_epochs,
        lr_decay_every_steps=args.lr_decay_steps,
        weight_decay=args.weight_decay,
        loss_weights=_parse_loss_weights(args.loss_weight),
        angle_ce=args.angle_ce,
        seed=args.seed,
        precision=args.precision,
        channels_last=not args.no_channels_last,
        num_workers=args.workers,
        log_every=args.log_every,
        checkpoint_every=args.checkpoint_every,
        init=args.init,
        backbone_weights=args.backbone_weights,
        device=args.device,
    )


def data_seeds(root: str, split: str | None, augment_seed: int) -> dict[str, Any]:
    """What identifies the training data for ``model.json``: the folder, split, the render seed
    (from ``kosnet render``'s ``<split>/kosnet_render.json``, None for other datasets) and the
    augmentation seed."""
    render_seed = None
    found = sorted(Path(root).glob(f"{split or '*'}/kosnet_render.json"))
    info = found[0] if len(found) == 1 else Path(root, split or "", "kosnet_render.json")
    if info.is_file():
        try:
            render_seed = json.loads(info.read_text()).get("seed")
        except (OSError, json.JSONDecodeError, AttributeError):
            render_seed = None
    return {"root": str(root), "split": split, "render_seed": render_seed, "augment_seed": augment_seed}


def run(args: argparse.Namespace) -> int:
    """Run ``kosnet train``; returns the exit status (0 ok, 2 bad input, 130 interrupted, 143
    terminated: after SIGTERM, as after Ctrl-C, the loop has written a checkpoint to resume from)."""
    from kosnet.cli.main import Terminated, one_line

    try:
        return _run(args)
    except KosnetError as exc:
        print(one_line(f"kosnet train: error: {exc}"), file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        stopped = "terminated" if isinstance(exc, Terminated) else "interrupted"
        print(f"kosnet train: {stopped}; run the same command again to resume", file=sys.stderr)
        return 143 if isinstance(exc, Terminated) else 130


def _run(args: argparse.Namespace) -> int:
    from kosnet.data.dataset import BopKosDataset
    from kosnet.model.weights import read_weights_meta
    from kosnet.train.loop import train

    if args.rerun is not None:  # before any work: the recording is otherwise published only at the end
        from fusion.rerun_viz import check_recording_path

        check_recording_path(args.rerun, option="--rerun")
    if args.init:  # a shipped name (as predict, eval and demo take), a run folder or a file
        from kosnet.model.shipped import resolve_weights

        args.init = str(resolve_weights(args.init, field="--init"))
    init_meta = read_weights_meta(args.init) if args.init else None
    model_config = args.config or (init_meta or {}).get("config", "small")
    arch = args.arch or (init_meta or {}).get("arch", "kosnet-kp2")
    if args.input_size:
        input_size = _parse_size(args.input_size)
    elif init_meta:
        input_size = tuple(init_meta["input_size"])
    else:
        input_size = DEFAULT_INPUT_SIZE[model_config]
    objects: Any = tuple(o.strip() for o in args.objects.split(",") if o.strip()) if args.objects else None
    if objects is None and init_meta:
        objects = tuple(init_meta["objects"])
    dataset = BopKosDataset(
        args.data,
        args.split,
        arch=arch,
        objects=objects,
        input_size=input_size,
        stride=8,
        uncertainty=args.uncertainty,
        augment=augment_from_args(args),
        seed=args.seed,
    )
    if objects is None:
        objects = tuple(getattr(dataset, "objects", ()) or ("mug",))
    config = config_from_args(args, tuple(objects), init_meta)
    result = train(
        config,
        dataset,
        args.out,
        train_command=shlex.join(["kosnet", *sys.argv[1:]]),
        data_seeds=data_seeds(args.data, args.split, args.seed),
        progress=not args.no_progress,
        rerun=args.rerun,
        rerun_every=args.rerun_every,
        snapshot_every=args.snapshot_every,
    )
    if result.rank != 0:
        return 0
    summary = {
        "out": str(result.out_dir),
        "step": result.step,
        "resumed_from": result.start_step,
        "precision": result.precision,
        "metrics": result.metrics,
    }
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        loss = result.metrics.get("final_loss")
        loss_text = f", final loss {loss:.4g}" if loss is not None else ""
        print(
            f"trained {config.arch}/{config.model_config} in {result.precision} to step {result.step}"
            f"{loss_text}: "
            f"{result.out_dir}/model.safetensors"
        )
    return 0
