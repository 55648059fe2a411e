"""Smoke tests of the uncertainty example and benchmark with tiny arguments."""

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def load(path):
    spec = importlib.util.spec_from_file_location(path.stem, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_fd_azimuth_sweep_example(tmp_path, capsys):
    example = load(ROOT / "examples" / "fd_azimuth_sweep.py")
    out = tmp_path / "sweep.png"
    assert example.main(["--frames", "8", "--size", "64", "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "wrote" in capsys.readouterr().out


def test_fd_azimuth_sweep_hidden_frames_are_wider():
    example = load(ROOT / "examples" / "fd_azimuth_sweep.py")
    data = example.sweep(8, 20.0, 0.5, 96, (0.45, 0.5, 0.55))
    hidden = data["handle_px"] == 0
    assert hidden.any() and (~hidden).any()
    assert data["fd"][hidden].min() > 3 * data["fd"][~hidden].max()


def test_benchmark_quick():
    from benchmarks.bench_uncertainty import run

    rows = run(quick=True)
    assert rows and all(r["renders_per_sample"] == 12 and r["seconds_per_sample"] > 0 for r in rows)
