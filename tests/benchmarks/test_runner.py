"""The benchmark runner's target table, on hand-made rows (the suites themselves are not timed here)."""

from __future__ import annotations

from benchmarks.__main__ import targets, write_docs


def _results():
    return {
        "render": [
            {"name": "render", "width": 128, "height": 128, "ratio": 0.8, "images_per_s": 815.0},
            {"name": "render", "width": 640, "height": 480, "ratio": 0.34, "images_per_s": 105.0},
            {"name": "render_rgb_batch", "width": 128, "height": 128, "images_per_s": 900.0},
        ],
        "fusion": [
            {"name": "fuse_4_views", "histogram_ms": 11.2},
            {"name": "track_random_walk", "median_update_ms": 4.2, "growth": 1.04},
            {"name": "track_constant_velocity", "median_update_ms": 6.5, "growth": 1.05},
            {"name": "track_relinearize", "median_update_cpu_ms": 5.0},
        ],
        "model": [
            {
                "kind": "target",
                "name": "small_400_bf16_speedup_over_fp32",
                "value": 2.4,
                "target": 3.0,
                "met": False,
            }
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
    assert not rows["small_400_bf16_speedup_over_fp32"]["met"]
    assert not any("relinearize" in k for k in rows)  # sweep rows are not targets
    assert targets({}) == []


def test_written_page_has_the_machine_and_the_target_table(tmp_path):
    page = tmp_path / "performance.md"
    write_docs(page, _results(), {"cores": 2}, ["--quick"], 12.0)
    text = page.read_text()
    assert "python -m benchmarks --quick" in text and "- cores: 2" in text
    assert "| renderer / bare loop, 640x480 | 0.34 | >= 0.6 | **not met** |" in text
    assert "## render" in text and "## fusion" in text
