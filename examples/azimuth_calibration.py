"""Azimuth calibration of KOSNet networks on a held-out set, split by how ambiguous each view was.

The calibration half of the paper's Fig. 6 experiment: are the azimuth histograms of a network trained
on finite-difference labels better calibrated than those of its twin trained on spike labels?

    python examples/azimuth_calibration.py runs/data_test \\
        --weights runs/twin_fd.safetensors,runs/twin_spike.safetensors --out docs/images

For each network, over the held-out mugs it detects (objects without continuous symmetry):

- the coverage curve: the share of mugs whose true azimuth lies in the predicted histogram's
  ``p`` credible set, for ``p`` = 0.1 ... 0.99 (on the diagonal when calibrated, below it when
  overconfident; the sets are whole 5-degree bins holding at least ``p`` of the mass, so a
  calibrated histogram with a 15-degree spread covers 0.59 at ``p`` = 0.5);
- the mean negative log-density of the truth (nats/rad), the median error of the histogram's
  mode (its highest bin's centre, degrees) and the median standard deviation of the histogram;

each over all mugs and split by the ground truth's own finite-difference azimuth std: "clear" views
(at most ``--ambiguous-deg``, default 10 deg: the handle is in view) and "ambiguous" ones (the handle
hidden or nearly so). Writes ``azimuth_calibration.png`` and ``azimuth_calibration.json``. The test
set must carry FD labels (``kosnet render`` without ``--uncertainty spike``) for the split.

Decoding uses each network's sidecar settings; ``--hist-floor`` overrides its histogram floor (for
example ``1e-6``, the decoder's default, to see a shipped network's raw histograms).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

LEVELS = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 0.99)
GROUPS = ("all", "clear", "ambiguous")


def _label(weights: str) -> str:
    return Path(weights).stem if weights.endswith(".safetensors") else weights


def calibration_groups(
    hists: np.ndarray, truth_rad: np.ndarray, label_std_rad: np.ndarray, ambiguous_rad: float
) -> dict[str, dict]:
    """Coverage curve, NLL and median error of azimuth histograms, over all samples and per group.

    Args:
        hists: (M, n) azimuth histograms over [0, 2 pi).
        truth_rad: (M,) true azimuths.
        label_std_rad: (M,) FD label stds (NaN: unlabelled, counted in "all" only).
        ambiguous_rad: views whose label std exceeds this are "ambiguous", the others "clear".
    """
    from kosnet.decode.kos import histogram_mean_std
    from kosnet.geometry.bins import circular_bins
    from kosnet.metrics.calibration import coverage_curve, histogram_nll

    n = hists.shape[1] if hists.size else 72
    grid = circular_bins(n)
    bins = grid.index(truth_rad)
    masks = {
        "all": np.ones(len(truth_rad), dtype=bool),
        "clear": label_std_rad <= ambiguous_rad,
        "ambiguous": label_std_rad > ambiguous_rad,
    }
    out: dict[str, dict] = {}
    for group, mask in masks.items():
        if not mask.any():
            out[group] = {
                "n": 0,
                "coverage": None,
                "nll": None,
                "median_error_deg": None,
                "median_std_deg": None,
            }
            continue
        H = hists[mask]
        stds = np.array([histogram_mean_std(h, True, 0.0, 2 * math.pi)[1] for h in H])
        err = np.abs(grid.delta(grid.centers[np.argmax(H, axis=1)], truth_rad[mask]))
        nll = histogram_nll(H, n, truth_rad[mask], True, 0.0, 2 * math.pi)
        out[group] = {
            "n": int(mask.sum()),
            "coverage": dict(
                zip((str(lv) for lv in LEVELS), coverage_curve(H, bins[mask], LEVELS).tolist(), strict=True)
            ),
            "nll": float(np.mean(nll)),
            "median_error_deg": float(np.degrees(np.median(err))),
            "median_std_deg": float(np.degrees(np.median(stds))),
        }
    return out


def plot(results: dict[str, dict], out: Path, ambiguous_deg: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(12, 4.2), sharey=True)
    titles = {
        "all": "all detected mugs",
        "clear": f"clear views (label std <= {ambiguous_deg:g} deg)",
        "ambiguous": f"ambiguous views (label std > {ambiguous_deg:g} deg)",
    }
    for ax, group in zip(axes, GROUPS, strict=True):
        ax.plot([0, 1], [0, 1], ":", color="0.5", lw=1, label="calibrated")
        for i, (name, doc) in enumerate(results.items()):
            g = doc["groups"][group]
            if not g["n"]:
                continue
            ax.plot(
                LEVELS,
                [g["coverage"][str(lv)] for lv in LEVELS],
                "o-",
                ms=3,
                color=f"C{i}",
                label=f"{_label(name)} (n={g['n']}, nll {g['nll']:.2f})",
            )
        ax.set_title(titles[group], fontsize=10)
        ax.set_xlabel("credible level")
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, loc="upper left")
    axes[0].set_ylabel("share of true azimuths inside")
    fig.suptitle("Azimuth credible-set coverage on held-out images (mug)", fontsize=11)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110, bbox_inches="tight")
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "data", help="BOP test dataset with FD labels, rendered with seeds never used in training"
    )
    parser.add_argument("--weights", required=True, help="comma-separated KOSNet weights to compare")
    parser.add_argument("--out", type=Path, default=Path("calibration"), help="folder for the PNG and JSON")
    parser.add_argument("--ambiguous-deg", type=float, default=10.0, help="label std that splits clear views")
    parser.add_argument(
        "--hist-floor", type=float, default=None, help="override the decoder's histogram floor"
    )
    parser.add_argument("--max-images", type=int, default=None)
    args = parser.parse_args(argv)
    from kosnet.errors import KosnetError

    try:
        return _run(args, parser)
    except KosnetError as err:
        print(f"azimuth_calibration: error: {err}", file=sys.stderr)
        return 2


def _run(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    if not args.ambiguous_deg > 0:
        parser.error(f"--ambiguous-deg: expected a positive number of degrees, found {args.ambiguous_deg}")
    if args.hist_floor is not None and not args.hist_floor > 0:
        parser.error(f"--hist-floor: expected a positive number, found {args.hist_floor}")

    from tqdm import tqdm

    from kosnet.data.bop import BopDataset
    from kosnet.decode.evaluation import evaluate
    from kosnet.decode.predictor import Predictor

    dataset = BopDataset(args.data)
    results: dict[str, dict] = {}
    for weights in [w for w in args.weights.split(",") if w]:
        predictor = Predictor(weights)
        if predictor.arch == "dope":
            parser.error(f"--weights: {weights} is a DOPE network, which has no azimuth histograms")
        if args.hist_floor is not None:
            predictor.decode_config = replace(predictor.decode_config, hist_floor=args.hist_floor)
        res = evaluate(
            predictor,
            dataset,
            max_images=args.max_images,
            progress=lambda it, w=weights: tqdm(it, desc=Path(w).stem, unit="img", disable=None),
        )
        hists, truth, label_std = [], [], []
        for r in res.objects.values():
            if r.symmetric:
                continue
            hists += r.azimuth_hists
            truth += r.azimuth_true
            label_std += r.azimuth_label_std
        H = np.stack(hists) if hists else np.zeros((0, 72))
        groups = calibration_groups(
            H, np.asarray(truth), np.asarray(label_std, dtype=np.float64), math.radians(args.ambiguous_deg)
        )
        results[weights] = {
            "hist_floor": predictor.decode_config.hist_floor,
            "images": res.images,
            "groups": groups,
        }
        for group in GROUPS:
            g = groups[group]
            if not g["n"]:
                print(f"{_label(weights)} {group:9s}: no samples")
                continue
            print(
                f"{_label(weights)} {group:9s}: n={g['n']:3d} coverage_90 {g['coverage']['0.9']:.3f} "
                f"coverage_50 {g['coverage']['0.5']:.3f} nll {g['nll']:.2f} nats/rad "
                f"error {g['median_error_deg']:.1f} deg, histogram std {g['median_std_deg']:.1f} deg"
            )
    args.out.mkdir(parents=True, exist_ok=True)
    plot(results, args.out / "azimuth_calibration.png", args.ambiguous_deg)
    tmp = args.out / "azimuth_calibration.json.tmp"
    tmp.write_text(json.dumps(results, indent=2) + "\n")
    tmp.replace(args.out / "azimuth_calibration.json")
    print(f"wrote {args.out / 'azimuth_calibration.png'} and azimuth_calibration.json")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
