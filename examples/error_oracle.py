"""Which part of the pose limits a network: AUCs with one quantity replaced by the truth.

    python examples/error_oracle.py runs/data_val2 --weights kosnet-kp7-small

For every matched detection (the matching of ``kosnet eval``) the MAP pose is scored as it is, and
again with its distance along the detected viewing ray, its whole translation, or its rotation taken
from the ground truth. The AUCs (ADD for the mug, ADI for symmetric objects) say how far a perfect
depth, translation or rotation would take the network; ``detected only`` leaves the misses out, and
the recall caps them all. Run it on validation data, not on the test set.

It also says where the AUC goes. The area under the accuracy curve up to 10 cm is one minus the
mean of min(error, 10 cm) / 10 cm over the n instances, a miss counting in full (the toolbox's step
integration, which takes each step at the accuracy after it, gives up to 1/n more), so each
instance's share of ``1 - AUC`` is min(error, 10 cm) / 10 cm / n. The shares are summed by cause:
``missed``; ``axis off > 30 deg`` (the object's z axis: a north point taken at the wrong end, a view
from below taken for one from above); ``azimuth off > 30 deg`` (the rest, whose azimuth alone is that
far off; objects without continuous symmetry); then the others, ``within 2 cm`` and ``over 2 cm``.
Last, the median translation error of the matched instances that are partly hidden (``visib_fract``
below 0.95) and of the others: the network reads an occluded object's circle from what shows of it.

With no DATA it renders a tiny test set (two images), so that the script runs anywhere.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

VARIANTS = ("as decoded", "true distance", "true translation", "true rotation")
CAUSES = ("missed", "axis off > 30 deg", "azimuth off > 30 deg", "within 2 cm", "over 2 cm")
GROSS_DEG = 30.0
OCCLUDED_BELOW = 0.95


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data", nargs="?", default=None, help="BOP dataset (default: render a tiny one)")
    parser.add_argument("--weights", default="kosnet-kp7-small", help="shipped name or .safetensors path")
    parser.add_argument(
        "--zoom", default="auto", help="second looks: auto (the sidecar's), off or Z1,Z2[,mirror]"
    )
    parser.add_argument("--max-images", type=int, default=None)
    parser.add_argument("--json", metavar="OUT", help="also write the figures as JSON")
    args = parser.parse_args(argv)
    from kosnet.errors import KosnetError

    try:
        return _run(args)
    except KosnetError as err:
        print(f"error_oracle: error: {err}", file=sys.stderr)
        return 2


def _variants(T: np.ndarray, G: np.ndarray) -> dict[str, np.ndarray]:
    out = {"as decoded": T}
    ray = T[:3, 3] / np.linalg.norm(T[:3, 3])
    depth = T.copy()
    depth[:3, 3] = ray * np.linalg.norm(G[:3, 3])
    out["true distance"] = depth
    trans = T.copy()
    trans[:3, 3] = G[:3, 3]
    out["true translation"] = trans
    rot = G.copy()
    rot[:3, 3] = T[:3, 3]
    out["true rotation"] = rot
    return out


def _cause(err: float, axis_deg: float, azimuth_deg: float) -> str:
    """Which of :data:`CAUSES` a matched (or missed: ``err`` inf) instance's share goes to."""
    if not math.isfinite(err):
        return "missed"
    if axis_deg > GROSS_DEG:
        return "axis off > 30 deg"
    if azimuth_deg > GROSS_DEG:  # NaN (continuous symmetry) compares False
        return "azimuth off > 30 deg"
    return "within 2 cm" if err <= 0.02 else "over 2 cm"


def _run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from kosnet.data.bop import BopDataset
    from kosnet.decode.evaluation import kos_errors, match_detections
    from kosnet.decode.predictor import Predictor
    from kosnet.decode.zoom import parse_zoom
    from kosnet.geometry import kos_from_pose
    from kosnet.metrics import add, adi, auc

    predictor = Predictor(args.weights, zoom=parse_zoom(args.zoom))
    data = args.data
    if data is None:
        from kosnet.data.generator import render_scratch_dataset

        data = render_scratch_dataset([o.name for o in predictor.objects], seed=777, prefix="kosnet_oracle_")
    dataset = BopDataset(data)
    n = len(dataset) if args.max_images is None else min(args.max_images, len(dataset))
    errors = {o.name: {v: [] for v in VARIANTS} for o in predictor.objects}
    causes: dict[str, list[str]] = {o.name: [] for o in predictor.objects}
    translation_mm: dict[str, dict[str, list[float]]] = {
        o.name: {"occluded": [], "clear": []} for o in predictor.objects
    }
    points = {o.name: o.points(1000) for o in predictor.objects}
    for i in tqdm(range(n), desc="images", unit="img", disable=None):
        rec = dataset[i]
        pred = predictor.predict(rec.load_rgb(), rec.camera)
        for obj in predictor.objects:
            insts = [
                inst for inst in rec.instances
                if inst.name == obj.name and (inst.visib_fract is None or inst.visib_fract >= 0.1)
            ]
            kos = [kos_from_pose(inst.cam_from_obj, rec.camera, obj) for inst in insts]
            pairs = zip(insts, kos, strict=True)
            truths = [(inst, np.asarray(k.center_px), float(k.radius_px)) for inst, k in pairs]
            dets = [d for d in pred.view.detections if d.object == obj.name and d.cam_from_object is not None]
            matches = match_detections(dets, truths)
            metric = adi if obj.symmetry.is_symmetric else add
            for j, (inst, _, _) in enumerate(truths):
                det = matches.get(j)
                for name, T in (_variants(np.asarray(det.cam_from_object), inst.cam_from_obj).items()
                                if det is not None else ((v, None) for v in VARIANTS)):
                    err = math.inf if T is None else metric(T, inst.cam_from_obj, points[obj.name])
                    errors[obj.name][name].append(err)
                if det is None:
                    causes[obj.name].append("missed")
                    continue
                budget = kos_errors(det, kos[j], inst.cam_from_obj, rec.camera, obj)
                err = errors[obj.name]["as decoded"][-1]
                causes[obj.name].append(_cause(err, budget["axis_deg"], budget["azimuth_deg"]))
                hidden = inst.visib_fract is not None and inst.visib_fract < OCCLUDED_BELOW
                translation_mm[obj.name]["occluded" if hidden else "clear"].append(budget["translation_mm"])
    report: dict[str, dict] = {}
    for obj in predictor.objects:
        e = errors[obj.name]
        if not e["as decoded"]:
            continue
        found = [x for x in e["as decoded"] if math.isfinite(x)]
        row = {v: auc(e[v]) for v in VARIANTS}
        row["detected only"] = auc(found) if found else 0.0
        row["recall"] = len(found) / len(e["as decoded"])
        row["n"] = len(e["as decoded"])
        row["metric"] = "ADI" if obj.symmetry.is_symmetric else "ADD"
        shares = {c: 0.0 for c in CAUSES}
        counts = {c: 0 for c in CAUSES}
        for err, cause in zip(e["as decoded"], causes[obj.name], strict=True):
            shares[cause] += min(err, 0.1) / 0.1 / len(e["as decoded"])
            counts[cause] += 1
        row["loss"] = {c: {"share": shares[c], "instances": counts[c]} for c in CAUSES}
        report[obj.name] = row
        cells = "  ".join(f"{v} {row[v]:.3f}" for v in (*VARIANTS, "detected only"))
        print(f"{obj.name:<6} {row['metric']} AUC: {cells}  recall {row['recall']:.3f}  n {row['n']}")
        lost = "  ".join(f"{c} {shares[c]:.3f} ({counts[c]})" for c in CAUSES)
        print(f"{'':<6} 1 - AUC by cause (share, instances): {lost}")
        by_vis = {
            k: {"median_mm": float(np.median(v)) if v else None, "instances": len(v)}
            for k, v in translation_mm[obj.name].items()
        }
        row["translation_by_visibility"] = by_vis
        parts = []
        for k, r in by_vis.items():
            median = "-" if r["median_mm"] is None else f"{r['median_mm']:.1f}"
            parts.append(f"{k} {median} mm ({r['instances']})")
        shown = "  ".join(parts)
        print(f"{'':<6} median translation error, occluded (visib < {OCCLUDED_BELOW}) / clear: {shown}")
    if args.json:
        out = Path(args.json)
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_name(out.name + ".tmp")
        tmp.write_text(json.dumps({"weights": args.weights, "images": n, "objects": report}, indent=2) + "\n")
        tmp.replace(out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
