"""Accuracy against training images: checkpoints of one lineage, decoded alike, on validation data.

    python examples/learning_curve.py runs/data_val2 \\
        --point 243200=runs/kosnet_kp7/model.safetensors --point 1355200=kosnet-kp7-small \\
        --json curve.json --plot learning_curve.png

Each ``--point IMAGES=WEIGHTS`` is a network and the number of training images it has seen (its
sidecar's ``metrics.total_images`` for a shipped network; steps x batch size for a snapshot). Every
point is decoded with the same settings, whatever its sidecar says: the default decoder (floor 1e-6,
radius scale 1) and the looks of ``--zoom``, so that the curve shows the network and not its fit.
It prints and plots, per object, the AUC (ADD, or ADI for a symmetric object) and the recall, and
fits AUC = a + b log2(images) over the last ``--fit-last`` points: b is the gain per doubling of the
training images, and the images at which that line would cross each ``--target`` are printed as what
they are, an extrapolation.

With ``--json OUT`` the figures are written after every point, and a rerun with the same OUT keeps the
points already there whose weights (sha256), data (the sha256 of its ground truth, so a copy at
another path matches), looks and image count match: add a checkpoint to a curve without decoding
the others again. With no DATA it renders a tiny dataset (two images),
so that the script runs anywhere. Run it on validation data, not on the test set.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class CurvePoint:
    """One network on the curve: its training images and, per object, AUC and recall."""

    images: int
    weights: str
    sha256: str
    auc: dict[str, float]
    recall: dict[str, float]
    metric: dict[str, str]
    coverage_90: float | None
    nll: float | None


def parse_point(text: str) -> tuple[int, str]:
    """``"IMAGES=WEIGHTS"`` -> (images, weights); a ValueError names ``--point``."""
    images, sep, weights = text.partition("=")
    if not sep or not weights:
        raise ValueError(f"--point: expected IMAGES=WEIGHTS (e.g. 1227200=kosnet-kp7-small), got {text!r}")
    try:
        n = int(images)
    except ValueError:
        raise ValueError(f"--point: the training images must be an integer, got {images!r}") from None
    if n <= 0:
        raise ValueError(f"--point: the training images must be positive, got {n}")
    return n, weights


def parse_target(text: str) -> tuple[str, float]:
    """``"OBJECT=AUC"`` -> (object, auc in (0, 1]); a ValueError names ``--target``."""
    name, sep, value = text.partition("=")
    try:
        v = float(value) if sep else math.nan
    except ValueError:
        v = math.nan
    if not name or not (0.0 < v <= 1.0):
        raise ValueError(f"--target: expected OBJECT=AUC with AUC in (0, 1], e.g. mug=0.75, got {text!r}")
    return name, v


def log2_fit(images: list[int], values: list[float]) -> tuple[float, float] | None:
    """Least-squares a, b of value = a + b log2(images); None with fewer than two distinct counts."""
    x = np.log2(np.asarray(images, dtype=float))
    if len(x) < 2 or np.ptp(x) == 0.0:
        return None
    b, a = np.polyfit(x, np.asarray(values, dtype=float), 1)
    return float(a), float(b)


def crossing_images(fit: tuple[float, float], target: float) -> float | None:
    """Images at which value = a + b log2(images) reaches ``target`` (None when b <= 0)."""
    a, b = fit
    if b <= 0.0:
        return None
    return float(2.0 ** ((target - a) / b))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data", nargs="?", default=None, help="BOP dataset (default: render a tiny one)")
    parser.add_argument("--point", action="append", default=[], metavar="IMAGES=WEIGHTS",
                        help="a network and the training images it has seen (repeat, two or more)")
    parser.add_argument("--zoom", default="1.4,1.8,2.2,2.6",
                        help="the looks every point is decoded with (default 1.4,1.8,2.2,2.6; off for one)")
    parser.add_argument("--fit-last", type=int, default=4, help="points in the log2 fit (default 4)")
    parser.add_argument("--target", action="append", default=[], metavar="OBJECT=AUC",
                        help="a target AUC to draw and extrapolate to (repeat)")
    parser.add_argument("--max-images", type=int, default=None, help="evaluate at most this many images")
    parser.add_argument("--json", metavar="OUT", help="write (and resume from) the figures as JSON")
    parser.add_argument("--plot", metavar="PNG", help="draw the curve")
    args = parser.parse_args(argv)
    from kosnet.errors import KosnetError

    try:
        points = [parse_point(p) for p in args.point]
        targets = dict(parse_target(t) for t in args.target)
        if len(points) < 2:
            raise ValueError("--point: give two or more networks")
        if args.fit_last < 2:
            raise ValueError(f"--fit-last: at least 2, got {args.fit_last}")
        if args.max_images is not None and args.max_images < 1:
            raise ValueError(f"--max-images: at least 1, got {args.max_images}")
        return _run(args, points, targets)
    except (KosnetError, ValueError) as err:
        print(f"learning_curve: error: {err}", file=sys.stderr)
        return 2


def _evaluate(images: int, weights: str, sha: str, data: str, zoom, max_images: int | None) -> CurvePoint:
    from tqdm import tqdm

    from kosnet.data.bop import BopDataset
    from kosnet.decode.evaluation import evaluate
    from kosnet.decode.kos import DecodeConfig
    from kosnet.decode.predictor import Predictor
    from kosnet.decode.refine import EdgeRefineConfig

    predictor = Predictor(weights, decode=DecodeConfig(), zoom=zoom, edge_refine=EdgeRefineConfig())
    bar = lambda it: tqdm(it, desc=f"{images} images", unit="img", disable=None, leave=False)  # noqa: E731
    result = evaluate(predictor, BopDataset(data), max_images=max_images, progress=bar)
    auc, recall, metric = {}, {}, {}
    for name, obj in result.objects.items():
        if not obj.add_m:  # not in the data: no figure rather than a zero
            continue
        metric[name] = obj.metric
        auc[name] = obj.metric_auc()
        recall[name] = obj.detected / len(obj.add_m)
    cal = result.calibration()
    return CurvePoint(images, weights, sha, auc, recall, metric, cal.get("coverage_90"), cal.get("nll"))


def _run(args: argparse.Namespace, points: list[tuple[int, str]], targets: dict[str, float]) -> int:
    from kosnet.decode.predictor import resolve_weights
    from kosnet.decode.zoom import parse_zoom
    from kosnet.model.weights import read_weights_meta, sha256_file

    zoom = parse_zoom(args.zoom, field="zoom")
    if zoom is None:
        raise ValueError("--zoom: 'auto' would decode each point with its own sidecar's looks; "
                         "give magnifications such as 1.4,1.8 or off")
    data = args.data
    if data is None:
        from kosnet.data.generator import render_scratch_dataset
        objects = read_weights_meta(resolve_weights(points[0][1]))["objects"]
        data = render_scratch_dataset(list(objects), seed=777, prefix="kosnet_curve_")
    from kosnet.data.bop import BopDataset

    # The data are matched by their ground truth, not their path: a curve resumes on another machine.
    setting = {"data_sha256": BopDataset(data).ground_truth_sha256(), "zoom": args.zoom,
               "max_images": args.max_images}
    out = Path(args.json) if args.json else None
    kept: dict[tuple[int, str], CurvePoint] = {}
    if out is not None and out.exists():
        try:
            saved = json.loads(out.read_text())
        except json.JSONDecodeError as err:
            raise ValueError(f"--json: {out} is not JSON ({err}); give a new file") from None
        if saved.get("setting") == setting:
            kept = {(p["images"], p["sha256"]): CurvePoint(**p) for p in saved.get("points", [])}
    done: list[CurvePoint] = []
    for images, weights in sorted(points):
        sha = sha256_file(resolve_weights(weights))
        point = kept.get((images, sha))
        if point is None:
            point = _evaluate(images, weights, sha, data, zoom, args.max_images)
        done.append(point)
        cells = "  ".join(
            f"{n} {point.metric[n].upper()} {point.auc[n]:.3f} (recall {point.recall[n]:.3f})"
            for n in point.auc
        )
        print(f"{images:>9} images  {cells}  [{weights}]")
        if out is not None:
            _write(out, setting, str(data), done)
    fits = _report_fits(done, args.fit_last, targets)
    if out is not None:
        _write(out, setting, str(data), done, fits)
    if args.plot:
        _plot(done, fits, targets, Path(args.plot), args.fit_last)
        print(f"wrote {args.plot}")
    return 0


def _report_fits(done: list[CurvePoint], fit_last: int, targets: dict[str, float]) -> dict[str, dict]:
    fits: dict[str, dict] = {}
    tail = done[-fit_last:]
    for name in done[-1].auc:
        rows = [p for p in tail if name in p.auc]
        fit = log2_fit([p.images for p in rows], [p.auc[name] for p in rows])
        if fit is None:
            continue
        entry: dict = {"a": fit[0], "per_doubling": fit[1], "points": len(rows)}
        line = f"{name}: {fit[1]:+.3f} AUC per doubling of the training images (last {len(rows)} points)"
        if name in targets:
            cross = crossing_images(fit, targets[name])
            entry["target"] = targets[name]
            entry["extrapolated_images"] = cross
            line += (f"; the line reaches {targets[name]:.2f} at about {cross:.3g} images (an extrapolation)"
                     if cross is not None else f"; the line does not rise to {targets[name]:.2f}")
        fits[name] = entry
        print(line)
    return fits


def _write(out: Path, setting: dict, data: str, done: list[CurvePoint], fits: dict | None = None) -> None:
    out.parent.mkdir(parents=True, exist_ok=True)
    doc = {"setting": setting, "data": data, "points": [asdict(p) for p in done]}
    if fits is not None:
        doc["fits"] = fits
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text(json.dumps(doc, indent=2) + "\n")
    tmp.replace(out)


def _plot(done: list[CurvePoint], fits: dict, targets: dict[str, float], path: Path, fit_last: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    x_max = max(p.images for p in done)
    for i, name in enumerate(done[-1].auc):
        color = f"C{i}"
        rows = [p for p in done if name in p.auc]
        x = [p.images for p in rows]
        ax.plot(x, [p.auc[name] for p in rows], "o-", color=color,
                label=f"{name} {rows[-1].metric[name].upper()} AUC")
        if name in fits:
            a, b = fits[name]["a"], fits[name]["per_doubling"]
            xs = np.geomspace(x[-min(fit_last, len(x))], x_max * 4, 50)
            ax.plot(xs, a + b * np.log2(xs), ":", color=color, label=f"{name}: {b:+.3f} per doubling (fit)")
        if name in targets:
            ax.axhline(targets[name], color=color, lw=0.8, ls="--")
    ax.set_xscale("log")
    ticks = [t for t in (1e5, 2e5, 5e5, 1e6, 2e6, 5e6, 1e7, 2e7) if t <= x_max * 4]
    ax.set_xticks(ticks, [f"{t / 1e6:g}M" if t >= 1e6 else f"{t / 1e3:g}k" for t in ticks])
    ax.minorticks_off()
    ax.set_xlabel("training images seen")
    ax.set_ylabel("AUC (validation)")
    ax.set_ylim(0.0, 1.0)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    ax.set_title("one lineage of checkpoints, decoded alike")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    tmp.replace(path)


if __name__ == "__main__":
    raise SystemExit(main())
