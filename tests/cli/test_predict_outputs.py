"""`kosnet predict`: its outputs are checked before any work, and bad inputs are named right."""

import json
import shutil

import cv2
import numpy as np
import pytest

from kosnet.cli.main import main
from kosnet.decode.predictor import resolve_weights
from kosnet.errors import WeightsError
from kosnet.model.weights import read_weights_meta


@pytest.fixture
def inputs(tmp_path):
    """A 64 x 64 image and its camera."""
    image = tmp_path / "img64.png"
    cv2.imwrite(str(image), np.random.default_rng(0).integers(0, 256, (64, 64, 3), dtype=np.uint8))
    camera = tmp_path / "cam64.json"
    intrinsics = {"fx": 100.0, "fy": 100.0, "cx": 31.5, "cy": 31.5, "width": 64, "height": 64}
    camera.write_text(json.dumps(intrinsics))
    return ["predict", str(image), "--camera", str(camera), "--object", "mug"]


def _no_work(*_args, **_kwargs):
    raise AssertionError("predict started working before it checked its arguments")


def test_out_creates_its_missing_folders_like_overlay(tmp_path, inputs, capsys):
    out, overlay = tmp_path / "nodir" / "sub" / "det.json", tmp_path / "ov" / "ov.png"
    assert main([*inputs, "--out", str(out), "--overlay", str(overlay)]) == 0, capsys.readouterr().err
    assert json.loads(out.read_text())["schema"].startswith("kos-detections")
    assert cv2.imread(str(overlay)) is not None


@pytest.mark.parametrize(
    ("make", "args", "message"),
    [
        (
            lambda t: (t / "adir").mkdir(),
            ["--overlay", "{t}/ov2.png", "--out", "{t}/adir"],
            "--out: expected a file path, found a directory: {t}/adir",
        ),
        (
            lambda t: (t / "adir").mkdir(),
            ["--overlay", "{t}/adir", "--out", "{t}/det.json"],
            "--overlay: expected a .png path (the overlay is written as PNG), found '{t}/adir'",
        ),
        (
            lambda t: (t / "adir.png").mkdir(),
            ["--overlay", "{t}/adir.png", "--out", "{t}/det.json"],
            "--overlay: expected a file path, found a directory: {t}/adir.png",
        ),
        (
            lambda t: (t / "afile").write_bytes(b""),
            ["--overlay", "{t}/ov2.png", "--out", "{t}/afile/det.json"],
            "--out: {t}/afile is not a folder, so {t}/afile/det.json cannot be created",
        ),
        (
            lambda t: None,
            ["--overlay", "{t}/same.png", "--out", "{t}/./same.png"],
            "--out and --overlay name the same file ('{t}/./same.png'): the JSON would overwrite the PNG",
        ),
        (
            lambda t: None,
            ["--overlay", "{t}/ov.jpg"],
            "--overlay: expected a .png path (the overlay is written as PNG), found '{t}/ov.jpg'",
        ),
    ],
)
def test_every_output_is_checked_before_any_work_or_write(
    tmp_path, inputs, monkeypatch, capsys, make, args, message
):
    make(tmp_path)
    before = sorted(tmp_path.rglob("*"))
    monkeypatch.setattr("kosnet.decode.predictor.Predictor", _no_work)
    assert main([*inputs, *(a.format(t=tmp_path) for a in args)]) == 2
    assert capsys.readouterr().err.strip() == f"kosnet predict: error: {message.format(t=tmp_path)}"
    assert sorted(tmp_path.rglob("*")) == before  # nothing written: no overlay, no document


def test_an_image_that_is_a_directory_is_called_one(tmp_path, inputs, monkeypatch, capsys):
    (tmp_path / "adir").mkdir()
    monkeypatch.setattr("kosnet.decode.predictor.Predictor", _no_work)
    assert main(["predict", str(tmp_path / "adir"), *inputs[2:]]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"kosnet predict: error: image: expected an image file, found a directory: {tmp_path}/adir"


def test_a_sidecar_input_size_off_the_stride_names_the_sidecar_field(tmp_path, inputs, capsys):
    src = resolve_weights("kosnet-small")
    weights = tmp_path / "insz130.safetensors"
    shutil.copy(src, weights)
    meta = json.loads(src.with_suffix(".json").read_text())
    meta["input_size"] = [130, 126]
    weights.with_suffix(".json").write_text(json.dumps(meta))
    with pytest.raises(WeightsError) as info:
        read_weights_meta(weights)
    assert info.value.field == "weights.input_size"
    assert main([*inputs, "--weights", str(weights)]) == 2
    side = weights.with_suffix(".json")
    expected = f"{side}: weights.input_size: expected [W, H], two positive multiples of 8, found [130, 126]"
    assert capsys.readouterr().err.strip() == f"kosnet predict: error: {expected}"
