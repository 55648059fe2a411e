"""What the decoder's second looks see: the network input and each detection's magnified crops.

    python examples/zoom_looks.py runs/data_test --index 5 --out docs/images/zoom_looks.png

One row per detection (the strongest few): the letterboxed network input with every detection's
bounding circle, then each magnified look (:mod:`kosnet.decode.zoom`) with the circle that the
network found in it (with ``mirror`` in the looks, the crops of the image flipped left to right
follow, drawn as the network saw them), and the true circle (green) where the dataset has ground
truth. It prints, per
detection, the radius each look read (in the original image's pixels), the pooled one and the truth.

With no DATA it renders a tiny test set (two images), so that the script runs anywhere.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data", nargs="?", default=None, help="BOP dataset (default: render a tiny one)")
    parser.add_argument("--index", type=int, default=0, help="image index in the dataset")
    parser.add_argument("--weights", default="kosnet-kp7-small", help="shipped name or .safetensors path")
    parser.add_argument("--zoom", default="auto",
                        help="magnifications of the looks, e.g. 1.4,1.8 (default auto: the sidecar's)")
    parser.add_argument("--rows", type=int, default=3, help="at most this many detections")
    parser.add_argument("--out", default="zoom_looks.png", help="the PNG to write")
    args = parser.parse_args(argv)
    from kosnet.errors import KosnetError

    try:
        return _run(args, parser)
    except KosnetError as err:
        print(f"zoom_looks: error: {err}", file=sys.stderr)
        return 2


def _circle(ax, centre, radius, color, style="-"):  # noqa: ANN001
    t = np.linspace(0, 2 * math.pi, 90)
    ax.plot(centre[0] + radius * np.cos(t), centre[1] + radius * np.sin(t), style, color=color, lw=1.2)
    ax.plot([centre[0]], [centre[1]], "+", color=color, ms=6)


def _run(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from kosnet.data.bop import BopDataset
    from kosnet.data.dataset import letterbox
    from kosnet.decode.predictor import Predictor
    from kosnet.decode.zoom import ZoomConfig, parse_zoom, pool_detections
    from kosnet.geometry import kos_from_pose

    zoom = parse_zoom(args.zoom, field="zoom")
    if zoom is not None and not zoom.enabled:
        parser.error("--zoom: magnifications such as 1.4,1.8, or auto")
    if args.rows < 1:
        parser.error("--rows: at least 1")
    one_look = Predictor(args.weights, zoom=ZoomConfig())
    if one_look.arch == "dope":
        parser.error("--weights: a KOSNet network; DOPE has no second looks")
    looker = Predictor(args.weights, zoom=zoom)
    zoom = looker.zoom_config
    if not zoom.enabled:
        parser.error("--zoom: these weights' sidecar sets no second looks; give magnifications like 1.4,1.8")
    data = args.data
    if data is None:
        from kosnet.data.generator import render_scratch_dataset

        data = render_scratch_dataset([o.name for o in one_look.objects], seed=777, prefix="kosnet_zoom_")
    dataset = BopDataset(data)
    if not 0 <= args.index < len(dataset):
        parser.error(f"--index: 0..{len(dataset) - 1} for this dataset")
    rec = dataset[args.index]
    image, camera = rec.load_rgb(), rec.camera
    first = one_look.predict(image, camera)
    dets = sorted(first.view.detections, key=lambda d: -d.score)[: args.rows]
    if not dets:
        print("zoom_looks: the network found nothing in this image; try another --index")
        return 1
    looks = looker.second_looks(image, camera, dets)  # the crops and picks that Predictor pools
    boxed, boxed_cam = letterbox(image, camera, one_look.input_size)
    _, scale, pad = camera.letterboxed(*one_look.input_size)

    def to_input(p: np.ndarray) -> np.ndarray:
        return (np.asarray(p) + 0.5) * scale - 0.5 + np.asarray(pad)

    truths = {}
    for inst in rec.instances:
        obj = one_look.object_model(inst.name) if inst.name in {o.name for o in one_look.objects} else None
        if obj is not None and inst.cam_from_obj[2, 3] > 0:
            truths.setdefault(inst.name, []).append(kos_from_pose(inst.cam_from_obj, camera, obj))
    n_cols = 1 + max(1, len(zoom.zooms) * (2 if zoom.mirror else 1) + int(zoom.mirror))
    fig, axes = plt.subplots(len(dets), n_cols, figsize=(2.6 * n_cols, 2.6 * len(dets)), squeeze=False)
    for row, det in enumerate(dets):
        ax = axes[row][0]
        ax.imshow(boxed)
        _circle(ax, to_input(det.center_px), det.radius_px * scale, "orange")
        ax.set_title(f"{det.object}: input, r {det.radius_px:.1f} px", fontsize=8)
        u, v = det.center_px
        line = [f"{det.object} at ({u:.0f}, {v:.0f}): first look r {det.radius_px:.2f}"]
        for col, look in enumerate(looks[row], start=1):
            ax, z, A = axes[row][col], look.zoom, look.crop_from_image
            ax.imshow(look.crop)
            _circle(ax, look.detection.center_px, look.detection.radius_px, "orange")
            tag = f"x{z:.2f}" + (" mirrored" if look.mirrored else "")
            tag += f" rolled {look.roll_deg:+g}" if look.roll_deg else ""
            line.append(f"{tag} r {look.in_image.radius_px:.2f}")
            middle = (np.array(look.crop.shape[1::-1]) - 1) / 2.0
            for k in truths.get(det.object, []):
                c = A[:, :2] @ k.center_px + A[:, 2]
                if np.linalg.norm(c - middle) < 0.5 * k.radius_px * z * scale + 8:
                    _circle(ax, c, k.radius_px * z * scale, "lime", "--")
            ax.set_title(f"look {tag}", fontsize=8)
        for k in truths.get(det.object, []):
            if np.linalg.norm(k.center_px - det.center_px) < max(0.5 * k.radius_px, 8.0):
                _circle(axes[row][0], to_input(k.center_px), k.radius_px * scale, "lime", "--")
        if looks[row]:
            pooled = pool_detections([det, *(look.in_image for look in looks[row])], zoom.hist_power)
            line.append(f"pooled r {pooled.radius_px:.2f}")
        near = [k for k in truths.get(det.object, []) if np.linalg.norm(k.center_px - det.center_px) < 8.0]
        if near:
            line.append(f"truth r {near[0].radius_px:.2f}")
        print(", ".join(line))
    for ax in axes.ravel():
        if not ax.images:
            ax.set_axis_off()  # a look that was capped away or found nothing
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle("second looks: detection (orange), truth (green, dashed)", fontsize=9)
    fig.tight_layout()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.stem + ".tmp.png")
    fig.savefig(tmp, dpi=110)
    tmp.replace(out)
    plt.close(fig)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
