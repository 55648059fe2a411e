"""The Predictor: weights -> network -> kos-detections/1, and its errors on bad input."""

import numpy as np
import pytest

from kosnet.decode.predictor import Predictor, resolve_weights, validate_image
from kosnet.errors import DataError, WeightsError
from kosnet.schema import parse_detections
from tests.helpers import default_camera


@pytest.fixture(scope="module")
def random_weights(tmp_path_factory):
    import torch

    from kosnet.model import build
    from kosnet.model.weights import save_weights

    torch.manual_seed(0)
    model = build("kosnet-kp2", "small", ("mug", "plate"))
    path = tmp_path_factory.mktemp("w") / "random.safetensors"
    save_weights(model, path, input_size=(64, 64), train_command="test", data_seeds=[0])
    return path


def test_prediction_is_a_valid_document(random_weights):
    predictor = Predictor(random_weights, precision="fp32")
    cam = default_camera(96, 80, 90.0)
    image = np.random.default_rng(0).integers(0, 255, (80, 96, 3), dtype=np.uint8)
    pred = predictor.predict(image, cam)
    doc = pred.view.to_json()
    view = parse_detections(doc)
    assert view.camera == cam
    assert pred.maps["azimuth"].shape == (144, 8, 8)
    assert pred.input_camera.width == 64
    for det in view.detections:
        assert det.object in ("mug", "plate")
        assert det.azimuth_hist.shape == (72,)


def test_the_shipped_network_finds_a_rendered_mug_and_its_document_round_trips():
    from kosnet.demo import DemoConfig, demo_views
    from kosnet.metrics import add
    from kosnet.objects import load_object

    mug = load_object("mug")
    _, views = demo_views(DemoConfig(width=160, height=160, distractors=0), mug)
    view = views[0]  # the demo's first camera sees the whole mug
    pts = mug.points(500)
    predictor = Predictor("kosnet-kp7-small", precision="fp32")
    pred = predictor.predict(view.rgb, view.camera, objects=["mug"])
    by_name = predictor.predict(view.rgb, view.camera, objects="mug")  # one name, not its letters
    assert [d.object for d in by_name.view.detections] == [d.object for d in pred.view.detections]
    parsed = parse_detections(pred.view.to_json())
    assert parsed.camera == view.camera and len(parsed.detections) >= 1
    best = min(parsed.detections, key=lambda d: add(d.cam_from_object, view.cam_from_obj, pts))
    assert best.object == "mug" and np.all(np.isfinite(best.cam_from_object))
    assert add(best.cam_from_object, view.cam_from_obj, pts) < 0.02  # within 2 cm (ADD)
    for hist in (best.azimuth_hist, best.elevation_hist, best.inplane_x_hist):
        assert np.all(hist >= 0) and hist.sum() == pytest.approx(1.0, abs=1e-6)
    assert np.all(np.linalg.eigvalsh(best.pose_covariance) > 0)


def test_bad_images_and_weights_are_rejected(random_weights, tmp_path):
    cam = default_camera(96, 80, 90.0)
    with pytest.raises(DataError, match="uint8"):
        validate_image(np.zeros((80, 96, 3), np.float32), cam)
    with pytest.raises(DataError, match="shape"):
        validate_image(np.zeros((80, 96), np.uint8), cam)
    with pytest.raises(DataError, match="96x80"):
        validate_image(np.zeros((50, 50, 3), np.uint8), cam)
    with pytest.raises(WeightsError, match="neither a shipped name"):
        resolve_weights(tmp_path / "nothing.safetensors")
    broken = tmp_path / "broken.safetensors"
    broken.write_bytes(random_weights.read_bytes()[:1000])
    broken.with_suffix(".json").write_text(random_weights.with_suffix(".json").read_text())
    with pytest.raises(WeightsError, match="sha256"):
        Predictor(broken)
    predictor = Predictor(random_weights)
    with pytest.raises(WeightsError, match="object"):
        predictor.object_model("teapot")


def test_decode_switches_reach_the_pose_in_the_original_camera():
    """DecodeConfig(use_north_arm=False) must hold through to_original_camera, which recomputes the pose."""
    import math

    from kosnet.decode import DecodeConfig, decode_kosnet, to_original_camera
    from kosnet.objects import load_object
    from tests.decode.test_decode import CAM, mug_pose, oracle_maps

    mug = load_object("mug")
    stds = {"elevation": math.radians(30), "azimuth": math.radians(4), "inplane_x": math.radians(4)}
    maps, objs = oracle_maps([(mug, mug_pose(elevation_deg=50, distance=0.3, shift=(0.01, 0.0)))], 2, stds)
    maps["elevation"] = np.roll(maps["elevation"], -2, axis=0)
    poses = []
    for arm in (True, False):
        (det,) = decode_kosnet(maps, objs, CAM, DecodeConfig(use_north_arm=arm))
        back = to_original_camera(det, 1.0, (0, 0), CAM, mug, north_arm=arm)
        np.testing.assert_allclose(back.cam_from_object, det.cam_from_object, atol=1e-9)
        poses.append(back.cam_from_object)
    assert np.abs(poses[0] - poses[1]).max() > 0.05


def with_sidecar_entry(src, tmp_path, key, settings):
    """A copy of the weights ``src`` whose sidecar has ``settings`` under ``key``."""
    import json
    import shutil

    dst = tmp_path / "calibrated.safetensors"
    shutil.copy(src, dst)
    meta = json.loads(src.with_suffix(".json").read_text())
    meta[key] = settings
    dst.with_suffix(".json").write_text(json.dumps(meta))
    return dst


def _with_sidecar_decode(src, tmp_path, settings):
    return with_sidecar_entry(src, tmp_path, "decode", settings)


def test_sidecar_decode_settings_are_the_defaults_and_an_explicit_config_wins(random_weights, tmp_path):
    from kosnet.decode.kos import DecodeConfig

    path = _with_sidecar_decode(random_weights, tmp_path, {"hist_floor": 0.01, "use_north_arm": False})
    config = Predictor(path).decode_config
    assert config.hist_floor == 0.01 and config.use_north_arm is False
    assert config.center_threshold == DecodeConfig().center_threshold  # the others stay defaults
    assert Predictor(path, decode=DecodeConfig()).decode_config.hist_floor == DecodeConfig().hist_floor
    assert Predictor(random_weights).decode_config == DecodeConfig()


@pytest.mark.parametrize(
    ("settings", "field"),
    [
        ({"no_such_setting": 1.0}, "decode.no_such_setting"),
        ({"stride": 4}, "decode.stride"),
        ({"hist_floor": "a lot"}, "decode.hist_floor"),
        ({"hist_floor": -1.0}, "decode.hist_floor"),
        ({"use_north_arm": 1}, "decode.use_north_arm"),
        ({"radius_scale": 0.0}, "decode.radius_scale"),
        ({"crossing_temperature": 2.0}, "decode.crossing_temperature"),
        ({"use_crossings": True, "crossing_temperature": "warm"}, "decode.crossing_temperature"),
        ([0.01], "decode"),
    ],
)
def test_bad_sidecar_decode_settings_name_the_field(random_weights, tmp_path, settings, field):
    path = _with_sidecar_decode(random_weights, tmp_path, settings)
    with pytest.raises(WeightsError) as err:
        Predictor(path)
    assert err.value.field == field


def _kp7_sidecar():
    import json

    return json.loads(resolve_weights("kosnet-kp7-small").with_suffix(".json").read_text())


def test_shipped_kp7_network_carries_its_validation_fitted_histogram_floor():
    floors = _kp7_sidecar()["decode_fit"]["floor"]
    best = min(floors, key=lambda row: row["azimuth_nll"])
    assert Predictor("kosnet-kp7-small").decode_config.hist_floor == best["hist_floor"]
    assert len(floors) >= 3


def test_shipped_kp7_network_carries_its_validation_fitted_crossing_temperature():
    grid = _kp7_sidecar()["decode_fit"]["crossings"]
    best = min(grid, key=lambda row: row["azimuth_nll"])
    config = Predictor("kosnet-kp7-small").decode_config
    assert best["crossing_temperature"] is not None  # the crossings won over none
    assert config.use_crossings and config.crossing_temperature == best["crossing_temperature"]
    assert None in {row["crossing_temperature"] for row in grid} and len(grid) >= 4


def test_shipped_kp7_network_carries_its_validation_fitted_radius_scale():
    meta = _kp7_sidecar()
    scale = Predictor("kosnet-kp7-small").decode_config.radius_scale
    assert scale == meta["decode"]["radius_scale"] and 0.9 < scale < 1.1
    assert meta["decode_fit"]["radius_scale_instances"] >= 100


def test_shipped_kp7_network_carries_the_second_looks_that_won_on_validation():
    from kosnet.decode.zoom import ZoomConfig

    meta = _kp7_sidecar()
    grid = meta["decode_fit"]["zoom"]
    best = max(grid, key=lambda row: sum(row["auc"].values()) / len(row["auc"]))
    powers = meta["decode_fit"]["hist_power"]
    power = min(powers, key=lambda row: row["azimuth_nll"])["hist_power"]
    assert best["zooms"] and meta["zoom"] == {
        "zooms": best["zooms"],
        "max_radius_px": best["max_radius_px"],
        "hist_power": power,
        "mirror": best.get("mirror", False),
    }
    assert Predictor("kosnet-kp7-small").zoom_config == ZoomConfig(**meta["zoom"])
    assert not Predictor("kosnet-small").zoom_config.enabled  # it did not help the KP2 network


def test_bf16_where_it_is_emulated_warns(random_weights, monkeypatch, caplog):
    import logging

    from kosnet.model import precision as precision_mod

    monkeypatch.setattr(precision_mod, "native_bf16", lambda device: False)
    with caplog.at_level(logging.WARNING, logger="kosnet.model.precision"):
        Predictor(random_weights, precision="fp32")
        assert not caplog.records
        predictor = Predictor(random_weights, precision="bf16")
    assert predictor.precision == "bf16" and "emulated" in caplog.text
