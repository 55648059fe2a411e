"""`kosnet predict` and `kosnet eval` end to end with the shipped weights on rendered data."""

import json
import warnings

import cv2
import numpy as np

from kosnet.cli.main import main
from kosnet.demo import DemoConfig, demo_views
from kosnet.objects import load_object
from kosnet.schema import parse_detections


def test_predict_writes_a_valid_document_an_overlay_and_fd_covariances(tmp_path, capsys):
    mug = load_object("mug")
    _, views = demo_views(DemoConfig(width=160, height=160, distractors=0), mug)
    view = views[0]
    image = tmp_path / "view.png"
    cv2.imwrite(str(image), view.rgb[..., ::-1])
    cam = tmp_path / "cam.json"
    cam.write_text(json.dumps(view.camera.to_json()))
    out, overlay = tmp_path / "det.json", tmp_path / "overlay.png"
    assert (
        main(
            [
                "predict",
                str(image),
                "--camera",
                str(cam),
                "--object",
                "mug",
                "--overlay",
                str(overlay),
                "--out",
                str(out),
            ]
        )
        == 0
    )
    doc = json.loads(out.read_text())
    parsed = parse_detections(doc)
    assert all(d.object == "mug" for d in parsed.detections)
    assert cv2.imread(str(overlay)) is not None
    assert main(["predict", str(image), "--camera", str(cam), "--object", "mug", "--fd-covariance"]) == 0
    fd_doc = json.loads(capsys.readouterr().out)
    assert len(fd_doc["detections"]) >= 1
    # The covariance is the finite-difference one of the rendered pose over this image, computed here
    # straight from kosnet.uncertainty, not the decoder's histogram covariance.
    from kosnet.render import Renderer, Scene, SceneObject
    from kosnet.uncertainty import pose_covariance, pose_information

    rgb = cv2.imread(str(image))[..., ::-1]
    renderer = Renderer(view.camera)
    for det, det_fd in zip(doc["detections"], fd_doc["detections"], strict=True):
        assert det["cam_from_object"] == det_fd["cam_from_object"]
        cov = np.asarray(det_fd["pose_covariance"])
        assert np.all(np.linalg.eigvalsh(cov) > 0)
        assert not np.allclose(cov, det["pose_covariance"], rtol=0.1)
        T = np.asarray(det_fd["cam_from_object"])
        scene = Scene(objects=[SceneObject(mug, T, color=mug.color)], background=np.ascontiguousarray(rgb))
        expected = pose_covariance(pose_information(renderer, scene, 0), mug)
        np.testing.assert_allclose(cov, expected, rtol=1e-6, atol=1e-12)


def test_eval_reports_every_field_on_a_tiny_dataset(tmp_path, capsys):
    data = tmp_path / "ds"
    assert (
        main(
            [
                "render",
                "--out",
                str(data),
                "--objects",
                "mug",
                "--scenes",
                "1",
                "--images-per-scene",
                "2",
                "--resolution",
                "128x128",
                "--seed",
                "5",
                "--uncertainty",
                "spike",
            ]
        )
        == 0
    )
    capsys.readouterr()
    assert main(["eval", str(data), "--json", "--plots", str(tmp_path / "plots")]) == 0
    doc = json.loads(capsys.readouterr().out)
    mug = doc["objects"]["mug"]
    assert set(mug) >= {"auc_add", "auc_adi", "recall", "n"}
    assert mug["n"] >= 1 and 0.0 <= mug["auc_add"] <= 1.0 and 0.0 <= mug["recall"] <= 1.0
    assert set(doc["calibration"]) >= {"coverage_90", "nll"}
    assert set(mug["error_budget"]) == {
        "center_px",
        "north_px",
        "radius_pct",
        "elevation_deg",
        "azimuth_deg",
        "axis_deg",
        "translation_mm",
    }
    assert (tmp_path / "plots" / "accuracy_add.png").exists()
    assert main(["eval", str(data)]) == 0
    assert "median errors of matched instances" in capsys.readouterr().out


def _demo_view_files(tmp_path):
    """The first demo view of a mug (160x160, no distractors) as an image file and a camera file."""
    _, views = demo_views(DemoConfig(width=160, height=160, distractors=0), load_object("mug"))
    image, cam = tmp_path / "view.png", tmp_path / "cam.json"
    cv2.imwrite(str(image), views[0].rgb[..., ::-1])
    cam.write_text(json.dumps(views[0].camera.to_json()))
    return image, cam


def test_zoom_flag_turns_second_looks_on_and_off_and_bad_values_are_one_line_errors(tmp_path, capsys):
    image, cam = _demo_view_files(tmp_path)
    argv = ["predict", str(image), "--camera", str(cam), "--object", "mug", "--weights", "kosnet-kp7-small"]
    docs = {}
    for zoom in ("off", "1.5"):
        assert main([*argv, "--zoom", zoom]) == 0
        docs[zoom] = json.loads(capsys.readouterr().out)["detections"]
    assert len(docs["off"]) >= 1 and len(docs["1.5"]) == len(docs["off"])
    assert docs["off"][0]["radius_px"] != docs["1.5"][0]["radius_px"]  # a second look was pooled in
    for bad in ("0.5", "big"):
        assert main([*argv, "--zoom", bad]) == 2
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and "zoom" in err, err
    # a roll off the 5-degree in-plane bins is named as typed (roll7), not as the -7 looked at first
    assert main([*argv, "--zoom", "1.5,roll7"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "zoom.rolls" in err and "found roll7 " in err and "-7" not in err, err


def test_edge_refine_weights_that_would_overflow_are_one_line_errors(tmp_path, capsys):
    image, cam = _demo_view_files(tmp_path)
    argv = ["predict", str(image), "--camera", str(cam), "--object", "mug"]
    # the prior's penalty overflowed (a RuntimeWarning on stderr, exit 0) before
    for bad in ("1e308", "1e7"):
        assert main([*argv, "--edge-refine", bad]) == 2
        captured = capsys.readouterr()
        expected = f"--edge-refine: expected auto, off or a prior weight in [0, 1e+06], found '{bad}'"
        assert captured.err.strip() == f"kosnet predict: error: {expected}"
        assert captured.out == ""
    # the largest weight allowed runs clean: no warning reaches stderr
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        assert main([*argv, "--edge-refine", "1e6"]) == 0
    captured = capsys.readouterr()
    assert captured.err == "" and json.loads(captured.out)["detections"]
