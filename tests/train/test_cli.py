"""``kosnet train`` arguments and run(), with the BOP dataset replaced by the synthetic one."""

from __future__ import annotations

import argparse
import importlib
import json
import sys
import types

import pytest

from kosnet.model.precision import native_bf16
from kosnet.train import cli

from .synthetic import SyntheticKosDataset


@pytest.fixture
def fake_dataset(monkeypatch):
    """Stand in for kosnet.data.dataset.BopKosDataset and record how it was called."""
    calls = []

    def factory(root, split, *, arch, objects, input_size, stride, uncertainty, augment, seed):
        calls.append(
            dict(
                root=root,
                split=split,
                arch=arch,
                objects=objects,
                input_size=input_size,
                stride=stride,
                uncertainty=uncertainty,
                augment=augment,
                seed=seed,
            )
        )
        data = SyntheticKosDataset(4, input_size, arch, objects=objects or ("mug",))
        return data

    try:
        importlib.import_module("kosnet.data")
    except ImportError:
        monkeypatch.setitem(sys.modules, "kosnet.data", types.ModuleType("kosnet.data"))
    module = types.ModuleType("kosnet.data.dataset")
    module.BopKosDataset = factory
    monkeypatch.setitem(sys.modules, "kosnet.data.dataset", module)
    return calls


def _parse(argv):
    parser = argparse.ArgumentParser(prog="kosnet train")
    cli.add_arguments(parser)
    return parser.parse_args(argv)


def test_train_command_runs_and_resumes(tmp_path, fake_dataset, capsys):
    out = tmp_path / "out"
    argv = [
        "--data",
        str(tmp_path / "data"),
        "--out",
        str(out),
        "--arch",
        "dope",
        "--steps",
        "2",
        "--batch-size",
        "2",
        "--input-size",
        "32x32",
        "--precision",
        "fp32",
        "--no-progress",
        "--json",
        "--loss-weight",
        "beliefs=2",
        "--uncertainty",
        "spike",
    ]
    assert cli.run(_parse(argv)) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["step"] == 2 and summary["resumed_from"] == 0
    assert fake_dataset[0] == dict(
        root=str(tmp_path / "data"),
        split=None,
        arch="dope",
        objects=None,
        input_size=(32, 32),
        stride=8,
        uncertainty="spike",
        augment=True,
        seed=0,
    )
    meta = json.loads((out / "model.json").read_text())
    assert meta["arch"] == "dope" and meta["train_config"]["loss_weights"] == {"beliefs": 2.0}
    assert meta["train_command"].startswith("kosnet")
    assert meta["data_seeds"] == {
        "root": str(tmp_path / "data"),
        "split": None,
        "render_seed": None,
        "augment_seed": 0,
    }
    argv[argv.index("2")] = "3"
    assert cli.run(_parse(argv)) == 0
    assert json.loads(capsys.readouterr().out)["resumed_from"] == 2


def test_init_supplies_arch_config_objects_and_size(tmp_path, fake_dataset, capsys):
    first = [
        "--data",
        "d",
        "--out",
        str(tmp_path / "a"),
        "--arch",
        "kosnet-kp7",
        "--objects",
        "can",
        "--steps",
        "1",
        "--batch-size",
        "2",
        "--input-size",
        "32x24",
        "--no-progress",
    ]
    assert cli.run(_parse(first)) == 0
    second = [
        "--data",
        "real",
        "--out",
        str(tmp_path / "b"),
        "--init",
        str(tmp_path / "a" / "model.safetensors"),
        "--steps",
        "1",
        "--batch-size",
        "2",
        "--no-progress",
    ]
    assert cli.run(_parse(second)) == 0
    call = fake_dataset[-1]
    assert call["arch"] == "kosnet-kp7" and call["objects"] == ("can",) and call["input_size"] == (32, 24)
    used = "bf16" if native_bf16("cpu") else "fp32"  # no --precision: auto
    assert f"trained kosnet-kp7/small in {used} to step 1" in capsys.readouterr().out


def test_init_takes_a_shipped_name_like_predict_eval_and_demo(tmp_path, fake_dataset, capsys):
    argv = ["--data", "d", "--out", str(tmp_path / "o"), "--init", "kosnet-small", "--steps", "1"]
    argv += ["--batch-size", "2", "--input-size", "32x32", "--precision", "fp32", "--no-progress", "--json"]
    assert cli.run(_parse(argv)) == 0, capsys.readouterr().err
    call = fake_dataset[-1]
    assert call["arch"] == "kosnet-kp2" and call["objects"] == ("mug", "plate")  # from its sidecar
    meta = json.loads((tmp_path / "o" / "model.json").read_text())
    assert meta["train_config"]["init"].endswith("kosnet/weights/kosnet-small.safetensors")


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--input-size", "30x30"], "input_size"),
        (["--loss-weight", "azimuth"], "loss_weight"),
        (["--init", "missing.safetensors"], "--init: 'missing.safetensors' is neither a shipped name"),
        (["--lr", "-1"], "lr"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(tmp_path, fake_dataset, capsys, extra, message):
    argv = ["--data", "d", "--out", str(tmp_path / "o"), "--steps", "1", "--no-progress", *extra]
    assert cli.run(_parse(argv)) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("kosnet train: error:") and message in err and "\n" not in err


def test_steps_and_epochs_are_exclusive():
    with pytest.raises(SystemExit):
        _parse(["--data", "d", "--out", "o", "--steps", "1", "--epochs", "2"])
    args = _parse(["--data", "d", "--out", "o"])
    assert cli.config_from_args(args, ("mug",), None).epochs == 60.0


@pytest.mark.parametrize(
    ("extra", "field"),
    [
        (["--angle-ce", "-1"], "angle_ce"),
        (["--angle-ce", "nan"], "angle_ce"),
        (["--angle-ce", "0.1", "--arch", "dope"], "angle_ce: the DOPE baseline has no angle heads"),
        (["--rerun-every", "0"], "rerun_every"),
        (["--snapshot-every", "0"], "snapshot_every"),
    ],
)
def test_bad_angle_ce_and_rerun_every_are_one_line_errors(tmp_path, fake_dataset, capsys, extra, field):
    argv = ["--data", "d", "--out", str(tmp_path / "o"), "--steps", "1", "--batch-size", "2"]
    argv += ["--input-size", "32x32", "--no-progress", "--rerun", str(tmp_path / "t.rrd"), *extra]
    assert cli.run(_parse(argv)) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and field in err, err


def test_angle_ce_and_rerun_reach_the_run(tmp_path, fake_dataset, capsys):
    out, rrd = tmp_path / "o", tmp_path / "t.rrd"
    argv = ["--data", "d", "--out", str(out), "--steps", "2", "--batch-size", "2", "--input-size", "32x32"]
    argv += ["--no-progress", "--angle-ce", "0.5", "--rerun", str(rrd), "--rerun-every", "1"]
    assert cli.run(_parse(argv)) == 0
    meta = json.loads((out / "model.json").read_text())
    assert meta["train_config"]["angle_ce"] == 0.5
    assert "azimuth_ce" in meta["metrics"]["final_losses"] and rrd.is_file()


def test_blur_sigma_reaches_the_dataset_and_bad_values_are_one_line_errors(tmp_path, fake_dataset, capsys):
    from kosnet.data.augment import AugmentConfig

    argv = ["--data", "d", "--out", str(tmp_path / "o"), "--steps", "1", "--batch-size", "2"]
    argv += ["--input-size", "32x32", "--no-progress"]
    assert cli.run(_parse([*argv, "--blur-sigma", "0.1,0.64"])) == 0
    assert fake_dataset[-1]["augment"] == AugmentConfig(blur_sigma_range=(0.1, 0.64))
    assert cli.run(_parse([*argv, "--steps", "2"])) == 0
    assert fake_dataset[-1]["augment"] is True  # the paper's defaults
    for bad in ("0.5", "1,0.5", "0,1", "a,b"):
        assert cli.run(_parse([*argv, "--out", str(tmp_path / "bad"), "--blur-sigma", bad])) == 2
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and "blur_sigma" in err, err


def test_zoom_flags_reach_the_dataset_and_bad_values_are_one_line_errors(tmp_path, fake_dataset, capsys):
    from kosnet.data.augment import AugmentConfig

    argv = ["--data", "d", "--out", str(tmp_path / "o"), "--steps", "1", "--batch-size", "2"]
    argv += ["--input-size", "32x32", "--no-progress"]
    zoom = ["--zoom-p", "0.5", "--zoom-range", "1.2,1.8", "--blur-sigma", "0.1,0.64"]
    assert cli.run(_parse([*argv, *zoom])) == 0
    expected = AugmentConfig(blur_sigma_range=(0.1, 0.64), zoom_p=0.5, zoom_range=(1.2, 1.8))
    assert fake_dataset[-1]["augment"] == expected
    assert cli.run(_parse([*argv, "--out", str(tmp_path / "f"), "--flip-p", "0.5"])) == 0
    assert fake_dataset[-1]["augment"] == AugmentConfig(flip_p=0.5)
    for flag, bad, field in (("--zoom-p", "1.5", "zoom_p"), ("--zoom-range", "0.5,2", "zoom_range"),
                             ("--zoom-range", "x", "zoom_range"), ("--flip-p", "-0.1", "flip_p")):
        assert cli.run(_parse([*argv, "--out", str(tmp_path / "bad"), flag, bad])) == 2
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and field in err, err


def test_snapshot_every_reaches_the_run(tmp_path, fake_dataset, capsys):
    out = tmp_path / "o"
    argv = ["--data", "d", "--out", str(out), "--steps", "3", "--batch-size", "2", "--input-size", "32x32"]
    assert cli.run(_parse([*argv, "--no-progress", "--snapshot-every", "2"])) == 0
    assert sorted(f.name for f in out.glob("model_step*.safetensors")) == ["model_step000002.safetensors"]
    meta = json.loads((out / "model_step000002.json").read_text())
    assert meta["metrics"]["steps"] == 2 and meta["snapshot_of_steps"] == 3


def test_objects_with_spaces_after_the_commas_are_read_as_render_reads_them(tmp_path, fake_dataset, capsys):
    from kosnet.data.generator import parse_objects

    argv = ["--data", "d", "--out", str(tmp_path / "o"), "--steps", "1", "--batch-size", "2"]
    argv += ["--input-size", "32x32", "--no-progress", "--json", "--objects", " mug, plate ,"]
    assert cli.run(_parse(argv)) == 0, capsys.readouterr().err  # was "found ' plate'"
    assert fake_dataset[-1]["objects"] == ("mug", "plate") == parse_objects(" mug, plate ,")
    meta = json.loads((tmp_path / "o" / "model.json").read_text())
    assert meta["objects"] == ["mug", "plate"]
