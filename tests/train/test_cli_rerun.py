"""``kosnet train --rerun OUT.rrd``: a path the recording cannot be published to is refused up front."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import pytest

from kosnet.train import cli


def _parse(argv):
    parser = argparse.ArgumentParser(prog="kosnet train")
    cli.add_arguments(parser)
    return parser.parse_args(argv)


def _targets(tmp_path: Path) -> list[tuple[Path, str]]:
    (tmp_path / "adir").mkdir()
    (tmp_path / "afile").write_bytes(b"")
    found = [
        (tmp_path / "adir", "expected a .rrd file, found a directory"),
        (tmp_path / "afile" / "t.rrd", "is not a folder"),
    ]
    if os.path.isdir("/proc/self"):  # refuses new files even to root
        found.append((Path("/proc/kosnet_test_train.rrd"), "cannot create"))
    return found


def test_an_unwritable_rerun_path_is_refused_before_training(tmp_path, monkeypatch, capsys):
    calls = []

    def dataset(*args, **kwargs):
        calls.append(args)
        raise AssertionError("the dataset was opened before --rerun was checked")

    monkeypatch.setattr("kosnet.data.dataset.BopKosDataset", dataset)
    for target, problem in _targets(tmp_path):
        out = tmp_path / "run"
        argv = ["--data", "d", "--out", str(out), "--steps", "2", "--batch-size", "2", "--no-progress"]
        assert cli.run(_parse([*argv, "--input-size", "32x32", "--rerun", str(target)])) == 2, target
        err = capsys.readouterr().err.strip()
        assert err.startswith("kosnet train: error: --rerun: ") and problem in err and "\n" not in err, err
        assert str(target) in err
        assert not out.exists() and not Path(f"{target}.partial").exists()
    assert calls == []


def test_the_library_names_its_rerun_argument(tmp_path):
    from kosnet.errors import KosnetError
    from kosnet.train.recorder import TrainingRecorder

    with pytest.raises(KosnetError, match="^rerun: expected a .rrd file, found a directory") as info:
        TrainingRecorder(tmp_path, ("mug",))
    assert info.value.field == "rerun" and list(tmp_path.iterdir()) == []
