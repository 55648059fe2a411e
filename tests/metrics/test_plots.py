"""The PNG plot helpers write real PNGs atomically (Agg canvas, no pyplot)."""

from __future__ import annotations

import math
import os

import numpy as np

from kosnet.metrics import reliability_diagram
from kosnet.metrics.plots import plot_accuracy_curves, plot_histogram, plot_reliability

PNG = b"\x89PNG\r\n\x1a\n"


def test_plots_write_pngs(tmp_path):
    plot_accuracy_curves({"mug": [0.01, 0.02, np.inf], "can": [0.05]}, tmp_path / "add.png")
    plot_reliability(reliability_diagram([0.1, 0.8, 0.9], [False, True, True], 5), tmp_path / "rel.png")
    plot_histogram(np.arange(72.0), tmp_path / "az.png", true_angle=math.pi, title="azimuth")
    plot_histogram(np.ones(36), tmp_path / "el.png", circular=False)
    for name in ("add.png", "rel.png", "az.png", "el.png"):
        assert (tmp_path / name).read_bytes()[:8] == PNG
    assert sorted(os.listdir(tmp_path)) == ["add.png", "az.png", "el.png", "rel.png"]
