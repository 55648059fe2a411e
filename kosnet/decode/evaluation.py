"""Evaluation of a network on a BOP dataset: ADD/ADI AUC per object, recall, azimuth calibration.

Detections are matched to ground truth per image and object, greedily by pixel distance between the
detected and the true projected centre (within half the true bounding-circle radius, at least 8 px).
An unmatched ground-truth instance counts as a failure (infinite error) in the AUCs and is not
recalled. Instances with ``visib_fract`` below ``min_visib_fract`` are not evaluated (BOP's rule).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from kosnet.decode.predictor import Predictor
from kosnet.errors import DataError, KosnetError
from kosnet.geometry import kos_from_pose
from kosnet.metrics import add, adi, auc, credible_set_contains, histogram_nll, rotation_error
from kosnet.objects import ObjectModel

__all__ = ["ObjectResult", "EvalResult", "evaluate", "kos_errors", "match_detections"]


BUDGET_KEYS = (
    "center_px",
    "north_px",
    "radius_pct",
    "elevation_deg",
    "azimuth_deg",
    "axis_deg",
    "translation_mm",
)
"""The entries of :func:`kos_errors`, in the order ``kosnet eval`` prints them."""


@dataclass
class ObjectResult:
    """Per-object errors (metres, inf = missed) and calibration samples.

    The calibration samples (objects without continuous symmetry, matched instances) are parallel
    lists: the detection's azimuth histogram, the true azimuth (radians) and the ground truth's
    finite-difference azimuth std (radians; NaN for spike-mode or unlabelled data), which says how
    ambiguous that view was (large when the mug's handle is hidden).
    """

    name: str
    symmetric: bool
    add_m: list[float] = field(default_factory=list)
    adi_m: list[float] = field(default_factory=list)
    rotation_deg: list[float] = field(default_factory=list)
    detected: int = 0
    azimuth_hists: list[np.ndarray] = field(default_factory=list)
    azimuth_true: list[float] = field(default_factory=list)
    azimuth_label_std: list[float] = field(default_factory=list)
    budget: dict[str, list[float]] = field(default_factory=dict)

    def add_budget(self, errors: dict[str, float]) -> None:
        """Record one matched instance's :func:`kos_errors`."""
        for key, value in errors.items():
            self.budget.setdefault(key, []).append(value)

    @property
    def metric(self) -> str:
        """The metric that suits the object: ``"adi"`` when it is symmetric, else ``"add"``."""
        return "adi" if self.symmetric else "add"

    def metric_auc(self) -> float:
        """The AUC in :attr:`metric` (0 when the data holds none of the object)."""
        errors = self.adi_m if self.symmetric else self.add_m
        return auc(errors) if errors else 0.0

    def summary(self) -> dict[str, Any]:
        """``{"auc_add", "auc_adi", "recall", "n"}``, the median rotation error of matched instances and
        ``error_budget``: the median of each :func:`kos_errors` entry over them."""
        n = len(self.add_m)
        rot = [r for r in self.rotation_deg if math.isfinite(r)]
        budget = {}
        for key in BUDGET_KEYS:
            finite = [v for v in self.budget.get(key, []) if math.isfinite(v)]
            budget[key] = float(np.median(finite)) if finite else None
        return {
            "auc_add": auc(self.add_m) if n else 0.0,
            "auc_adi": auc(self.adi_m) if n else 0.0,
            "recall": self.detected / n if n else 0.0,
            "n": n,
            "median_rotation_error_deg": float(np.median(rot)) if rot else None,
            "metric": self.metric,
            "error_budget": budget,
        }


@dataclass
class EvalResult:
    """What ``kosnet eval`` prints (``to_json``) and plots."""

    objects: dict[str, ObjectResult]
    images: int
    weights: str

    def calibration(self) -> dict[str, Any]:
        """Azimuth calibration over objects without continuous symmetry: 90% coverage and mean NLL."""
        # The samples are gathered only for objects without a continuous symmetry about z, the KOS
        # axis (BOP models are aligned to it on loading): discrete ones such as the box count, their
        # azimuth being defined up to the symmetry, which the histogram can hold.
        hists = [h for r in self.objects.values() for h in r.azimuth_hists]
        truth = [a for r in self.objects.values() for a in r.azimuth_true]
        if not hists:
            return {"coverage_90": None, "nll": None, "n": 0}
        H = np.stack(hists)
        n = H.shape[1]
        bins = np.floor(np.mod(truth, 2 * math.pi) / (2 * math.pi / n)).astype(int) % n
        contains = credible_set_contains(H, bins, 0.9)
        nll = histogram_nll(H, n, np.asarray(truth), True, 0.0, 2 * math.pi)
        return {"coverage_90": float(np.mean(contains)), "nll": float(np.mean(nll)), "n": len(hists)}

    def radius_scale_fit(self, current: float = 1.0) -> tuple[float, int]:
        """The :attr:`DecodeConfig.radius_scale` that would make the median decoded radius of the matched
        instances (all objects together) equal the true one: ``current / (1 + median radius_pct / 100)``.

        Args:
            current: the ``radius_scale`` the evaluated predictor decoded with.

        Returns:
            (scale, number of matched instances it rests on).

        Raises:
            KosnetError: no matched instance to fit on.
        """
        pct = [v for r in self.objects.values() for v in r.budget.get("radius_pct", []) if math.isfinite(v)]
        if not pct:
            raise KosnetError("radius_scale: no matched detection to fit on", field="radius_scale")
        return float(current) / (1.0 + float(np.median(pct)) / 100.0), len(pct)

    def to_json(self) -> dict[str, Any]:
        return {
            "objects": {name: r.summary() for name, r in self.objects.items()},
            "calibration": self.calibration(),
            "images": self.images,
            "weights": self.weights,
        }


def kos_errors(
    det: Any, truth_kos: Any, cam_from_obj: np.ndarray, camera: Any, obj: ObjectModel
) -> dict[str, float]:
    """Where a matched detection's error comes from, in the KOS terms (DESIGN section 4).

    Returns:
        ``center_px``, ``north_px`` (NaN without a north point), ``radius_pct`` (signed, detected over
        true minus 1, in %), ``elevation_deg``, ``azimuth_deg`` (of the MAP pose; NaN for an object with
        continuous symmetry about z), ``axis_deg`` (angle between the true and the estimated object z
        axes) and ``translation_mm``.
    """
    est = kos_from_pose(det.cam_from_object, camera, obj)
    R_est, R_gt = np.asarray(det.cam_from_object)[:3, :3], np.asarray(cam_from_obj)[:3, :3]
    d_az = (est.azimuth - truth_kos.azimuth + math.pi) % (2 * math.pi) - math.pi
    north = (
        float(np.linalg.norm(np.asarray(det.north_px) - np.asarray(truth_kos.north_px)))
        if det.north_px is not None
        else math.nan
    )
    return {
        "center_px": float(np.linalg.norm(np.asarray(det.center_px) - np.asarray(truth_kos.center_px))),
        "north_px": north,
        "radius_pct": 100.0 * (float(det.radius_px) / float(truth_kos.radius_px) - 1.0),
        "elevation_deg": math.degrees(abs(est.elevation - truth_kos.elevation)),
        "azimuth_deg": math.nan if obj.symmetry.is_continuous_z else math.degrees(abs(d_az)),
        "axis_deg": math.degrees(math.acos(float(np.clip(R_est[:, 2] @ R_gt[:, 2], -1.0, 1.0)))),
        "translation_mm": 1e3
        * float(np.linalg.norm(np.asarray(det.cam_from_object)[:3, 3] - np.asarray(cam_from_obj)[:3, 3])),
    }


def match_detections(detections: list[Any], truths: list[tuple[Any, np.ndarray, float]]) -> dict[int, Any]:
    """Greedy centre-distance matching: truth index -> detection (each used at most once).

    Args:
        detections: objects with ``center_px`` and ``score``.
        truths: (instance, true centre (2,), true radius px) per ground-truth instance.
    """
    pairs = []
    for i, (_, c_true, r_true) in enumerate(truths):
        gate = max(0.5 * r_true, 8.0)
        for j, det in enumerate(detections):
            d = float(np.linalg.norm(np.asarray(det.center_px) - c_true))
            if d <= gate:
                pairs.append((d, i, j))
    pairs.sort()
    used_t, used_d, out = set(), set(), {}
    for _, i, j in pairs:
        if i in used_t or j in used_d:
            continue
        used_t.add(i)
        used_d.add(j)
        out[i] = detections[j]
    return out


def evaluate(
    predictor: Predictor,
    dataset: Any,
    *,
    min_visib_fract: float = 0.1,
    max_images: int | None = None,
    points_per_object: int = 1000,
    progress: Callable[[Iterable[Any]], Iterable[Any]] | None = None,
    on_image: Callable[[Any, Any], None] | None = None,
) -> EvalResult:
    """Run ``predictor`` over a :class:`kosnet.data.bop.BopDataset` and collect errors.

    Args:
        predictor: the network.
        dataset: a BOP dataset (iterable of ``ImageRecord``).
        min_visib_fract: skip ground truth less visible than this.
        max_images: evaluate at most this many images.
        points_per_object: surface samples for ADD / ADI.
        progress: wraps the image iterator (a tqdm bar in the CLI).
        on_image: called with (record, prediction) for each image (plots, logging).
    """
    names = {o.name for o in predictor.objects}
    data_names = getattr(getattr(dataset, "models", None), "names", None)
    if data_names is not None and not names & set(data_names.values()):
        raise DataError(
            f"objects: the network ({predictor.weights_name}) knows {', '.join(sorted(names))} and the "
            f"dataset has {', '.join(sorted(data_names.values())) or 'no objects'}: nothing to evaluate",
            field="objects",
        )
    results: dict[str, ObjectResult] = {}
    points: dict[str, np.ndarray] = {}
    models: dict[str, ObjectModel] = {o.name: o for o in predictor.objects}
    records = (
        list(dataset) if max_images is None else [dataset[i] for i in range(min(max_images, len(dataset)))]
    )
    it = progress(records) if progress else records
    count = 0
    for rec in it:
        count += 1
        rgb = rec.load_rgb()
        try:
            pred = predictor.predict(rgb, rec.camera)
        except KosnetError as err:  # say which of the dataset's images
            raise type(err)(f"{rec.rgb_path}: {err}", field=err.field) from None
        if on_image is not None:
            on_image(rec, pred)
        by_name: dict[str, list[Any]] = {}
        for inst in rec.instances:
            if inst.name not in names:
                continue
            if inst.visib_fract is not None and inst.visib_fract < min_visib_fract:
                continue
            by_name.setdefault(inst.name, []).append(inst)
        for name, insts in by_name.items():
            obj = models[name]
            res = results.setdefault(name, ObjectResult(name, obj.symmetry.is_symmetric))
            pts = points.setdefault(name, obj.points(points_per_object))
            truths = []
            for inst in insts:
                kos = inst.kos if inst.kos is not None else kos_from_pose(inst.cam_from_obj, rec.camera, obj)
                truths.append((inst, np.asarray(kos.center_px), float(kos.radius_px), kos))
            dets = [d for d in pred.view.detections if d.object == name and d.cam_from_object is not None]
            matches = match_detections(dets, [t[:3] for t in truths])
            for i, (inst, _, _, kos) in enumerate(truths):
                det = matches.get(i)
                if det is None:
                    res.add_m.append(math.inf)
                    res.adi_m.append(math.inf)
                    res.rotation_deg.append(math.inf)
                    continue
                res.detected += 1
                res.add_m.append(add(det.cam_from_object, inst.cam_from_obj, pts))
                res.adi_m.append(adi(det.cam_from_object, inst.cam_from_obj, pts))
                res.rotation_deg.append(
                    math.degrees(
                        rotation_error(det.cam_from_object[:3, :3], inst.cam_from_obj[:3, :3], obj.symmetry)
                    )
                )
                res.add_budget(kos_errors(det, kos, inst.cam_from_obj, rec.camera, obj))
                if not obj.symmetry.is_continuous_z:
                    res.azimuth_hists.append(np.asarray(det.azimuth_hist, dtype=np.float64))
                    res.azimuth_true.append(float(kos.azimuth))
                    fd = inst.angle_stds if inst.uncertainty == "fd" else None
                    res.azimuth_label_std.append(float(fd["azimuth"]) if fd else math.nan)
    return EvalResult(results, count, predictor.weights_name)


def write_plots(result: EvalResult, out_dir: str | Path) -> list[Path]:
    """Precision against ADD (and ADI) threshold per object (paper Fig. 4) as PNGs."""
    from kosnet.metrics.plots import plot_accuracy_curves

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for metric in ("add", "adi"):
        errors = {n: getattr(r, f"{metric}_m") for n, r in result.objects.items() if r.add_m}
        if errors:
            p = out / f"accuracy_{metric}.png"
            plot_accuracy_curves(errors, p, metric=metric.upper())
            paths.append(p)
    return paths
