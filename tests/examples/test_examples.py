"""Smoke tests of the scripts in examples/ and of ``kosnet demo``, with tiny arguments.

Each example runs in-process through its ``main([...])`` and saves a recording, which is read back
(tests/rrd.py) to check that the entities a user looks at are there. ``examples/fd_azimuth_sweep.py``
is covered by tests/uncertainty/test_scripts.py.

Shipped weights may not exist yet, so the network examples get a random ``kosnet-kp2`` network saved
with ``save_weights``. A random network finds nothing (its centre map stays below the decoder's
threshold), which exercises the "no detection" path; for the detection, fusion and histogram path the
``firing_weights`` fixture raises the final biases of the centre, north, circle and angle heads, so
that the real decoder finds peaks (meaningless ones) in every image.
"""

import importlib.util
import json
import math
import re
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

from tests.rrd import read_column, read_entities

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "examples"


def load_example(name):
    """Import ``examples/<name>.py`` as a module (registered, so that its dataclasses resolve)."""
    path = EXAMPLES / f"{name}.py"
    module_name = f"kosnet_example_{name}"
    spec = importlib.util.spec_from_file_location(module_name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[module_name] = module
    spec.loader.exec_module(module)
    return module


def timelines(path, entity):
    """Names of the timelines one entity was logged on (``frame``, ``time``, ``log_time``)."""
    import rerun.chunk as rrc

    names = set()
    for chunk in rrc.RrdReader(str(path)).stream().to_chunks():
        if str(chunk.entity_path) == entity:
            names.update(n for n in chunk.to_record_batch().schema.names if ":" not in n and "." not in n)
    return names


def assert_camera(entities, name):
    assert {
        "Pinhole:image_from_camera",
        "Pinhole:resolution",
        "Transform3D:translation",
        "Transform3D:mat3x3",
    } <= (entities[f"/world/{name}"])


def _save_random(path, bias=None):
    import torch

    from kosnet.model import build
    from kosnet.model.weights import save_weights

    torch.manual_seed(0)
    model = build("kosnet-kp2", "small", ("mug", "plate"))
    if bias is not None:
        with torch.no_grad():
            for head, channels, value in bias:
                out_conv = [m for m in model.stages[head][-1].body if getattr(m, "bias", None) is not None][
                    -1
                ]
                out_conv.bias[channels] += value
    save_weights(model, path, input_size=(128, 128), train_command="test", data_seeds=[0])
    return path


@pytest.fixture(scope="module")
def random_weights(tmp_path_factory):
    return _save_random(tmp_path_factory.mktemp("weights") / "random.safetensors")


@pytest.fixture(scope="module")
def firing_weights(tmp_path_factory):
    # Channel 0 of keypoints is the mug's centre, 1 its north point (object-major blocks); circle
    # channel 0 is the mug's ring. The angle volumes get a floor so that no histogram is all zero.
    bias = [
        ("keypoints", slice(0, 2), 0.5),
        ("circle", slice(0, 1), 0.3),
        ("elevation", slice(None), 0.2),
        ("azimuth", slice(None), 0.2),
        ("inplane_x", slice(None), 0.2),
    ]
    return _save_random(tmp_path_factory.mktemp("weights") / "firing.safetensors", bias)


# ---- examples/tracking.py ----------------------------------------------------------------------------


@pytest.mark.parametrize("motion", ["constant_velocity", "random_walk"])
def test_tracking_example_records_cameras_meshes_ellipsoids_charts_and_errors(tmp_path, capsys, motion):
    example = load_example("tracking")
    rrd = tmp_path / "tracking.rrd"
    frames = 24
    assert (
        example.main(["--frames", str(frames), "--gap", "10", "14", "--motion", motion, "--save", str(rrd)])
        == 0
    )
    out = capsys.readouterr().out
    assert "per-frame fuse" in out and "tracker" in out and f"wrote {rrd}" in out
    assert rrd.exists() and not Path(str(rrd) + ".partial").exists()

    e = read_entities(rrd)
    for cam in ("cam0", "cam1"):
        assert_camera(e, cam)
        assert "LineStrips2D:strips" in e[f"/world/{cam}/image/detection/mug/circle"]
        assert "LineStrips2D:strips" in e[f"/world/{cam}/image/truth/mug/circle"]
        assert "BarChart:values" in e[f"/charts/{cam}/azimuth"]
        assert "Clear:is_recursive" in e[f"/world/{cam}/image/detection"]  # cleared in the gap
    for mesh in ("truth", "estimate", "per_frame"):
        assert "Mesh3D:vertex_positions" in e[f"/world/mug/{mesh}/mesh"]
        assert "Transform3D:translation" in e[f"/world/mug/{mesh}"]
    assert "Clear:is_recursive" in e["/world/mug/per_frame"]  # no per-frame estimate in the gap
    assert "Ellipsoids3D:half_sizes" in e["/world/mug/position_cov"]
    assert "Ellipsoids3D:half_sizes" in e["/world/mug/rotation_cov"]
    assert "BarChart:values" in e["/charts/yaw_posterior"]
    for series in (
        "rotation_deg/tracker",
        "rotation_deg/per_frame",
        "translation_mm/tracker",
        "translation_mm/per_frame",
        "position_sigma_mm/tracker",
    ):
        assert "Scalars:scalars" in e[f"/errors/{series}"], series
    assert {"frame", "time"} <= timelines(rrd, "/errors/rotation_deg/tracker")

    # One tracked pose per frame (gap included), per-frame fusion only where there are detections.
    assert len(read_column(rrd, "/world/mug/estimate", "Transform3D:translation")) == frames
    assert len(read_column(rrd, "/errors/rotation_deg/per_frame", "Scalars:scalars")) == frames - 4
    yaw = read_column(rrd, "/charts/yaw_posterior", "BarChart:values")
    last = yaw[-1][0]  # a BarChart's values are a tensor: {"shape", "names", "buffer"}
    assert len(yaw) == frames and last["shape"] == [72] and abs(sum(last["buffer"]) - 1.0) < 1e-6


def test_tracking_example_compares_with_per_frame_fusion():
    example = load_example("tracking")
    from fusion.simulate import simulate_sequence
    from kosnet.objects import load_object

    mug = load_object("mug")
    seq = simulate_sequence(mug, 16, np.random.default_rng(1), gap_frames=((6, 9),))
    results = example.track_sequence(seq, mug, motion="random_walk")
    assert [r.detected for r in results] == [not 6 <= k < 9 for k in range(16)]
    assert all(r.tracked.t == f["t"] for r, f in zip(results, seq.frames, strict=True))
    summary = example.summarize(results)
    assert summary["frames"] == 16 and summary["detected_frames"] == 13
    seen = [r for r in results if r.detected]
    gap = [r for r in results if not r.detected]
    for key, errs in (
        ("tracker", [r.tracked_err for r in seen]),
        ("per_frame", [r.per_frame_err for r in seen]),
        ("tracker_in_gap", [r.tracked_err for r in gap]),
    ):
        medians = np.median(np.asarray(errs), axis=0)
        assert summary[key]["rotation_error_deg"] == pytest.approx(medians[0])
        assert summary[key]["translation_error_m"] == pytest.approx(medians[1])
    # Smoothing over time beats each frame alone on this sequence (3.1 against 4.1 deg, 1.2 against
    # 1.3 mm), and coasting through the 3-frame gap stays within a few degrees and millimetres.
    assert summary["tracker"]["rotation_error_deg"] < summary["per_frame"]["rotation_error_deg"]
    assert summary["tracker"]["translation_error_m"] < summary["per_frame"]["translation_error_m"]
    assert summary["tracker_in_gap"]["rotation_error_deg"] < 10.0
    assert summary["tracker_in_gap"]["translation_error_m"] < 0.015
    table = example.format_summary(summary)
    assert "13/16" in table and "3/16" in table and "than per-frame fusion" in table


def test_tracking_example_runs_headless_without_saving(capsys):
    example = load_example("tracking")
    assert example.main(["--frames", "6", "--gap", "0", "0", "--cameras", "1"]) == 0
    out = capsys.readouterr().out
    assert "no gap" in out and "nothing saved" in out


# ---- examples/multi_camera_fusion.py -----------------------------------------------------------------


def test_multi_camera_fusion_example(tmp_path, capsys, firing_weights):
    example = load_example("multi_camera_fusion")
    rrd = tmp_path / "fusion.rrd"
    out_dir = tmp_path / "out"
    args = ["--views", "2", "--weights", str(firing_weights), "--out", str(out_dir), "--save", str(rrd)]
    assert example.main(args) == 0
    printed = capsys.readouterr().out
    assert "cam0" in printed and "cam1 (hidden)" in printed and "fused" in printed
    summary = json.loads((out_dir / "summary.json").read_text())
    assert [v["name"] for v in summary["views"]] == ["cam0", "cam1"]

    e = read_entities(rrd)
    for cam in ("cam0", "cam1"):
        assert_camera(e, cam)
        assert "Image:buffer" in e[f"/world/{cam}/image"]
        assert "Image:buffer" in e[f"/world/{cam}/image/belief_center"]
        assert "BarChart:values" in e[f"/charts/{cam}/azimuth"]
    assert "Mesh3D:vertex_positions" in e["/world/mug/truth/mesh"]
    assert summary["fused"]["add_m"] is not None  # the firing weights detect the mug in cam0
    assert "Ellipsoids3D:half_sizes" in e["/world/mug/position_cov"]
    assert "Mesh3D:vertex_positions" in e["/world/mug/estimate/mesh"]
    assert "BarChart:values" in e["/charts/yaw_posterior"]


# ---- examples/rerun_visualization.py -----------------------------------------------------------------


def test_rerun_visualization_example_renders_and_logs_a_tiny_dataset(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))  # its tiny dataset goes under tmp_path
    example = load_example("rerun_visualization")
    rrd = tmp_path / "ds.rrd"
    assert example.main(["--max-images", "2", "--save", str(rrd)]) == 0
    assert "logged 2 images" in capsys.readouterr().out

    e = read_entities(rrd)
    cams = [k for k in e if k.startswith("/world/cam_") and k.count("/") == 2]
    assert cams
    for cam in cams:
        assert_camera(e, cam[len("/world/") :])
        assert "Image:buffer" in e[f"{cam}/image"]
    assert any(k.endswith("/truth/mesh") and "Mesh3D:vertex_positions" in v for k, v in e.items())
    assert any("/image/truth/" in k and k.endswith("/circle") for k in e)
    assert any(k.startswith("/labels/") and "Scalars:scalars" in v for k, v in e.items())


def test_rerun_visualization_example_with_weights(tmp_path, capsys, monkeypatch, firing_weights):
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    example = load_example("rerun_visualization")
    rrd = tmp_path / "pred.rrd"
    assert example.main(["--weights", str(firing_weights), "--max-images", "1", "--save", str(rrd)]) == 0
    assert "logged 1 images" in capsys.readouterr().out

    e = read_entities(rrd)
    assert any(k.endswith("/image/belief_center") and "Image:buffer" in v for k, v in e.items())
    assert any(k.endswith("/image/belief_circle") for k in e)
    assert any("/image/detection/" in k and k.endswith("/circle") for k in e)
    assert any(k.startswith("/charts/detections/") and "BarChart:values" in v for k, v in e.items())


# ---- kosnet demo -------------------------------------------------------------------------------------


def _run_demo(out_dir, weights, capsys):
    from kosnet.cli.main import main

    assert main(["demo", "--out", str(out_dir), "--weights", str(weights), "--views", "2"]) == 0
    printed = capsys.readouterr().out
    summary = json.loads((out_dir / "summary.json").read_text())
    assert set(summary) >= {"weights", "views", "fused", "runtime_s"}
    assert summary["weights"] == str(weights)
    assert len(summary["views"]) == 2 and summary["runtime_s"] > 0
    for row in summary["views"] + [summary["fused"]]:
        assert {"add_m", "rotation_error_deg", "translation_error_m"} <= set(row)
    assert "fused" in printed and "demo.rrd" in printed
    return summary, read_entities(out_dir / "demo.rrd")


def test_kosnet_demo_writes_summary_and_recording(tmp_path, capsys, firing_weights):
    summary, e = _run_demo(tmp_path / "demo", firing_weights, capsys)
    assert any(v["add_m"] is not None for v in summary["views"])  # the decoder fired
    for cam in ("cam0", "cam1"):
        assert_camera(e, cam)
        assert "Image:buffer" in e[f"/world/{cam}/image"]
        for layer in ("center", "north", "circle"):
            assert "Image:buffer" in e[f"/world/{cam}/image/belief_{layer}"], layer
        for hist in ("azimuth", "elevation", "inplane_x"):
            assert "BarChart:values" in e[f"/charts/{cam}/{hist}"], hist
    assert "Mesh3D:vertex_positions" in e["/world/mug/truth/mesh"]
    assert summary["fused"]["add_m"] is not None  # a view that detects is fused
    assert "Ellipsoids3D:half_sizes" in e["/world/mug/position_cov"]
    assert "Ellipsoids3D:half_sizes" in e["/world/mug/rotation_cov"]
    assert "Mesh3D:vertex_positions" in e["/world/mug/estimate/mesh"]
    assert "BarChart:values" in e["/charts/yaw_posterior"]
    assert "TextDocument:text" in e["/summary"]


def test_kosnet_demo_reports_no_detection_honestly(tmp_path, capsys, random_weights):
    summary, e = _run_demo(tmp_path / "demo", random_weights, capsys)
    # A random network detects nothing: the rows say so instead of inventing numbers.
    assert all(v["add_m"] is None for v in summary["views"])
    assert summary["fused"]["add_m"] is None
    assert_camera(e, "cam0")
    assert "Image:buffer" in e["/world/cam0/image/belief_center"]
    assert "Mesh3D:vertex_positions" in e["/world/mug/truth/mesh"]


def test_kosnet_demo_bad_input_exits_2_with_one_line(tmp_path, capsys):
    from kosnet.cli.main import main

    assert main(["demo", "--out", str(tmp_path), "--views", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("kosnet demo: error:") and "--views" in err and "\n" not in err
    assert main(["demo", "--out", str(tmp_path), "--weights", str(tmp_path / "missing.safetensors")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("kosnet demo: error:") and "\n" not in err


# ---- examples/paper_comparison.py --------------------------------------------------------------------


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory):
    from kosnet.data import RenderConfig, render_dataset

    out = tmp_path_factory.mktemp("data") / "test"
    render_dataset(
        RenderConfig(
            out=out, objects=("mug",), scenes=1, images_per_scene=1, split="test", uncertainty="spike"
        ),
        progress=False,
    )
    return out


@pytest.fixture(scope="module")
def dope_weights(tmp_path_factory):
    import torch

    from kosnet.model import build
    from kosnet.model.weights import save_weights

    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("weights") / "dope.safetensors"
    save_weights(build("dope", "small", ("mug", "plate")), path, input_size=(128, 128), train_command="test")
    return path


def test_paper_comparison_example(tmp_path, capsys, tiny_dataset, firing_weights, dope_weights):
    example = load_example("paper_comparison")
    out = tmp_path / "cmp"
    weights = f"{firing_weights},{dope_weights}"
    assert (
        example.main([str(tiny_dataset), "--weights", weights, "--out", str(out), "--max-images", "1"]) == 0
    )
    printed = capsys.readouterr().out
    assert "AUC ADD" in printed and str(dope_weights) in printed
    results = json.loads((out / "comparison.json").read_text())
    assert set(results) == {str(firing_weights), str(dope_weights)}
    for doc in results.values():
        assert {"auc_add", "auc_adi", "recall", "n"} <= set(doc["objects"]["mug"])
        assert {"coverage_90", "nll"} <= set(doc["calibration"])
    for metric in ("add", "adi"):
        assert (out / f"comparison_{metric}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# ---- examples/keypoint_report.py ---------------------------------------------------------------------


def test_keypoint_report_on_the_shipped_network(tmp_path, capsys):
    """The shipped KP2 network on a tiny rendered set: every keypoint row, in range, and the JSON."""
    example = load_example("keypoint_report")
    out = tmp_path / "kp.json"
    assert example.main(["--weights", "kosnet-small", "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "north flipped in" in printed and "normalised L2" in printed
    report = json.loads(out.read_text())
    assert set(report["objects"]) == {"mug", "plate"} and report["images"] == 2
    for obj in report["objects"].values():
        assert set(obj["keypoints"]) == {"centre", "north"}
        for row in obj["keypoints"].values():
            assert row["normalised_l2"] is None or row["normalised_l2"] >= 0.0
            assert row["hit_rate"] is None or 0.0 <= row["hit_rate"] <= 1.0


def test_keypoint_report_refuses_dope(capsys, dope_weights):
    example = load_example("keypoint_report")
    with pytest.raises(SystemExit) as err:
        example.main(["--weights", str(dope_weights)])
    assert err.value.code == 2 and "DOPE" in capsys.readouterr().err


# ---- examples/azimuth_calibration.py and fd_azimuth_sweep.py --weights -----------------------------


@pytest.fixture(scope="module")
def fd_dataset(tmp_path_factory):
    """Two images of the mug (and plate) with finite-difference labels, like the held-out set."""
    from kosnet.data import RenderConfig, render_dataset

    out = tmp_path_factory.mktemp("data") / "fd"
    render_dataset(
        RenderConfig(out=out, objects=("mug", "plate"), scenes=1, images_per_scene=2, split="test", seed=777),
        progress=False,
    )
    return out


def _vm_histograms(rng, n_bins, count, spread_rad):
    """Wrapped-normal histograms with modes at random angles (spread_rad std each)."""
    modes = rng.uniform(0, 2 * np.pi, count)
    centers = (np.arange(n_bins) + 0.5) * 2 * np.pi / n_bins
    d = (centers[None, :] - modes[:, None] + np.pi) % (2 * np.pi) - np.pi
    return np.exp(-0.5 * (d / spread_rad) ** 2), modes


def test_calibration_groups_tells_calibrated_from_overconfident_histograms():
    example = load_example("azimuth_calibration")
    rng = np.random.default_rng(0)
    H, modes = _vm_histograms(rng, 72, 4000, np.radians(15.0))
    # Truths drawn from the histograms' own spread on "clear" views, from 4x that on "ambiguous" ones.
    label = np.where(np.arange(4000) % 2 == 0, np.radians(3.0), np.radians(40.0))
    spread = np.where(label < np.radians(10.0), np.radians(15.0), np.radians(60.0))
    truth = np.mod(modes + rng.normal(0.0, 1.0, 4000) * spread, 2 * np.pi)
    label[::7] = np.nan  # unlabelled samples count in "all" only
    g = example.calibration_groups(H, truth, label, np.radians(10.0))
    assert g["all"]["n"] == 4000 and g["clear"]["n"] + g["ambiguous"]["n"] == 4000 - len(label[::7])
    clear, amb = g["clear"]["coverage"], g["ambiguous"]["coverage"]
    # Credible sets are whole 5-degree bins holding at least the level's mass, so a calibrated
    # histogram covers a little more than the level (0.59 at 0.5 for a 15-degree spread).
    assert 0.88 <= clear["0.9"] <= 0.95 and 0.48 <= clear["0.5"] <= 0.63
    assert amb["0.9"] < 0.55 and amb["0.5"] < 0.25  # overconfident: far below the diagonal
    assert g["ambiguous"]["nll"] > g["clear"]["nll"] + 1.0
    assert g["clear"]["median_std_deg"] == pytest.approx(15.0, abs=1.0)
    assert g["clear"]["median_error_deg"] == pytest.approx(15.0 * 0.674, abs=2.0)  # median |N(0, 15)|
    values = [clear[str(lv)] for lv in example.LEVELS]
    assert values == sorted(values)


def test_azimuth_calibration_example_on_the_shipped_network(tmp_path, capsys, fd_dataset):
    example = load_example("azimuth_calibration")
    out = tmp_path / "cal"
    assert example.main([str(fd_dataset), "--weights", "kosnet-kp7-small", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "kosnet-kp7-small all" in printed and "coverage_90" in printed
    doc = json.loads((out / "azimuth_calibration.json").read_text())["kosnet-kp7-small"]
    from kosnet.decode.predictor import Predictor

    floor = Predictor("kosnet-kp7-small").decode_config.hist_floor
    assert doc["hist_floor"] == pytest.approx(floor)  # the sidecar's decoder setting
    groups = doc["groups"]
    assert groups["all"]["n"] >= 1, "the shipped KP7 network should find the mug in these images"
    assert groups["clear"]["n"] + groups["ambiguous"]["n"] == groups["all"]["n"]  # all FD-labelled
    cov = groups["all"]["coverage"]
    assert all(0.0 <= v <= 1.0 for v in cov.values())
    assert [cov[str(lv)] for lv in example.LEVELS] == sorted(cov[str(lv)] for lv in example.LEVELS)
    assert (out / "azimuth_calibration.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # --hist-floor replaces the sidecar's floor: a larger floor broadens the histograms.
    assert (
        example.main(
            [str(fd_dataset), "--weights", "kosnet-kp7-small", "--out", str(out), "--hist-floor", "0.05"]
        )
        == 0
    )
    broad = json.loads((out / "azimuth_calibration.json").read_text())["kosnet-kp7-small"]
    assert broad["hist_floor"] == 0.05
    assert broad["groups"]["all"]["median_std_deg"] > groups["all"]["median_std_deg"]


def test_azimuth_calibration_example_refuses_dope_and_bad_flags(tmp_path, capsys, fd_dataset, dope_weights):
    example = load_example("azimuth_calibration")
    with pytest.raises(SystemExit) as err:
        example.main([str(fd_dataset), "--weights", str(dope_weights), "--out", str(tmp_path)])
    assert err.value.code == 2 and "DOPE" in capsys.readouterr().err
    with pytest.raises(SystemExit) as err:
        example.main([str(fd_dataset), "--weights", "kosnet-small", "--ambiguous-deg", "0"])
    assert err.value.code == 2 and "--ambiguous-deg" in capsys.readouterr().err


def test_evaluation_keeps_the_label_spread_of_each_calibration_sample(fd_dataset, tiny_dataset):
    from kosnet.data.bop import BopDataset
    from kosnet.decode.evaluation import evaluate
    from kosnet.decode.predictor import Predictor

    predictor = Predictor("kosnet-kp7-small")
    dataset = BopDataset(fd_dataset)
    mug = evaluate(predictor, dataset).objects["mug"]
    assert len(mug.azimuth_label_std) == len(mug.azimuth_hists) == len(mug.azimuth_true) >= 1
    labelled = sorted(
        inst.angle_stds["azimuth"] for rec in dataset for inst in rec.instances if inst.name == "mug"
    )
    for value in mug.azimuth_label_std:
        assert min(abs(value - v) for v in labelled) < 1e-12  # one of the mugs' own FD labels
    spike = evaluate(predictor, BopDataset(tiny_dataset)).objects.get("mug")
    if spike is not None:  # spike-mode labels carry no FD spread
        assert all(math.isnan(v) for v in spike.azimuth_label_std)


def test_fd_azimuth_sweep_with_networks(tmp_path, capsys):
    example = load_example("fd_azimuth_sweep")
    data = example.sweep(6, 20.0, 0.5, 128, (0.45, 0.5, 0.55))
    nets = example.network_spreads(data, ["kosnet-kp7-small"], 128)
    net = nets["kosnet-kp7-small"]
    assert net["std"].shape == net["error"].shape == (6,)
    found = np.isfinite(net["std"])
    assert found.sum() >= 4, "the shipped KP7 network should find the mug on a grey background"
    assert np.all(net["std"][found] > 0) and np.all(net["error"][found] <= np.pi + 1e-9)
    out = tmp_path / "sweep.png"
    assert example.main(["--frames", "4", "--weights", "kosnet-kp7-small", "--out", str(out)]) == 0
    assert "kosnet-kp7-small: mug found in" in capsys.readouterr().out
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize(
    "name, argv",
    [
        ("paper_comparison", ["/nonexistent/data", "--weights", "kosnet-small"]),
        ("azimuth_calibration", ["/nonexistent/data", "--weights", "kosnet-small"]),
        ("keypoint_report", ["--weights", "nope"]),
        ("fd_azimuth_sweep", ["--frames", "2", "--weights", "nope"]),
    ],
)
def test_network_examples_report_bad_input_in_one_line(name, argv, capsys):
    assert load_example(name).main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"{name}: error:") and "\n" not in err


# ---- examples/zoom_looks.py --------------------------------------------------------------------------


def test_zoom_looks_draws_every_look_of_the_shipped_network(tmp_path, capsys):
    example = load_example("zoom_looks")
    out = tmp_path / "looks.png"
    assert example.main(["--weights", "kosnet-kp7-small", "--rows", "2", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    import cv2

    picture = cv2.imread(str(out))
    assert picture is not None and picture.shape[0] > 200
    rows = [line for line in printed.splitlines() if "first look r" in line]
    assert 1 <= len(rows) <= 2 and all("x1.40 r" in line or "x1.4" in line for line in rows)
    # by default the sidecar's looks (four, each capped at a circle of 40 px), not a fixed pair
    from kosnet.decode.predictor import Predictor

    assert len(Predictor("kosnet-kp7-small").zoom_config.zooms) == 4
    assert max(len(re.findall(r"x\d\.\d+ r ", line)) for line in rows) > 2
    # mirrored looks are drawn after the others and say so
    assert example.main(["--zoom", "1.5,mirror", "--rows", "1", "--out", str(out)]) == 0
    (row,) = [line for line in capsys.readouterr().out.splitlines() if "first look r" in line]
    assert "x1.00 mirrored r" in row and row.index("x1.50 r") < row.index("x1.00 mirrored r")


def test_zoom_looks_refuses_bad_arguments(capsys, dope_weights):
    example = load_example("zoom_looks")
    for argv in (["--zoom", "off"], ["--rows", "0"], ["--weights", str(dope_weights)]):
        with pytest.raises(SystemExit) as err:
            example.main(argv)
        assert err.value.code == 2
    assert example.main(["--zoom", "0.5"]) == 2
    assert "zoom" in capsys.readouterr().err


# ---- examples/error_oracle.py ------------------------------------------------------------------------


def test_error_oracle_scores_each_substitution(tmp_path, capsys):
    example = load_example("error_oracle")
    out = tmp_path / "oracle.json"
    assert example.main(["--weights", "kosnet-kp7-small", "--zoom", "off", "--json", str(out)]) == 0
    report = json.loads(out.read_text())["objects"]
    assert set(report) == {"mug", "plate"}
    for row in report.values():
        for key in ("as decoded", "true distance", "true translation", "true rotation", "detected only"):
            assert 0.0 <= row[key] <= 1.0
        assert row["as decoded"] <= row["detected only"] + 1e-12  # misses only lower the AUC
        assert row["true translation"] >= row["as decoded"] - 0.05
        # The shares of 1 - AUC by cause cover every instance and add up to 1 - AUC, to within the 1/n
        # by which the toolbox's step integration (each step at the accuracy after it) exceeds the area.
        loss = row["loss"]
        assert sum(c["instances"] for c in loss.values()) == row["n"]
        total = sum(c["share"] for c in loss.values())
        assert 1.0 - row["as decoded"] - 1e-9 <= total <= 1.0 - row["as decoded"] + 1.0 / row["n"] + 1e-9
        assert loss["missed"]["instances"] == round(row["n"] * (1.0 - row["recall"]))
        by_vis = row["translation_by_visibility"]
        matched = row["n"] - loss["missed"]["instances"]
        assert by_vis["occluded"]["instances"] + by_vis["clear"]["instances"] == matched
        assert all(r["median_mm"] is None or r["median_mm"] >= 0 for r in by_vis.values())
    assert report["plate"]["loss"]["azimuth off > 30 deg"]["instances"] == 0  # no azimuth to be off
    out = capsys.readouterr().out
    assert "true distance" in out and "1 - AUC by cause" in out and "occluded (visib < 0.95)" in out


# ---- examples/fit_decode.py --------------------------------------------------------------------------


def test_fit_decode_keeps_the_best_zoom_the_median_radius_and_the_lowest_nll_floor(tmp_path, capsys):
    example = load_example("fit_decode")
    out = tmp_path / "fit.json"
    argv = ["--weights", "kosnet-kp7-small", "--zooms", "off;1.4;1.4,mirror", "--floors", "1e-6,0.05",
            "--powers", "1,2", "--crossing-temperatures", "off,0.15,1", "--refine-weights", "off,0,0.05",
            "--out", str(out)]
    assert example.main(argv) == 0
    report = json.loads(out.read_text())
    fit = report["fit"]
    means = [sum(row["auc"].values()) / len(row["auc"]) for row in fit["zoom"]]
    best = fit["zoom"][int(np.argmax(means))]
    assert (report["zoom"] or {"zooms": []})["zooms"] == best["zooms"]
    assert [row["mirror"] for row in fit["zoom"]] == [False, False, True]
    assert (report["zoom"] or {"mirror": False})["mirror"] == best["mirror"]
    floors = {row["hist_floor"]: row["azimuth_nll"] for row in fit["floor"]}
    assert set(floors) == {1e-6, 0.05} and report["decode"]["hist_floor"] == min(floors, key=floors.get)
    assert 0.7 < report["decode"]["radius_scale"] < 1.4 and fit["radius_scale_instances"] >= 1
    powers = {row["hist_power"]: row["azimuth_nll"] for row in fit["hist_power"]}
    if report["zoom"] is None:  # one look won: nothing is pooled, so no power to fit
        assert powers == {}
    else:
        assert set(powers) == {1.0, 2.0} and report["zoom"]["hist_power"] == min(powers, key=powers.get)
    crossings = {row["crossing_temperature"]: row["azimuth_nll"] for row in fit["crossings"]}
    assert set(crossings) == {None, 0.15, 1.0}
    lowest = min(crossings.values())
    chosen = next(t for t in (None, 0.15, 1.0) if crossings[t] == lowest)  # 'off' first on a tie
    assert report["decode"].get("crossing_temperature") == chosen
    assert report["decode"].get("use_crossings", False) == (chosen is not None)
    rows = fit["edge_refine"]
    assert [row["prior_weight"] for row in rows] == [None, 0.0, 0.05]
    best_refine = max(rows, key=lambda row: sum(row["auc"].values()) / len(row["auc"]))["prior_weight"]
    expected = None if best_refine is None else {"enabled": True, "prior_weight": best_refine}
    assert report["edge_refine"] == expected
    assert "radius_scale" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv",
    [
        ["--refine-weights", "-1"],
        ["--refine-weights", "x"],
        ["--floors", "-1"],
        ["--floors", "x"],
        ["--powers", "0"],
        ["--crossing-temperatures", "0"],
        ["--crossing-temperatures", "1.5,off"],
        ["--zooms", "auto"],
        ["--zooms", "0.5"],
        ["--max-images", "0"],
    ],
)
def test_fit_decode_reports_bad_arguments_in_one_line(argv, capsys):
    assert load_example("fit_decode").main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("fit_decode: error:") and "\n" not in err


def test_fit_decode_refuses_dope(capsys, dope_weights):
    assert load_example("fit_decode").main(["--weights", str(dope_weights)]) == 2
    assert "--weights" in capsys.readouterr().err


# ---- examples/learning_curve.py ----------------------------------------------------------------------


def test_learning_curve_fits_the_gain_per_doubling_and_the_crossing():
    example = load_example("learning_curve")
    images = [1000, 2000, 8000]
    fit = example.log2_fit(images, [0.5 + 0.05 * math.log2(n / 1000) for n in images])
    assert fit is not None and fit[1] == pytest.approx(0.05)
    assert fit[0] == pytest.approx(0.5 - 0.05 * math.log2(1000))
    assert example.crossing_images(fit, 0.75) == pytest.approx(1000 * 2**5)
    assert example.crossing_images((0.5, 0.0), 0.75) is None  # a flat line never gets there
    assert example.log2_fit([1000, 1000], [0.1, 0.2]) is None


def test_learning_curve_scores_each_point_and_resumes_from_its_json(tmp_path, capsys, tiny_dataset):
    from kosnet.decode.predictor import resolve_weights
    from kosnet.model.weights import sha256_file

    example = load_example("learning_curve")
    out, png = tmp_path / "curve.json", tmp_path / "curve.png"
    argv = [str(tiny_dataset), "--point", "4000=kosnet-kp7-small", "--point", "1000=kosnet-small",
            "--zoom", "off", "--target", "mug=0.75", "--json", str(out), "--plot", str(png)]
    assert example.main(argv) == 0
    doc = json.loads(out.read_text())
    points = doc["points"]
    assert [p["images"] for p in points] == [1000, 4000]  # in order of training images
    assert points[1]["sha256"] == sha256_file(resolve_weights("kosnet-kp7-small"))
    assert set(points[0]["auc"]) == {"mug"}  # the plate is not in the data: no figure, not a zero
    assert all(0.0 <= p["auc"]["mug"] <= 1.0 and 0.0 <= p["recall"]["mug"] <= 1.0 for p in points)
    # two points four times apart are two doublings: the slope is half their difference
    slope = (points[1]["auc"]["mug"] - points[0]["auc"]["mug"]) / 2
    assert doc["fits"]["mug"]["per_doubling"] == pytest.approx(slope, abs=1e-9)
    assert doc["fits"]["mug"]["target"] == 0.75
    assert png.stat().st_size > 0
    assert "per doubling" in capsys.readouterr().out

    # A rerun keeps the points whose weights, data and looks match (a marked figure survives) ...
    points[0]["auc"]["mug"] = 0.123
    out.write_text(json.dumps(doc))
    assert example.main(argv) == 0
    assert json.loads(out.read_text())["points"][0]["auc"]["mug"] == 0.123
    # The data are known by their ground truth: a copy elsewhere resumes too ...
    moved = tmp_path / "moved"
    shutil.copytree(tiny_dataset, moved)
    assert example.main([str(moved), *argv[1:]]) == 0
    doc = json.loads(out.read_text())
    assert doc["points"][0]["auc"]["mug"] == 0.123 and doc["data"] == str(moved)
    # ... and it decodes again when the setting changed.
    assert example.main([*argv, "--max-images", "1"]) == 0
    assert json.loads(out.read_text())["points"][0]["auc"]["mug"] != 0.123


@pytest.mark.parametrize(
    "argv",
    [
        ["--point", "x"],
        ["--point", "0=kosnet-small", "--point", "10=kosnet-small"],
        ["--point", "10=kosnet-small"],
        ["--point", "1=kosnet-small", "--point", "2=kosnet-small", "--target", "mug=2"],
        ["--point", "1=kosnet-small", "--point", "2=kosnet-small", "--zoom", "auto"],
        ["--point", "1=kosnet-small", "--point", "2=kosnet-small", "--fit-last", "1"],
        ["--point", "1=kosnet-small", "--point", "2=nope"],
    ],
)
def test_learning_curve_reports_bad_arguments_in_one_line(argv, capsys, tiny_dataset):
    assert load_example("learning_curve").main([str(tiny_dataset), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("learning_curve: error:") and "\n" not in err


# ---- examples/edge_refine.py -------------------------------------------------------------------------


def test_edge_refine_draws_the_outlines_and_the_score_it_maximised(tmp_path, capsys):
    example = load_example("edge_refine")
    out = tmp_path / "edges.png"
    assert example.main(["--weights", "kosnet-kp7-small", "--rows", "2", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    import cv2

    picture = cv2.imread(str(out))
    assert picture is not None and picture.shape[0] > 200
    rows = [line for line in printed.splitlines() if ": network " in line]
    assert 1 <= len(rows) <= 2
    for line in rows:  # the printed scale is the one the distances say: network / refined
        found = re.findall(r"network (\d+) mm, refined (\d+) mm \(scale ([\d.]+)\)", line)
        d0, d1, s = (float(v) for v in found[0])
        assert d0 / s == pytest.approx(d1, abs=1.5)  # both printed to the millimetre


def test_edge_refine_refuses_bad_arguments(capsys, dope_weights):
    example = load_example("edge_refine")
    for argv in (["--rows", "0"], ["--weights", str(dope_weights)], ["--index", "99"]):
        with pytest.raises(SystemExit) as err:
            example.main(argv)
        assert err.value.code == 2
    assert example.main(["--prior-weight", "-1"]) == 2
    assert "edge_refine.prior_weight" in capsys.readouterr().err


def test_fit_decode_labels_each_zoom_as_the_zoom_flag_reads_it():
    from kosnet.decode.zoom import parse_zoom

    example = load_example("fit_decode")
    for text in ("off", "1.4,1.8", "1.4,1.8,mirror", "1.4,roll15", "1.4,1.8,mirror,roll15,roll30", "mirror"):
        label = example._zoom_label(parse_zoom(text))
        assert label == text and parse_zoom(label) == parse_zoom(text)


# ---- examples/average_weights.py ---------------------------------------------------------------------


def _save_seeded(path, seed, objects=("mug", "plate")):
    import torch

    from kosnet.model import build
    from kosnet.model.weights import save_weights

    torch.manual_seed(seed)
    save_weights(build("kosnet-kp2", "small", objects), path, input_size=(128, 128), data_seeds={"s": seed})
    return path


def test_average_weights_writes_the_mean_network_with_its_provenance(tmp_path, capsys, tiny_dataset):
    import torch

    from kosnet.model.weights import load_weights, read_weights_meta

    a = _save_seeded(tmp_path / "a.safetensors", 1)
    b = _save_seeded(tmp_path / "b.safetensors", 2)
    out = tmp_path / "avg.safetensors"
    argv = [str(out), str(a), str(b), "--factors", "1,3", "--decode-from", "kosnet-kp7-small"]
    assert load_example("average_weights").main(argv) == 0
    assert "BatchNorm statistics averaged too" in capsys.readouterr().out
    avg, meta = load_weights(out)  # the sha256 of the new file is in its sidecar
    (net_a, meta_a), (net_b, meta_b) = load_weights(a), load_weights(b)
    floats = [k for k, v in avg.state_dict().items() if v.is_floating_point()]
    assert sum(not torch.equal(net_a.state_dict()[k], net_b.state_dict()[k]) for k in floats) > 50
    for key in floats:
        want = (net_a.state_dict()[key] + 3 * net_b.state_dict()[key]) / 4
        torch.testing.assert_close(avg.state_dict()[key], want, rtol=1e-6, atol=1e-7)
    assert [(e["sha256"], e["factor"], e["data_seeds"]) for e in meta["averaged_from"]] == [
        (meta_a["sha256"], 1.0, {"s": 1}),
        (meta_b["sha256"], 3.0, {"s": 2}),
    ]
    shipped = read_weights_meta(EXAMPLES.parent / "kosnet" / "weights" / "kosnet-kp7-small.safetensors")
    assert meta["zoom"] == shipped["zoom"] and meta["decode"] == shipped["decode"]
    assert meta["decode_from"] == {"source": "kosnet-kp7-small", "copied": ["decode", "zoom", "edge_refine"]}
    assert meta["train_command"].startswith("python examples/average_weights.py") and "bn_update" not in meta
    assert meta["data_seeds"] is None  # no data was read
    # With training images the BatchNorm statistics are estimated again; the weights stay the mean.
    mugs = [_save_seeded(tmp_path / f"mug{seed}.safetensors", seed, ("mug",)) for seed in (1, 2)]
    argv = [str(out), *map(str, mugs)]
    assert load_example("average_weights").main(argv) == 0
    avg, meta = load_weights(out)
    assert meta["decode_from"] == {"source": str(mugs[0]), "copied": []}
    argv += ["--bn-data", str(tiny_dataset), "--bn-images", "4", "--uncertainty", "spike", "--seed", "3"]
    assert load_example("average_weights").main(argv) == 0
    assert "BatchNorm statistics from 1 images" in capsys.readouterr().out
    bn, meta = load_weights(out)
    assert meta["bn_update"]["images"] == 1 and "zoom" not in meta  # the tiny set has one image
    assert meta["data_seeds"]["augment_seed"] == 3 and meta["data_seeds"]["root"] == str(tiny_dataset)
    assert meta["bn_update"]["augment"] is True  # the paper's augmentation, as kosnet train's default
    changed = [k for k, v in bn.state_dict().items() if not torch.equal(v, avg.state_dict()[k])]
    assert changed and all("running_" in k or "num_batches" in k for k in changed)
    # --no-augment reaches the data: other statistics than under the augmentation.
    assert load_example("average_weights").main([*argv, "--no-augment"]) == 0
    plain, meta = load_weights(out)
    assert meta["bn_update"]["augment"] is False
    means = [k for k in plain.state_dict() if "running_mean" in k]
    assert any(not torch.equal(plain.state_dict()[k], bn.state_dict()[k]) for k in means)


@pytest.mark.parametrize(
    "argv, field",
    [
        (["o.txt", "kosnet-small"], "out"),
        (["o.safetensors", "kosnet-small", "--factors", "1,x"], "--factors"),
        (["o.safetensors", "kosnet-small", "dope-small"], "arch"),
        (["o.safetensors", "/nonexistent.safetensors"], "inputs"),
        (["o.safetensors", "kosnet-small", "--bn-images", "4"], "--bn-images"),
        (["o.safetensors", "kosnet-small", "--zoom-p", "0.5"], "--zoom-p"),
        (["o.safetensors", "kosnet-small", "--bn-data", ".", "--bn-images", "0"], "--bn-images"),
        (["o.safetensors", "kosnet-small", "--bn-data", ".", "--seed", "-1"], "--seed"),
        (["o.safetensors", "kosnet-small", "--bn-data", ".", "--zoom-p", "2"], "--zoom-p"),
        (["o.safetensors", "kosnet-small", "--bn-data", ".", "--blur-sigma", "2,1"], "--blur-sigma"),
        (["o.safetensors", "kosnet-small", "--bn-data", ".", "--zoom-range", "1"], "--zoom-range"),
        (["o.safetensors", "kosnet-small", "--bn-data", ".", "--no-augment", "--zoom-p", "1"], "augment"),
        (["o.safetensors", "kosnet-small", "--bn-data", "/nonexistent"], "--bn-data"),
        (["o.safetensors", "kosnet-small", "--decode-from", "nope"], "--decode-from"),
    ],
)
def test_average_weights_reports_bad_input_in_one_line(argv, field, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert load_example("average_weights").main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("average_weights: error:") and field in err and "\n" not in err
    assert not list(tmp_path.iterdir())  # nothing written


def test_average_weights_refuses_to_overwrite_an_input_or_write_under_a_file(tmp_path, capsys):
    a = _save_seeded(tmp_path / "a.safetensors", 1)
    before = a.read_bytes()
    assert load_example("average_weights").main([str(a), str(a)]) == 2
    assert "out: expected a path other than the inputs" in capsys.readouterr().err
    assert a.read_bytes() == before
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert load_example("average_weights").main([str(blocker / "o.safetensors"), str(a)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("average_weights: error: out: cannot write") and "\n" not in err
