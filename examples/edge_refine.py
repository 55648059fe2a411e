"""What the edge refinement of the distance does: outlines before and after, and the score it maximised.

    python examples/edge_refine.py runs/data_val --index 5 --out docs/images/edge_refine.png

For each detection of one image (the strongest few), decoded with the weights' own looks but without
the refinement, it draws the image with the rendered silhouette's outline at the network's distance
(orange), at the refined distance (cyan) and at the true pose (green, dashed) where the dataset has
ground truth, and beside it the edge score of every searched scale, the score less the prior's
penalty, the chosen scale and the true one (:mod:`kosnet.decode.refine`). It prints each detection's
distance error before and after.

With no DATA it renders a tiny test set (two images), so that the script runs anywhere.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data", nargs="?", default=None, help="BOP dataset (default: render a tiny one)")
    parser.add_argument("--weights", default="kosnet-kp7-small", help="shipped name or .safetensors path")
    parser.add_argument("--index", type=int, default=0, help="which image of the dataset")
    parser.add_argument("--rows", type=int, default=3, help="at most this many detections")
    parser.add_argument(
        "--prior-weight",
        type=float,
        default=None,
        help="EdgeRefineConfig.prior_weight (default: the sidecar's, else 0.05)",
    )
    parser.add_argument("--out", default="edge_refine.png", help="the PNG to write")
    args = parser.parse_args(argv)
    from kosnet.errors import KosnetError

    try:
        return _run(args, parser)
    except KosnetError as err:
        print(f"edge_refine: error: {err}", file=sys.stderr)
        return 2


def _outline(predictor, obj, T, camera, supersample):  # noqa: ANN001, ANN202
    from kosnet.decode.refine import silhouette_outline

    found = silhouette_outline(predictor.render_depth, obj, T, camera, supersample)
    return None if found is None else found[0]


def _run(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from kosnet.data.bop import BopDataset
    from kosnet.decode.predictor import Predictor
    from kosnet.decode.refine import EdgeRefineConfig

    if args.rows < 1:
        parser.error("--rows: at least 1")
    sidecar = Predictor(args.weights).edge_refine
    weight = (
        args.prior_weight
        if args.prior_weight is not None
        else (sidecar.prior_weight if sidecar.enabled else 0.05)
    )
    config = EdgeRefineConfig(enabled=True, prior_weight=weight)  # a bad weight names its field
    predictor = Predictor(args.weights, edge_refine=EdgeRefineConfig())  # unrefined detections
    if predictor.arch == "dope":
        parser.error("--weights: a KOSNet network; DOPE's poses come from PnP")
    data = args.data
    if data is None:
        from kosnet.data.generator import render_scratch_dataset

        data = render_scratch_dataset([o.name for o in predictor.objects], seed=777, prefix="kosnet_edges_")
    dataset = BopDataset(data)
    if not 0 <= args.index < len(dataset):
        parser.error(f"--index: 0..{len(dataset) - 1} for this dataset")
    rec = dataset[args.index]
    image, camera = rec.load_rgb(), rec.camera
    dets = [d for d in predictor.predict(image, camera).view.detections if d.cam_from_object is not None]
    dets = sorted(dets, key=lambda d: -d.score)[: args.rows]
    if not dets:
        print("edge_refine: the network found nothing in this image; try another --index")
        return 1
    predictor.edge_refine = config
    fig, axes = plt.subplots(len(dets), 2, figsize=(8.4, 3.6 * len(dets)), squeeze=False)
    for row, det in enumerate(dets):
        obj = predictor.object_model(det.object)
        result = predictor.refine(image, camera, det)
        truth = None
        for inst in rec.instances:
            t = inst.cam_from_obj[:3, 3]
            ray = det.cam_from_object[:3, 3] / np.linalg.norm(det.cam_from_object[:3, 3])
            if (
                inst.name == det.object
                and t[2] > 0
                and np.degrees(np.arccos(min(1.0, t @ ray / np.linalg.norm(t)))) < 2
            ):
                truth = inst.cam_from_obj
        ax = axes[row][0]
        ax.imshow(image)
        for T, color, style in (
            (det.cam_from_object, "orange", "-"),
            (result.detection.cam_from_object, "cyan", "-"),
            (truth, "lime", "--"),
        ):
            pts = None if T is None else _outline(predictor, obj, T, camera, config.supersample)
            if pts is not None:
                ax.plot(pts[:, 0], pts[:, 1], style, color=color, lw=0.8)
        r = 1.6 * det.radius_px
        ax.set_xlim(det.center_px[0] - r, det.center_px[0] + r)
        ax.set_ylim(det.center_px[1] + r, det.center_px[1] - r)
        ax.set_xticks([])
        ax.set_yticks([])
        d0 = float(np.linalg.norm(det.cam_from_object[:3, 3]))
        d1 = float(np.linalg.norm(result.detection.cam_from_object[:3, 3]))
        line = (
            f"{det.object}: network {d0 * 1000:.0f} mm, refined {d1 * 1000:.0f} mm (scale {result.scale:.4f})"
        )
        if truth is not None:
            dt = float(np.linalg.norm(truth[:3, 3]))
            line += (
                f", truth {dt * 1000:.0f} mm: error {abs(d0 - dt) * 1000:.1f} -> {abs(d1 - dt) * 1000:.1f} mm"
            )
        print(line)
        ax.set_title(f"{det.object}: network (orange), refined (cyan), truth (green)", fontsize=8)
        ax = axes[row][1]
        if result.scores is None:
            ax.text(0.5, 0.5, "outline not scored\n(mostly outside the image)", ha="center", va="center")
            ax.set_axis_off()
            continue
        s, sc = result.scales, result.scores
        penalty = config.prior_weight * sc.max() * ((s - 1.0) / config.prior_sigma) ** 2 / 2.0
        ax.plot(s, sc, color="tab:blue", lw=1.2, label="edge score")
        ax.plot(
            s, sc - penalty, color="tab:gray", lw=1.0, ls=":", label=f"less the prior (weight {weight:g})"
        )
        ax.axvline(result.scale, color="cyan", lw=1.2, label=f"chosen {result.scale:.3f}")
        if truth is not None:
            ax.axvline(d0 / float(np.linalg.norm(truth[:3, 3])), color="lime", ls="--", lw=1.2, label="true")
        ax.axvline(1.0, color="orange", lw=0.8, label="network")
        ax.set_xlabel("scale of the outline (distance / scale)", fontsize=8)
        ax.set_ylim(bottom=max(0.0, float((sc - penalty).min())))
        ax.legend(fontsize=7)
    fig.suptitle("edge refinement of the distance", fontsize=9)
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)
    plt.close(fig)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
