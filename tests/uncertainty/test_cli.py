"""``kosnet uncertainty``: tables, JSON, background and occluder options, one-line errors."""

import json
import math

import numpy as np
import pytest

from kosnet.cli.main import main
from tests.uncertainty.conftest import CAMERA, MUG, MUG_VISIBLE, handle_occluder


@pytest.fixture()
def files(tmp_path):
    pose = tmp_path / "pose.json"
    pose.write_text(json.dumps({"cam_from_object": MUG_VISIBLE.tolist()}))
    cam = tmp_path / "cam.json"
    cam.write_text(json.dumps(CAMERA.to_json()))
    return tmp_path, str(pose), str(cam)


def run_json(capsys, *args):
    assert main(["uncertainty", *args, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_json_report(files, capsys):
    _, pose, cam = files
    doc = run_json(capsys, "--object", "mug", "--pose", pose, "--camera", cam)
    L, C = np.array(doc["information"]), np.array(doc["covariance"])
    assert L.shape == (6, 6) and C.shape == (6, 6)
    np.testing.assert_allclose(L, L.T)
    rad, deg = doc["angle_stds_rad"], doc["angle_stds_deg"]
    for key in ("azimuth", "elevation", "inplane_x", "inplane_z"):
        assert deg[key] == pytest.approx(math.degrees(rad[key]))
        assert deg["raw"][key] == pytest.approx(math.degrees(rad["raw"][key]))
    assert 1.0 <= deg["azimuth"] <= 10.0
    assert doc["settings"]["fd_size"] == [128, 128] and doc["warnings"] == []


def test_human_report(files, capsys):
    _, pose, cam = files
    assert main(["uncertainty", "--object", "mug", "--pose", pose, "--camera", cam]) == 0
    out = capsys.readouterr().out
    for text in ("information Lambda", "covariance", "azimuth", "inplane_x", "degrees"):
        assert text in out


def test_background_and_occluder_widen_the_azimuth(files, capsys):
    tmp, pose, cam = files
    base = run_json(capsys, "--object", "mug", "--pose", pose, "--camera", cam, "--background", "0.1,0.5,0.8")
    camo = run_json(
        capsys,
        "--object",
        "mug",
        "--pose",
        pose,
        "--camera",
        cam,
        "--background",
        ",".join(str(c) for c in MUG.color),
    )
    assert camo["angle_stds_deg"]["azimuth"] > 1.1 * base["angle_stds_deg"]["azimuth"]
    box, box_pose = handle_occluder(MUG_VISIBLE)
    box_file = tmp / "occ.obj"
    box.export(box_file)
    occ_pose = tmp / "occ_pose.json"
    occ_pose.write_text(json.dumps({"cam_from_object": box_pose.tolist()}))
    occ = run_json(
        capsys,
        "--object",
        "mug",
        "--pose",
        pose,
        "--camera",
        cam,
        "--background",
        "0.1,0.5,0.8",
        "--occluder",
        str(box_file),
        str(occ_pose),
    )
    assert occ["angle_stds_deg"]["azimuth"] > 2.0 * base["angle_stds_deg"]["azimuth"]


def test_large_camera_is_rendered_at_the_fd_size(files, capsys):
    tmp, pose, _ = files
    cam = tmp / "big.json"
    cam.write_text(json.dumps(CAMERA.scaled(5.0).to_json()))
    doc = run_json(capsys, "--object", "mug", "--pose", pose, "--camera", str(cam))
    assert doc["settings"]["fd_size"] == [128, 128]
    assert doc["camera"]["width"] == 640
    assert 1.0 <= doc["angle_stds_deg"]["azimuth"] <= 10.0


@pytest.mark.parametrize("size", ["100000", "4097", "3", "-1"])
def test_fd_size_out_of_range_names_the_option_not_the_camera(files, capsys, size):
    _, pose, cam = files
    assert main(["uncertainty", "--object", "mug", "--pose", pose, "--camera", cam, "--fd-size", size]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (
        "kosnet uncertainty: error: --fd-size: expected 0 (the camera's size) or an integer in [8, 4096], "
        f"found {size}"
    )


def test_outside_the_image_warns_on_stderr(files, capsys):
    tmp, _, cam = files
    pose = MUG_VISIBLE.copy()
    pose[0, 3] = 1.0
    path = tmp / "away.json"
    path.write_text(json.dumps({"cam_from_object": pose.tolist()}))
    doc = run_json(capsys, "--object", "mug", "--pose", str(path), "--camera", cam)
    assert np.count_nonzero(doc["information"]) == 0 and doc["warnings"]
    assert main(["uncertainty", "--object", "mug", "--pose", str(path), "--camera", cam]) == 0
    assert "warning" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"pose_z": -0.5}, "behind the camera"),
        ({"background": "1,2,3"}, "--background"),
        ({"pixel_sigma": "0"}, "pixel_sigma"),
        ({"object": "teapot"}, "teapot"),
    ],
)
def test_bad_input_is_one_line_exit_2(files, capsys, change, message):
    tmp, pose, cam = files
    args = ["uncertainty", "--object", change.get("object", "mug"), "--pose", pose, "--camera", cam]
    if "pose_z" in change:
        p = MUG_VISIBLE.copy()
        p[2, 3] = change["pose_z"]
        path = tmp / "behind.json"
        path.write_text(json.dumps({"cam_from_object": p.tolist()}))
        args[4] = str(path)
    if "background" in change:
        args += ["--background", change["background"]]
    if "pixel_sigma" in change:
        args += ["--pixel-sigma", change["pixel_sigma"]]
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err and "Traceback" not in err
