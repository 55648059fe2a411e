"""The benchmark runner's target table, on hand-made rows (the suites themselves are not timed here)."""

from __future__ import annotations

import pytest

from benchmarks.__main__ import targets, write_docs


class _StepClock:
    """A clock for the timing loops (``t = clock(); work(); clock() - t``): each start-end pair of
    calls spans the next of ``durations_s`` in turn, and no time passes between pairs."""

    def __init__(self, durations_s: list[float]) -> None:
        self.durations_s, self.calls, self.now = durations_s, 0, 0.0

    def __call__(self) -> float:
        if self.calls % 2:  # the end of a timed call
            self.now += self.durations_s[(self.calls // 2) % len(self.durations_s)]
        self.calls += 1
        return self.now


def _results():
    return {
        "render": [
            {"name": "render", "width": 128, "height": 128, "ratio": 0.8, "images_per_s": 815.0},
            {"name": "render", "width": 640, "height": 480, "ratio": 0.34, "images_per_s": 105.0},
            {"name": "render_rgb_batch", "width": 128, "height": 128, "images_per_s": 900.0},
        ],
        "fusion": [
            {"name": "fuse_4_views", "histogram_ms": 11.2},
            {"name": "track_random_walk", "median_update_ms": 4.2, "growth": 1.04, "frames": 300},
            {"name": "track_constant_velocity", "median_update_ms": 6.5, "growth": 1.05, "frames": 1000},
            {"name": "track_relinearize", "median_update_cpu_ms": 5.0},
        ],
        "model": [
            {
                "kind": "target",
                "name": "paper_400_bf16_speedup_over_fp32",
                "value": 2.4,
                "target": 3.0,
                "met": False,
            },
            {"kind": "info", "name": "small_400_bf16_speedup_over_fp32", "value": 2.7, "note": "n"},
        ],
    }


def test_targets_are_checked_from_the_rows():
    rows = {t["what"]: t for t in targets(_results())}
    assert rows["renderer / bare loop, 128x128"]["met"] and not rows["renderer / bare loop, 640x480"]["met"]
    assert rows["renderer images/s, 128x128"]["measured"] == 815.0
    assert rows["fusion, 4 views, median ms"]["met"]
    assert rows["tracker update (random_walk), median ms"]["met"]
    assert not rows["tracker update (constant_velocity), median ms"]["met"]
    assert rows["tracker growth (constant_velocity), 1000 frames"]["met"]
    assert rows["tracker growth (random_walk), 300 frames"]["met"]  # the frames the row ran (--quick)
    assert not rows["paper_400_bf16_speedup_over_fp32"]["met"]
    assert "small_400_bf16_speedup_over_fp32" not in rows  # an info row, not a target
    assert not any("relinearize" in k for k in rows)  # sweep rows are not targets
    assert targets({}) == []


def test_written_page_has_the_machine_and_the_target_table(tmp_path):
    page = tmp_path / "performance.md"
    write_docs(page, _results(), {"cores": 2}, ["--quick"], 12.0)
    text = page.read_text()
    assert "python -m benchmarks --quick" in text and "- cores: 2" in text
    assert "| renderer / bare loop, 640x480 | 0.34 | >= 0.6 | **not met** |" in text
    assert "## render" in text and "## fusion" in text
    assert "- small_400_bf16_speedup_over_fp32: 2.7 (n)" in text


def _fwd(config, precision, latency_ms, gflops_per_s):
    return {
        "kind": "forward",
        "arch": "kosnet-kp2",
        "config": config,
        "size": 400,
        "precision": precision,
        "latency_ms": latency_ms,
        "achieved_gflops_per_s": gflops_per_s,
        "ratio_to_fp32_matmul": gflops_per_s / 300.0,
    }


def test_model_targets_hold_the_paper_config_to_3x_and_report_the_small_one():
    from benchmarks.bench_model import _targets

    rows = [
        _fwd("paper", "fp32", 2000.0, 220.0),
        _fwd("paper", "bf16", 500.0, 880.0),
        _fwd("small", "fp32", 100.0, 115.0),
        _fwd("small", "bf16", 40.0, 290.0),
    ]
    out = {r["name"]: r for r in _targets(rows)}
    paper = out["paper_400_bf16_speedup_over_fp32"]
    assert paper["kind"] == "target" and paper["value"] == 4.0 and paper["met"]
    small = out["small_400_bf16_speedup_over_fp32"]
    assert small["kind"] == "info" and small["value"] == 2.5 and "met" not in small
    assert out["small_400_fp32_flop_rate_vs_fp32_matmul"]["kind"] == "target"
    rows[1]["latency_ms"] = 800.0  # 2.5x: the paper config's target fails
    assert not {r["name"]: r for r in _targets(rows)}["paper_400_bf16_speedup_over_fp32"]["met"]


def test_emulated_bf16_reports_its_matmul_ratio_instead_of_the_3x_target():
    from benchmarks.bench_model import _targets

    rows = [_fwd("paper", "fp32", 2000.0, 220.0), _fwd("small", "fp32", 100.0, 115.0)]  # no bf16 rows
    out = {r["name"]: r for r in _targets(rows, native=False, bf16_matmul_ratio=0.012)}
    emulated = out["bf16_emulated_matmul_vs_fp32"]
    assert emulated["kind"] == "info" and emulated["value"] == 0.012 and "emulated" in emulated["note"]
    assert "paper_400_bf16_speedup_over_fp32" not in out
    assert out["paper_400_fp32_flop_rate_vs_fp32_matmul"]["kind"] == "target"
    assert "bf16_emulated_matmul_vs_fp32" not in {r["name"] for r in _targets(rows)}  # native: no row


def test_elementwise_rows_time_relu_in_both_precisions():
    from benchmarks.bench_model import _elementwise

    rows = _elementwise(3, _StepClock([0.002]))  # every timed call takes 2 ms on this clock
    assert [r["precision"] for r in rows] == ["fp32", "bf16"]
    assert all(r["kind"] == "elementwise" and r["latency_ms"] == pytest.approx(2.0) for r in rows)
    n = 16 * 400 * 400  # read and written once each: 4 bytes a value in fp32, 2 in bf16
    assert [r["gb_per_s"] for r in rows] == pytest.approx([2 * n * 4 / 0.002 / 1e9, 2 * n * 2 / 0.002 / 1e9])


def test_fold_rows_time_the_unfolded_and_folded_network_in_turn():
    from benchmarks.bench_model import _fold_ab

    # The calls alternate unfolded, folded: on a clock where they take 3 and 1 ms, each network must
    # get its own time (a swapped or merged attribution would not give 3.0 and 1.0).
    row = _fold_ab("small", "kosnet-kp2", 64, "fp32", 2, _StepClock([0.003, 0.001]))
    assert row["kind"] == "fold"
    assert (row["unfolded_ms"], row["folded_ms"], row["speedup"]) == pytest.approx((3.0, 1.0, 3.0))


def test_predict_rows_time_one_look_beside_the_second_looks():
    from benchmarks.bench_decode import _predict_rows

    rows = _predict_rows(True)
    looks = [r["looks"] for r in rows]
    assert looks[:2] == ["one look", "zoom 1.4,1.8"] and looks[2].endswith("(shipped)")
    # what the sidecar adds (the edge refinement, the crossings, mirrored looks) is timed without it too
    shipped = looks[2].removesuffix(" (shipped)")
    assert all(k.startswith(shipped.removesuffix(",mirror"))
               and (k.endswith(", no edge refinement") or k.endswith(", no crossings")) for k in looks[3:])
    assert len(looks) == len(set(looks)) <= 6
    assert all(r["detections"] == 3 for r in rows)  # the three rendered mugs
    assert rows[0]["ratio_to_one_look"] == 1.0 and all(r["median_ms"] > 0 for r in rows)
