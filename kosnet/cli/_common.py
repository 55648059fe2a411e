"""Helpers shared by the sub-commands: JSON output, progress bars, image reading."""

from __future__ import annotations

import json
import sys
from collections.abc import Iterable
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from kosnet.errors import DataError

T = TypeVar("T")

__all__ = ["print_json", "progress", "read_rgb", "parse_color", "add_zoom_argument", "zoom_from_args"]


def print_json(doc: Any) -> None:
    """Print a JSON document to stdout (numpy converted; NaN refused)."""
    from kosnet.schema.jsonio import dumps

    sys.stdout.write(dumps(doc, indent=2) + "\n")


def progress(items: Iterable[T], *, desc: str, total: int | None = None, unit: str = "it") -> Iterable[T]:
    """A tqdm progress bar on stderr (silent when stderr is not a terminal and CI is set)."""
    from tqdm import tqdm

    # disable=None: a bar on a terminal, nothing in a log file or CI.
    return tqdm(
        items,
        desc=desc,
        total=total,
        unit=unit,
        file=sys.stderr,
        dynamic_ncols=True,
        leave=False,
        disable=None,
    )


def read_rgb(path: str | Path) -> np.ndarray:
    """Read a colour image file as (H, W, 3) uint8 RGB (alpha dropped); one-line errors for unreadable,
    gray, two-channel or non-8-bit files."""
    import cv2

    p = Path(path)
    if p.is_dir():
        raise DataError(f"image: expected an image file, found a directory: {p}", field="image")
    if not p.is_file():
        raise DataError(f"image: {p} does not exist", field="image")
    img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DataError(f"image: cannot read {p} as an image", field="image")
    if img.dtype != np.uint8:
        raise DataError(f"image: {p} has dtype {img.dtype}; expected 8-bit colour", field="image")
    channels = 1 if img.ndim == 2 else img.shape[2]
    if channels not in (3, 4):
        # The networks are trained on colour: a gray image is refused rather than silently replicated.
        raise DataError(
            f"image: {p} has {channels} channel(s); "
            "expected colour (3 channels, or 4 with alpha, which is dropped)",
            field="image",
        )
    return np.ascontiguousarray(img[..., 2::-1])


def parse_color(text: str, field: str) -> tuple[float, float, float]:
    """``"r,g,b"`` with components in [0, 1]."""
    from kosnet.errors import KosnetError, field_error

    try:
        parts = tuple(float(x) for x in text.split(","))
    except ValueError:
        raise field_error(KosnetError, field, "r,g,b in [0, 1]", text) from None
    if len(parts) != 3 or not all(0.0 <= p <= 1.0 for p in parts):
        raise field_error(KosnetError, field, "r,g,b in [0, 1]", text)
    return parts  # type: ignore[return-value]


def dumps_line(doc: Any) -> str:
    """One compact JSON line."""
    return json.dumps(doc, allow_nan=False, separators=(",", ":"))


def add_zoom_argument(p: Any) -> None:
    """``--zoom``: the second looks of :mod:`kosnet.decode.zoom` (the weights' own setting by default)."""
    p.add_argument(
        "--zoom",
        default="auto",
        metavar="auto|off|Z1,Z2[,mirror][,rollA]",
        help="second looks through crops magnified Z1, Z2, ... times around each detection, with "
        "'mirror' through the image flipped left to right too (mirror-symmetric objects), and with "
        "'rollA' through crops turned by -A and +A degrees (auto: the weights' sidecar setting; off: "
        "one look; docs/decoding.md)",
    )


def add_refine_argument(p: Any) -> None:
    """``--edge-refine``: the distance refinement of :mod:`kosnet.decode.refine` (default: the sidecar's)."""
    p.add_argument(
        "--edge-refine",
        default="auto",
        metavar="auto|off|W",
        help="refine each distance by fitting the rendered silhouette to the image's edges, keeping the "
        "network's distance with prior weight W (auto: the weights' sidecar setting; off: none; "
        "docs/decoding.md)",
    )


def refine_from_args(args: Any) -> Any:
    """``--edge-refine`` as an :class:`~kosnet.decode.refine.EdgeRefineConfig`, or None for the sidecar's."""
    from kosnet.decode.refine import MAX_PRIOR_WEIGHT, EdgeRefineConfig
    from kosnet.errors import KosnetError, field_error

    text = str(getattr(args, "edge_refine", "auto")).strip().lower()
    if text == "auto":
        return None
    if text == "off":
        return EdgeRefineConfig()
    try:
        weight = float(text)
        return EdgeRefineConfig(enabled=True, prior_weight=weight)
    except (ValueError, KosnetError):
        expected = f"auto, off or a prior weight in [0, {MAX_PRIOR_WEIGHT:g}]"
        raise field_error(KosnetError, "--edge-refine", expected, text) from None


def zoom_from_args(args: Any) -> Any:
    """``--zoom`` as a :class:`~kosnet.decode.zoom.ZoomConfig`, or None for the sidecar's setting."""
    from kosnet.decode.zoom import parse_zoom

    return parse_zoom(getattr(args, "zoom", "auto"))
