"""Fit a network's decode settings on validation data: looks, radius scale, floor, sharpness, edges.

    python examples/fit_decode.py runs/data_val --weights runs/kp7_p6/model.safetensors --out fit.json

Six steps, each made of full evaluations (:func:`kosnet.decode.evaluation.evaluate`) of the
validation images, with the weights' own decode settings as the starting point:

1. **Second looks.** Each candidate of ``--zooms`` (sets of magnifications separated by ``;``,
   ``off`` for none, ``mirror`` among them for the mirrored looks of ``ZoomConfig.mirror``) is
   scored by the mean over objects of its AUC (ADD, or ADI for a symmetric object); the best is kept.
2. **Radius scale.** Under that zoom, the median ratio of true to decoded bounding-circle radius of the
   matched instances gives ``DecodeConfig.radius_scale``
   (:meth:`kosnet.decode.evaluation.EvalResult.radius_scale_fit`): the depth is inversely
   proportional to the radius, so a circle head that reads radii 1% long puts every object 1% too near.
3. **Histogram floor.** Each ``--floors`` value, with the zoom and radius scale of steps 1-2, is scored
   by the mean azimuth NLL (nats/rad); the lowest is kept.
4. **Sharpness of the pooled histograms.** With second looks, each ``--powers`` value
   (``ZoomConfig.hist_power``: the pooled histograms raised to it and renormalised; 1 the plain
   linear pool, which is broader than its sharpest look) is scored by the same NLL with the settings
   of steps 1-3; the lowest is kept.
5. **KP7's box crossings** (``DecodeConfig.use_crossings``; the mug's +y crossing is its handle
   tip). Each ``--crossing-temperatures`` value (``DecodeConfig.crossing_temperature``, the power of
   the crossings' likelihood; ``off`` for no crossings) is scored by the same NLL with the settings of
   steps 1-4; the lowest is kept (``off`` on a tie, as for a network without crossings).
6. **Edge refinement of the distance** (:mod:`kosnet.decode.refine`). Each ``--refine-weights`` value
   (``EdgeRefineConfig.prior_weight``; ``off`` for none) is scored by the mean AUC with the settings
   of steps 1-5; the best is kept. Steps 1-5 run without it (it moves no angle, so their NLLs hold).
   The detections and their edge scores are computed once per image, so each weight costs only the
   choice of a scale.

The JSON it writes (``--out``) holds the sidecar entries ``decode``, ``zoom`` and ``edge_refine``
and, under ``fit``, every score it compared. Copy the entries into the network's ``.json`` sidecar
(its sha256 covers the ``.safetensors`` file only). Run it on validation data, never on the test set.

With no DATA it renders a tiny validation set (two images), so that the script runs anywhere.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections.abc import Callable
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data", nargs="?", default=None, help="BOP validation dataset (default: a tiny one)")
    parser.add_argument("--weights", default="kosnet-kp7-small", help="shipped name or .safetensors path")
    parser.add_argument(
        "--zooms",
        default="1.4,1.8;1.4,1.8,2.2,2.6;1.4,1.8,2.2,2.6,mirror",
        help="candidate second looks, ';'-separated (each 'off' or magnifications like 1.4,1.8)",
    )
    parser.add_argument("--max-radius-px", type=float, default=40.0, help="ZoomConfig.max_radius_px")
    parser.add_argument("--floors", default="1e-6,0.001,0.003,0.01", help="candidate histogram floors")
    parser.add_argument("--powers", default="1,1.25,1.5,2,2.5,3", help="candidate ZoomConfig.hist_power")
    parser.add_argument(
        "--crossing-temperatures",
        default="off,0.1,0.15,0.25,0.5,1",
        help="candidate DecodeConfig.crossing_temperature values in (0, 1] ('off': no crossings)",
    )
    parser.add_argument(
        "--refine-weights",
        default="off,0,0.05,0.1,0.2,0.5",
        help="candidate EdgeRefineConfig.prior_weight values ('off': no edge refinement)",
    )
    parser.add_argument("--max-images", type=int, default=None)
    parser.add_argument("--out", metavar="JSON", help="write the fitted entries and the scores here")
    args = parser.parse_args(argv)
    from kosnet.errors import KosnetError

    try:
        return _run(args)
    except KosnetError as err:
        print(f"fit_decode: error: {err}", file=sys.stderr)
        return 2


def _positives(text: str, flag: str, like: str) -> list[float]:
    from kosnet.errors import KosnetError, field_error

    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise field_error(KosnetError, flag, f"positive numbers like {like}", text) from None
    if not values or not all(math.isfinite(v) and v > 0 for v in values):
        raise field_error(KosnetError, flag, f"positive numbers like {like}", text)
    return values


def _zooms(text: str, max_radius_px: float) -> list[Any]:
    from kosnet.decode.zoom import parse_zoom
    from kosnet.errors import KosnetError, field_error

    out = []
    for part in text.split(";"):
        z = parse_zoom(part, field="--zooms")
        if z is None:
            raise field_error(KosnetError, "--zooms", "'off' or magnifications like 1.4,1.8 (not auto)", part)
        out.append(replace(z, max_radius_px=max_radius_px) if z.enabled else z)
    return out


def _off_or_values(text: str, flag: str, ok: Callable[[float], bool], like: str) -> list[float | None]:
    """``off,0.15,1`` -> [None, 0.15, 1.0] (None: the step's 'off'); each value must pass ``ok``."""
    from kosnet.errors import KosnetError, field_error

    out: list[float | None] = []
    for part in text.split(","):
        part = part.strip().lower()
        if part == "off":
            out.append(None)
            continue
        try:
            v = float(part)
        except ValueError:
            v = math.nan
        if not (math.isfinite(v) and ok(v)):
            raise field_error(KosnetError, flag, like, text)
        out.append(v)
    return out


def _temperatures(text: str) -> list[float | None]:
    """``off,0.15,1`` -> [None, 0.15, 1.0] (None: no crossings)."""
    like = "'off' or values in (0, 1] like off,0.15,1"
    return _off_or_values(text, "--crossing-temperatures", lambda t: 0 < t <= 1, like)


def _refine_weights(text: str) -> list[float | None]:
    """``off,0,0.05`` -> [None, 0.0, 0.05] (None: no edge refinement)."""
    return _off_or_values(text, "--refine-weights", lambda w: w >= 0, "'off' or weights >= 0 like off,0,0.05")


class _RefineCache:
    """The predictor's detections and their edge scores, computed once per image; each ``weight`` (None:
    no refinement) then only chooses a scale (:func:`kosnet.decode.refine.choose_scale`)."""

    def __init__(self, predictor: Any) -> None:
        self.predictor, self.objects, self.weights_name = predictor, predictor.objects, predictor.weights_name
        self.weight: float | None = None
        self._seen: dict[str, tuple[Any, list[Any]]] = {}

    def predict(self, image: Any, camera: Any) -> Any:
        import hashlib

        from kosnet.decode.refine import choose_scale, image_gradients, rescaled

        key = hashlib.sha256(image.tobytes()).hexdigest() + repr(camera)
        if key not in self._seen:
            p = self.predictor  # its edge_refine is off, so predict leaves the distances alone
            pred = p.predict(image, camera)
            gradients = image_gradients(image, p.edge_refine.blur_sigma_px)
            self._seen[key] = (pred, [p.refine(image, camera, d, gradients) for d in pred.view.detections])
        pred, refinements = self._seen[key]
        dets = []
        for det, r in zip(pred.view.detections, refinements, strict=True):  # det: unrefined
            if self.weight is not None and r.scores is not None:
                s = choose_scale(r.scores, r.scales, self.weight, self.predictor.edge_refine.prior_sigma)
                det = rescaled(det, self.predictor.object_model(det.object), camera, s)
            dets.append(det)
        return replace(pred, view=replace(pred.view, detections=tuple(dets)))


def _zoom_label(z: Any) -> str:
    """``1.4,1.8``, ``1.4,1.8,mirror``, ``1.4,1.8,roll15`` or ``off``: the ``--zoom`` text of a ZoomConfig."""
    rolls = sorted({abs(r) for r in z.rolls})
    rolls_text = [f"roll{r:g}" for r in rolls]
    return ",".join([*map(str, z.zooms), *(["mirror"] if z.mirror else []), *rolls_text]) or "off"


def _score(result: Any) -> dict[str, float]:
    """Per object: its AUC in the metric that suits it (ADI when symmetric)."""
    return {name: o.metric_auc() for name, o in result.objects.items()}


def _run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from kosnet.data.bop import BopDataset
    from kosnet.decode.evaluation import evaluate
    from kosnet.decode.predictor import Predictor
    from kosnet.decode.refine import EdgeRefineConfig
    from kosnet.errors import KosnetError, field_error

    floors = _positives(args.floors, "--floors", "1e-6,0.01")
    powers = _positives(args.powers, "--powers", "1,1.5")
    zooms = _zooms(args.zooms, args.max_radius_px)
    if args.max_images is not None and args.max_images < 1:
        raise field_error(KosnetError, "--max-images", "a positive count", args.max_images)
    refine_weights = _refine_weights(args.refine_weights)
    temperatures = _temperatures(args.crossing_temperatures)
    predictor = Predictor(args.weights, edge_refine=EdgeRefineConfig())  # steps 1-4 without it
    if predictor.arch == "dope":
        raise field_error(KosnetError, "--weights", "a KOSNet network (DOPE has no histograms)", args.weights)
    data = args.data
    if data is None:
        from kosnet.data.generator import render_scratch_dataset

        objects = [o.name for o in predictor.objects]
        data = render_scratch_dataset(objects, split="val", seed=4242, prefix="kosnet_fit_")
    dataset = BopDataset(data)
    base = predictor.decode_config

    def run(label: str) -> Any:
        bar = lambda it: tqdm(it, desc=label, unit="img", disable=None, leave=False)  # noqa: E731
        return evaluate(predictor, dataset, max_images=args.max_images, progress=bar)

    zoom_rows = []
    for z in zooms:
        predictor.zoom_config = z
        result = run(f"zoom {_zoom_label(z)}")
        scores = _score(result)
        zoom_rows.append((sum(scores.values()) / max(len(scores), 1), z, scores, result))
        print(f"zoom {_zoom_label(z)}: " + ", ".join(f"{n} {v:.3f}" for n, v in scores.items()))
    _, zoom, _, at_zoom = max(zoom_rows, key=lambda row: row[0])
    scale, n_fit = at_zoom.radius_scale_fit(base.radius_scale)
    print(f"radius_scale {scale:.4f} (median of {n_fit} matched instances, "
          f"decoded with {base.radius_scale:g})")
    def nll_grid(label: str, values: list[float], apply: Callable[[float], None]) -> list[tuple]:
        """(value, calibration, AUCs) for each value, set on the predictor by ``apply``."""
        rows = []
        for v in values:
            apply(v)
            shown = "off" if v < 0 else f"{v:g}"  # a negative value stands for 'off'
            result = run(f"{label} {shown}")
            cal, scores = result.calibration(), _score(result)
            rows.append((v, cal, scores))
            nll = "n/a" if cal["nll"] is None else f"{cal['nll']:.3f}"
            print(f"{label} {shown}: azimuth NLL {nll}, coverage_90 {cal['coverage_90']}, "
                  + ", ".join(f"{n} {a:.3f}" for n, a in scores.items()))
        return rows

    def lowest_nll(rows: list[tuple], default: float) -> float:
        scored = [row for row in rows if row[1]["nll"] is not None]
        return min(scored, key=lambda row: row[1]["nll"])[0] if scored else default

    def set_floor(f: float) -> None:
        predictor.decode_config = replace(base, hist_floor=f, radius_scale=scale)

    def set_power(p: float) -> None:
        predictor.zoom_config = replace(zoom, hist_power=p)

    predictor.zoom_config = zoom
    floor_rows = nll_grid("floor", floors, set_floor)
    floor = lowest_nll(floor_rows, base.hist_floor)
    set_floor(floor)
    power_rows = nll_grid("hist_power", powers, set_power) if zoom.enabled else []
    zoom = replace(zoom, hist_power=lowest_nll(power_rows, zoom.hist_power))
    predictor.zoom_config = zoom
    at_floor = predictor.decode_config

    def set_crossings(t: float) -> None:  # t: a temperature, or -1 for no crossings
        on = t > 0
        predictor.decode_config = replace(at_floor, use_crossings=on, crossing_temperature=t if on else 1.0)

    crossing_rows = nll_grid("crossings", [-1.0 if t is None else t for t in temperatures], set_crossings)
    scored = [row for row in crossing_rows if row[1]["nll"] is not None]
    # The lowest NLL; on a tie the lowest value, so no crossings (-1) wins, as for a network whose
    # crossings change nothing.
    crossing = min(scored, key=lambda row: (row[1]["nll"], row[0]))[0] if scored else -1.0
    set_crossings(crossing)
    refine_rows = []
    cached = _RefineCache(predictor)
    for w in refine_weights:
        cached.weight = w
        label = f"edge_refine {'off' if w is None else f'{w:g}'}"
        bar = lambda it, label=label: tqdm(it, desc=label, unit="img", disable=None, leave=False)  # noqa: E731
        scores = _score(evaluate(cached, dataset, max_images=args.max_images, progress=bar))
        refine_rows.append((w, scores))
        print(f"{label}: " + ", ".join(f"{n} {a:.3f}" for n, a in scores.items()))
    mean_auc = lambda row: sum(row[1].values()) / max(len(row[1]), 1)  # noqa: E731
    best_refine = max(refine_rows, key=mean_auc)[0] if refine_rows else None
    report = {
        "decode": {
            "hist_floor": floor,
            "radius_scale": round(scale, 5),
            **({"use_crossings": True, "crossing_temperature": crossing} if crossing > 0 else {}),
        },
        "zoom": (
            {**asdict(zoom), "zooms": list(zoom.zooms), "rolls": list(zoom.rolls)} if zoom.enabled else None
        ),
        "edge_refine": None if best_refine is None else {"enabled": True, "prior_weight": best_refine},
        "fit": {
            "weights": predictor.weights_name,
            "data": str(data),
            "images": at_zoom.images,
            "zoom": [
                {"zooms": list(z.zooms), "mirror": z.mirror, "rolls": list(z.rolls),
                 "max_radius_px": z.max_radius_px if z.enabled else None, "auc": s}
                for _, z, s, _ in zoom_rows
            ],
            "radius_scale_instances": n_fit,
            "floor": [
                {"hist_floor": f, "azimuth_nll": c["nll"], "coverage_90": c["coverage_90"], "auc": s}
                for f, c, s in floor_rows
            ],
            "hist_power": [
                {"hist_power": p, "azimuth_nll": c["nll"], "coverage_90": c["coverage_90"], "auc": s}
                for p, c, s in power_rows
            ],
            "crossings": [
                {"crossing_temperature": None if t < 0 else t, "azimuth_nll": c["nll"],
                 "coverage_90": c["coverage_90"], "auc": a}
                for t, c, a in crossing_rows
            ],
            "edge_refine": [{"prior_weight": w, "auc": s} for w, s in refine_rows],
        },
    }
    print(json.dumps({k: report[k] for k in ("decode", "zoom", "edge_refine")}))
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_suffix(out.suffix + ".tmp")
        tmp.write_text(json.dumps(report, indent=2) + "\n")
        os.replace(tmp, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
