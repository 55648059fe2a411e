"""How well a KOSNet network's keypoints are learned, on a BOP test set with KOS labels.

    python examples/keypoint_report.py runs/data_test --weights kosnet-kp7-small

For each object and keypoint channel it prints the normalised L2 error of the keypoint map (the mean
squared error over the mean squared target: 1 is no better than predicting zeros) and the hit rate:
the share of instances, whose keypoint blob peaks above 0.8 in the target, where the network's
strongest response in that channel is within one output cell and above 0.1. It also prints the
share of matched instances whose decoded north point lies nearer the bottom (-z) end of the axis
than the top (a flipped north point), from the predictor's detections.

With no DATA it renders a tiny test set (two images), so that the script runs anywhere.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

KEYPOINT_NAMES = ("centre", "north", "+x", "-x", "+y", "-y", "-z")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data", nargs="?", default=None, help="BOP test dataset (default: render a tiny one)")
    parser.add_argument("--weights", default="kosnet-small", help="shipped name or .safetensors path")
    parser.add_argument("--max-images", type=int, default=96, help="images to use, evenly spaced")
    parser.add_argument("--json", metavar="OUT", help="also write the figures as JSON")
    args = parser.parse_args(argv)
    from kosnet.errors import KosnetError

    try:
        return _run(args, parser)
    except KosnetError as err:
        print(f"keypoint_report: error: {err}", file=sys.stderr)
        return 2


def _run(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    import torch

    from kosnet.data.bop import BopDataset
    from kosnet.data.dataset import BopKosDataset
    from kosnet.decode.evaluation import match_detections
    from kosnet.decode.predictor import Predictor
    from kosnet.geometry import kos_from_pose

    predictor = Predictor(args.weights)
    if predictor.arch == "dope":
        parser.error("--weights: a KOSNet network (kosnet-kp2 or kosnet-kp7); DOPE has no KOS keypoints")
    data = args.data
    if data is None:
        from kosnet.data.generator import render_scratch_dataset

        data = render_scratch_dataset(("mug", "plate"), prefix="kosnet_kp_")
    objects = [o.name for o in predictor.objects]
    K = 7 if predictor.arch == "kosnet-kp7" else 2
    ds = BopKosDataset(
        data, arch=predictor.arch, objects=objects, input_size=predictor.input_size, augment=False
    )
    bop = BopDataset(data)
    idx = np.unique(np.linspace(0, len(ds) - 1, min(args.max_images, len(ds))).astype(int))
    num = np.zeros(K * len(objects))
    den = np.zeros(K * len(objects))
    hits: dict[tuple[str, int], list[bool]] = {}
    flips: dict[str, list[bool]] = {name: [] for name in objects}
    for i in idx:
        sample = ds[int(i)]
        x = sample["image"][None].contiguous(memory_format=torch.channels_last)
        with torch.inference_mode():
            pred = predictor.model(x)["keypoints"][0].float().numpy()
        target = sample["keypoints"].numpy()
        num += ((pred - target) ** 2).sum(axis=(1, 2))
        den += (target**2).sum(axis=(1, 2))
        for j, name in enumerate(objects):
            for k in range(K):
                t, p = target[j * K + k], pred[j * K + k]
                if t.max() > 0.8:
                    ty, tx = np.unravel_index(int(t.argmax()), t.shape)
                    py, px = np.unravel_index(int(p.argmax()), p.shape)
                    hit = max(abs(ty - py), abs(tx - px)) <= 1 and float(p.max()) > 0.1
                    hits.setdefault((name, k), []).append(bool(hit))
        rec = bop[int(i)]
        view = predictor.predict(rec.load_rgb(), rec.camera).view
        for name in objects:
            obj = predictor.object_model(name)
            insts = [s for s in rec.instances if s.name == name and (s.visib_fract or 1.0) >= 0.3]
            truths = [(s, *_centre_radius(kos_from_pose(s.cam_from_obj, rec.camera, obj))) for s in insts]
            dets = [d for d in view.detections if d.object == name and d.north_px is not None]
            for t_index, det in match_detections(dets, truths).items():
                kos = kos_from_pose(insts[t_index].cam_from_obj, rec.camera, obj)
                south = 2 * np.asarray(kos.center_px) - np.asarray(kos.north_px)
                flips[name].append(
                    bool(np.linalg.norm(det.north_px - south) < np.linalg.norm(det.north_px - kos.north_px))
                )
    report: dict = {"weights": args.weights, "images": int(len(idx)), "objects": {}}
    for j, name in enumerate(objects):
        rows = {}
        for k in range(K):
            c = j * K + k
            h = hits.get((name, k), [])
            rows[KEYPOINT_NAMES[k]] = {
                "normalised_l2": float(num[c] / den[c]) if den[c] > 0 else None,
                "hit_rate": float(np.mean(h)) if h else None,
                "n": len(h),
            }
        f = flips[name]
        report["objects"][name] = {
            "keypoints": rows,
            "north_flipped": float(np.mean(f)) if f else None,
            "matched": len(f),
        }
    for name, r in report["objects"].items():
        print(f"{name}: north flipped in {_pct(r['north_flipped'])} of {r['matched']} matched instances")
        for kp, v in r["keypoints"].items():
            l2 = "-" if v["normalised_l2"] is None else f"{v['normalised_l2']:.3f}"
            print(f"  {kp:<7} normalised L2 {l2:>6}   hit rate {_pct(v['hit_rate']):>6} (n {v['n']})")
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=2) + "\n")
    return 0


def _centre_radius(kos) -> tuple[np.ndarray, float]:
    return np.asarray(kos.center_px), float(kos.radius_px)


def _pct(v: float | None) -> str:
    return "-" if v is None else f"{100 * v:.0f}%"


if __name__ == "__main__":
    raise SystemExit(main())
