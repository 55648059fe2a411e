"""``kosnet predict IMAGE --camera CAM.json --object NAME``: one image -> a kos-detections/1 document."""

from __future__ import annotations

import argparse
from pathlib import Path

from kosnet.cli._common import (
    add_refine_argument,
    add_zoom_argument,
    print_json,
    read_rgb,
    refine_from_args,
    zoom_from_args,
)

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("image", help="colour image (PNG/JPEG)")
    p.add_argument(
        "--camera", required=True, metavar="CAM.json", help="intrinsics of the image (a camera object)"
    )
    p.add_argument("--object", required=True, help="object name (one of the network's objects)")
    p.add_argument(
        "--weights",
        default="kosnet-small",
        help="shipped name (kosnet-small, kosnet-kp7-small, dope-small) or a .safetensors path",
    )
    p.add_argument("--precision", choices=("bf16", "fp32"), default="fp32")
    add_zoom_argument(p)
    add_refine_argument(p)
    p.add_argument(
        "--fd-covariance",
        action="store_true",
        help=(
            "replace the belief-spread pose covariance with the finite-difference one rendered at "
            "the estimate"
        ),
    )
    p.add_argument(
        "--overlay", metavar="OUT.png", help="write the belief maps over the image as PNG (paper Fig. 5)"
    )
    p.add_argument(
        "--out",
        metavar="OUT.json",
        help="write the document here (atomically; missing folders are created) instead of stdout",
    )
    p.add_argument("--json", action="store_true", help="print the document as JSON (the default)")


def run(args: argparse.Namespace) -> int:
    from kosnet.decode.overlay import write_overlay
    from kosnet.decode.predictor import Predictor
    from kosnet.errors import KosnetError
    from kosnet.schema.files import read_camera_file
    from kosnet.schema.jsonio import check_output_path, write_json_atomic

    if args.overlay and Path(args.overlay).suffix.lower() != ".png":
        raise KosnetError(
            f"--overlay: expected a .png path (the overlay is written as PNG), found {args.overlay!r}",
            field="overlay",
        )
    overlay = check_output_path(args.overlay, "--overlay") if args.overlay else None
    out = check_output_path(args.out, "--out") if args.out else None
    if overlay is not None and out is not None and overlay.resolve() == out.resolve():
        raise KosnetError(
            f"--out and --overlay name the same file ({args.out!r}): the JSON would overwrite the PNG",
            field="out",
        )
    camera = read_camera_file(args.camera)
    image = read_rgb(args.image)
    predictor = Predictor(
        args.weights, precision=args.precision, zoom=zoom_from_args(args), edge_refine=refine_from_args(args)
    )
    predictor.object_model(args.object)
    pred = predictor.predict(image, camera, objects=[args.object])
    view = pred.view
    if args.fd_covariance:
        from kosnet.decode.predictor import fd_covariance

        view = fd_covariance(view, image, {o.name: o for o in predictor.objects})
    doc = view.to_json()
    if overlay is not None:
        write_overlay(overlay, image, pred, predictor)
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)  # as write_overlay does for --overlay
        write_json_atomic(out, doc)
    else:
        print_json(doc)
    return 0
