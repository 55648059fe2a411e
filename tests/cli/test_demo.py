"""`kosnet demo`: its recording is checked before any work and never left half-written."""

import numpy as np
import pytest

from kosnet.cli.main import Terminated, main
from kosnet.errors import KosnetError


def _no_work(*_args, **_kwargs):
    raise AssertionError("the demo started working before it checked demo.rrd")


def test_a_directory_at_demo_rrd_is_refused_before_any_work(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr("kosnet.decode.predictor.Predictor", _no_work)
    monkeypatch.setattr("kosnet.demo.demo_views", _no_work)
    (tmp_path / "demo.rrd").mkdir()
    assert main(["demo", "--out", str(tmp_path), "--views", "2"]) == 2
    err = capsys.readouterr().err.strip()
    expected = f"demo.rrd: expected a .rrd file, found a directory: {tmp_path / 'demo.rrd'}"
    assert err == f"kosnet demo: error: {expected}"
    assert [p.name for p in tmp_path.iterdir()] == ["demo.rrd"]


@pytest.mark.parametrize(
    ("exc", "status", "stderr"),
    [
        (KeyboardInterrupt(), 130, "kosnet demo: interrupted"),
        (Terminated(), 143, "kosnet demo: terminated"),
        (KosnetError("image: broken"), 2, "kosnet demo: error: image: broken"),
    ],
)
def test_an_interrupted_or_failed_demo_leaves_no_recording_behind(
    tmp_path, monkeypatch, capsys, exc, status, stderr
):
    from kosnet.demo import DemoView
    from kosnet.geometry import CameraIntrinsics

    partial = tmp_path / "demo.rrd.partial"

    class StopsInTheMiddle:
        def __init__(self, weights):
            pass

        def object_model(self, name):
            pass

        def predict(self, *args, **kwargs):
            assert partial.is_file(), "the recording is open while the views are detected"
            raise exc

    def views(cfg, obj):
        camera = CameraIntrinsics(60.0, 60.0, 31.5, 31.5, 64, 64)
        return np.eye(4), [DemoView("cam0", camera, np.eye(4), np.eye(4), np.zeros((64, 64, 3), np.uint8))]

    monkeypatch.setattr("kosnet.decode.predictor.Predictor", StopsInTheMiddle)
    monkeypatch.setattr("kosnet.demo.demo_views", views)
    assert main(["demo", "--out", str(tmp_path), "--views", "2"]) == status
    assert capsys.readouterr().err.strip() == stderr
    assert list(tmp_path.iterdir()) == []
