"""The error budget of a matched detection (kosnet.decode.evaluation.kos_errors) on known perturbations."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from kosnet.decode.evaluation import kos_errors
from kosnet.geometry import kos_from_pose
from kosnet.objects import load_object
from tests.decode.test_decode import CAM, mug_pose


def _det(T):
    k = kos_from_pose(T, CAM, load_object("mug"))
    return SimpleNamespace(
        center_px=k.center_px, north_px=k.north_px, radius_px=k.radius_px, cam_from_object=T
    )


def _rot_z(angle):
    c, s = math.cos(angle), math.sin(angle)
    R = np.eye(4)
    R[:2, :2] = [[c, -s], [s, c]]
    return R


def test_a_turn_about_the_object_axis_is_pure_azimuth():
    mug = load_object("mug")
    T = mug_pose(azimuth_deg=40.0, elevation_deg=25.0)
    e = kos_errors(_det(T @ _rot_z(math.radians(10.0))), kos_from_pose(T, CAM, mug), T, CAM, mug)
    assert e["azimuth_deg"] == pytest.approx(10.0, abs=1e-6)
    assert e["elevation_deg"] == pytest.approx(0.0, abs=1e-6) and e["axis_deg"] == pytest.approx(
        0.0, abs=1e-5
    )
    assert e["center_px"] == pytest.approx(0.0, abs=1e-9) and e["translation_mm"] == pytest.approx(
        0.0, abs=1e-9
    )
    assert e["north_px"] == pytest.approx(0.0, abs=1e-6) and e["radius_pct"] == pytest.approx(0.0, abs=1e-9)


def test_distance_and_a_missing_north_point():
    mug = load_object("mug")
    T = mug_pose()
    far = T.copy()
    far[:3, 3] *= 1.1  # 10% further along the ray: the radius shrinks by about 1/1.1
    det = _det(far)
    det.north_px = None
    e = kos_errors(det, kos_from_pose(T, CAM, mug), T, CAM, mug)
    assert e["radius_pct"] == pytest.approx(
        100 * (kos_from_pose(far, CAM, mug).radius_px / kos_from_pose(T, CAM, mug).radius_px - 1)
    )
    assert -10.0 < e["radius_pct"] < -8.0 and math.isnan(e["north_px"])
    assert e["translation_mm"] == pytest.approx(100 * np.linalg.norm(T[:3, 3]), rel=1e-9)


def test_symmetric_objects_have_no_azimuth_error():
    plate = load_object("plate")
    T = mug_pose()
    k = kos_from_pose(T, CAM, plate)
    det = SimpleNamespace(
        center_px=k.center_px, north_px=k.north_px, radius_px=k.radius_px, cam_from_object=T @ _rot_z(1.0)
    )
    e = kos_errors(det, k, T, CAM, plate)
    assert math.isnan(e["azimuth_deg"]) and e["axis_deg"] == pytest.approx(0.0, abs=1e-5)


def test_radius_scale_fit_is_the_median_ratio_over_all_objects():
    from kosnet.decode.evaluation import EvalResult, ObjectResult
    from kosnet.errors import KosnetError

    mug, plate = ObjectResult("mug", False), ObjectResult("plate", True)
    for pct in (2.0, 4.0, math.nan):
        mug.add_budget({"radius_pct": pct})
    plate.add_budget({"radius_pct": 1.0})
    result = EvalResult({"mug": mug, "plate": plate}, images=3, weights="w")
    scale, n = result.radius_scale_fit()
    assert n == 3 and scale == pytest.approx(1 / 1.02)  # median of 1, 2, 4 (NaN dropped)
    assert result.radius_scale_fit(current=0.9)[0] == pytest.approx(0.9 / 1.02)
    with pytest.raises(KosnetError) as err:
        EvalResult({"mug": ObjectResult("mug", False)}, images=0, weights="w").radius_scale_fit()
    assert err.value.field == "radius_scale"


def test_metric_auc_is_adi_for_a_symmetric_object_and_add_otherwise():
    from kosnet.decode.evaluation import ObjectResult

    mug, plate = ObjectResult("mug", False), ObjectResult("plate", True)
    for obj in (mug, plate):
        obj.add_m, obj.adi_m = [0.08, float("inf")], [0.01, 0.02]
    assert (mug.metric, plate.metric) == ("add", "adi")
    assert mug.metric_auc() == mug.summary()["auc_add"] and plate.metric_auc() == plate.summary()["auc_adi"]
    assert plate.metric_auc() > mug.metric_auc() > 0.0
    assert ObjectResult("box", False).metric_auc() == 0.0


def _render(out, name):
    from kosnet.data.generator import RenderConfig, render_dataset

    config = RenderConfig(
        out=out, objects=(name,), scenes=1, images_per_scene=1, resolution=(64, 64), uncertainty="spike"
    )
    render_dataset(config, in_process=True, progress=False)
    return out


def test_a_dataset_without_the_networks_objects_is_an_error_not_an_empty_report(tmp_path):
    from kosnet.data.bop import BopDataset
    from kosnet.decode.evaluation import evaluate
    from kosnet.decode.predictor import Predictor
    from kosnet.errors import DataError

    expected = r"^objects: the network \(kosnet-small\) knows mug, plate and the dataset has box: nothing"
    with pytest.raises(DataError, match=expected):
        evaluate(Predictor("kosnet-small"), BopDataset(_render(tmp_path / "box", "box")))


def test_an_image_that_does_not_fit_its_camera_is_named_by_its_path(tmp_path):
    import cv2

    from kosnet.data.bop import BopDataset
    from kosnet.decode.evaluation import evaluate
    from kosnet.decode.predictor import Predictor
    from kosnet.errors import DataError

    data = _render(tmp_path / "mug", "mug")
    rgb = next((data / "train").glob("*/rgb/*.png"))
    cv2.imwrite(str(rgb), np.zeros((48, 80, 3), np.uint8))
    with pytest.raises(DataError) as err:
        evaluate(Predictor("kosnet-small"), BopDataset(data))
    assert str(err.value).startswith(f"{rgb}: image: expected 64x64"), str(err.value)


def test_calibration_counts_objects_with_a_discrete_symmetry_and_only_the_samples_gathered():
    # The box (symmetric, but not about a continuous axis) has azimuth samples like the mug; a
    # continuous-symmetric plate gathers none. All gathered samples count (DESIGN: objects without
    # continuous symmetry).
    from kosnet.decode.evaluation import EvalResult, ObjectResult

    sharp = np.full(72, 1e-6)
    sharp[10] = 1.0
    sharp /= sharp.sum()
    box = ObjectResult("box", True, azimuth_hists=[sharp, sharp], azimuth_true=[math.radians(52.5)] * 2)
    mug = ObjectResult("mug", False, azimuth_hists=[sharp], azimuth_true=[math.radians(200.0)])
    cal = EvalResult({"box": box, "mug": mug, "plate": ObjectResult("plate", True)}, 3, "w").calibration()
    assert cal["n"] == 3
    assert cal["coverage_90"] == pytest.approx(2 / 3)  # bin 10 holds 52.5 deg, not 200 deg
