"""Paper Fig. 5 style pictures: belief maps over the image, and the angle histograms at the peaks."""

from __future__ import annotations

import io
import math
from pathlib import Path
from typing import Any

import numpy as np

from kosnet.schema.jsonio import write_bytes_atomic

__all__ = ["belief_overlay", "write_overlay", "map_to_image", "belief_layers"]

COLOURS = {"center": (230, 30, 30), "north": (30, 220, 30), "circle": (250, 220, 0)}


def map_to_image(layer: np.ndarray, pred: Any, image_size: tuple[int, int]) -> np.ndarray:
    """Resample an (h, w) output-cell map of the letterboxed input onto the original (W, H) image."""
    import cv2

    W, H = image_size
    in_w, in_h = pred.input_camera.width, pred.input_camera.height
    pad_x, pad_y = pred.pad
    new_w, new_h = max(1, round(W * pred.scale)), max(1, round(H * pred.scale))
    full = cv2.resize(np.clip(layer, 0, 1).astype(np.float32), (in_w, in_h), interpolation=cv2.INTER_LINEAR)
    crop = full[pad_y : pad_y + new_h, pad_x : pad_x + new_w]
    return cv2.resize(crop, (W, H), interpolation=cv2.INTER_LINEAR)


def belief_layers(maps: dict[str, np.ndarray], object_index: int = 0) -> dict[str, np.ndarray]:
    """The centre, north and circle maps (h, w) of one object from a KOSNet output."""
    kp = maps["keypoints"]
    k = kp.shape[0] // max(1, maps["circle"].shape[0])
    return {
        "center": kp[object_index * k],
        "north": kp[object_index * k + 1],
        "circle": maps["circle"][object_index],
    }


def belief_overlay(
    image: np.ndarray, maps: dict[str, np.ndarray], pred: Any, object_index: int = 0
) -> np.ndarray:
    """(H, W, 3) uint8: the image with the centre (red), north (green) and circle (yellow) beliefs blended in.

    ``maps`` are the network-input maps of one image; ``pred`` the
    :class:`~kosnet.decode.predictor.Prediction`
    that maps them back (scale and padding).
    """
    import cv2

    H, W = image.shape[:2]
    out = image.astype(np.float32)
    for name, layer in belief_layers(maps, object_index).items():
        alpha = map_to_image(layer, pred, (W, H))[..., None] * 0.7
        out = out * (1 - alpha) + np.asarray(COLOURS[name], np.float32) * alpha
    img = np.clip(out, 0, 255).astype(np.uint8)
    for det in pred.view.detections:
        c = tuple(int(round(v)) for v in det.center_px)
        cv2.circle(img, c, int(round(det.radius_px)), (250, 220, 0), 1, cv2.LINE_AA)
        if det.north_px is not None:
            cv2.line(img, c, tuple(int(round(v)) for v in det.north_px), (30, 220, 30), 1, cv2.LINE_AA)
    return img


def write_overlay(
    path: Path, image: np.ndarray, pred: Any, predictor: Any, truth_angles: dict[str, float] | None = None
) -> None:
    """Write the overlay and, for the strongest detection, its three angle histograms as one PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(10, 4), dpi=100)
    ax = fig.add_axes([0.0, 0.0, 0.45, 1.0])
    if "keypoints" in pred.maps:
        ax.imshow(belief_overlay(image, pred.maps, pred))
    else:
        ax.imshow(image)
    ax.set_axis_off()
    dets = sorted(pred.view.detections, key=lambda d: -d.score)
    if dets:
        d = dets[0]
        for i, (name, hist, lo, hi) in enumerate(
            [
                ("elevation", d.elevation_hist, -90, 90),
                ("azimuth", d.azimuth_hist, 0, 360),
                ("inplane_x", d.inplane_x_hist, 0, 360),
            ]
        ):
            a = fig.add_axes([0.52, 0.72 - 0.3 * i, 0.45, 0.22])
            h = np.asarray(hist, dtype=np.float64)
            centres = lo + (np.arange(h.size) + 0.5) * (hi - lo) / h.size
            a.bar(centres, h / max(h.max(), 1e-12), width=(hi - lo) / h.size, color="tab:red")
            if truth_angles and name in truth_angles:
                a.axvline(
                    math.degrees(truth_angles[name]) % 360 if hi == 360 else math.degrees(truth_angles[name]),
                    color="tab:blue",
                )
            a.set_xlim(lo, hi)
            a.set_yticks([])
            a.set_title(f"{name} (deg)", fontsize=8)
            a.tick_params(labelsize=7)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    try:
        fig.savefig(buf, format="png")
    finally:
        plt.close(fig)
    write_bytes_atomic(path, buf.getvalue())  # temporary file, fsync, os.replace
