"""Backgrounds: procedural random textures and the user's own photographs.

Procedural images stand in for Open Images (DESIGN: nothing can be downloaded): value noise,
gradients, random shapes and stripes, all drawn from a ``numpy.random.Generator`` so that a seed
gives the same bytes. Every function returns HxWx3 uint8 RGB with row 0 at the top.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from kosnet.errors import DataError, RenderError, field_error

__all__ = ["procedural_background", "fit_image", "ImageFolderBackgrounds", "BACKGROUND_KINDS"]

BACKGROUND_KINDS = ("noise", "gradient", "shapes", "stripes")
IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")


def _check_size(width: int, height: int) -> tuple[int, int]:
    for name, v in (("width", width), ("height", height)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or int(v) < 1:
            raise field_error(RenderError, name, "a positive integer", v)
    return int(width), int(height)


def _random_color(rng: np.random.Generator) -> np.ndarray:
    return rng.uniform(0.0, 1.0, size=3).astype(np.float32)


def _blend(t: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(1 - t) a + t b for an (H, W) map t and two colours: (H, W, 3) float32.

    Built plane by plane and merged: numpy broadcasting over a trailing axis of 3 is several times
    slower than three contiguous planes.
    """
    import cv2

    t = np.ascontiguousarray(t, dtype=np.float32)
    return cv2.merge([t * np.float32(b[c] - a[c]) + np.float32(a[c]) for c in range(3)])


def _noise(rng: np.random.Generator, width: int, height: int) -> np.ndarray:
    """Multi-octave value noise, per channel or mapped onto a two-colour palette; float (H, W, 3)."""
    import cv2

    octaves = int(rng.integers(2, 6))
    base = int(rng.integers(2, 8))
    acc = np.zeros((height, width, 3), dtype=np.float32)
    for o in range(octaves):
        g = base * 2**o
        gw, gh = max(2, round(g * width / max(width, height))), max(2, round(g * height / max(width, height)))
        grid = rng.uniform(0.0, 1.0, size=(gh, gw, 3)).astype(np.float32)
        cv2.scaleAdd(cv2.resize(grid, (width, height), interpolation=cv2.INTER_CUBIC), 0.55**o, acc, dst=acc)
    planes = []
    for plane in cv2.split(acc):  # stretch each channel to [0, 1]
        lo, hi, _, _ = cv2.minMaxLoc(plane)
        planes.append((plane - np.float32(lo)) * np.float32(1.0 / max(hi - lo, 1e-6)))
    if rng.uniform() < 0.5:
        return _blend(planes[0], _random_color(rng), _random_color(rng))
    return cv2.merge(planes)


def _unit_grid(width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (x, y) as float32 (1, W) and (H, 1) rows/columns (broadcast, not materialised)."""
    return (
        np.arange(width, dtype=np.float32)[None, :],
        np.arange(height, dtype=np.float32)[:, None],
    )


def _gradient(rng: np.random.Generator, width: int, height: int) -> np.ndarray:
    x, y = _unit_grid(width, height)
    x, y = x / max(width - 1, 1), y / max(height - 1, 1)
    if rng.uniform() < 0.5:
        ang = rng.uniform(0.0, 2.0 * math.pi)
        t = math.cos(ang) * x + math.sin(ang) * y
    else:
        cx, cy = rng.uniform(0.0, 1.0, size=2)
        t = np.sqrt((x - np.float32(cx)) ** 2 + (y - np.float32(cy)) ** 2)
    t = (t - t.min()) / max(float(t.max() - t.min()), 1e-6)
    stops = int(rng.integers(2, 4))
    colors = np.stack([_random_color(rng) for _ in range(stops)])
    # A 1024-entry colour table indexed by t: one gather instead of three interpolations per pixel.
    levels = np.linspace(0.0, 1.0, 1024)
    pos = np.linspace(0.0, 1.0, stops)
    lut = np.stack([np.interp(levels, pos, colors[:, c]) for c in range(3)], axis=-1).astype(np.float32)
    return lut[np.rint(t * 1023.0).astype(np.int32)]


def _shapes(rng: np.random.Generator, width: int, height: int) -> np.ndarray:
    import cv2

    img = (
        (
            _gradient(rng, width, height)
            if rng.uniform() < 0.5
            else np.broadcast_to(_random_color(rng), (height, width, 3))
        )
        .astype(np.float32)
        .copy()
    )
    scale = max(width, height)
    for _ in range(int(rng.integers(8, 40))):
        color = tuple(float(c) for c in _random_color(rng))
        kind = int(rng.integers(0, 4))
        cx, cy = rng.uniform(0, width), rng.uniform(0, height)
        size = rng.uniform(0.03, 0.3) * scale
        if kind == 0:
            cv2.circle(img, (int(cx), int(cy)), max(1, int(size / 2)), color, -1, cv2.LINE_AA)
        elif kind == 1:
            axes = (max(1, int(size / 2)), max(1, int(rng.uniform(0.2, 1.0) * size / 2)))
            cv2.ellipse(img, (int(cx), int(cy)), axes, rng.uniform(0, 180), 0, 360, color, -1, cv2.LINE_AA)
        elif kind == 2:
            n = int(rng.integers(3, 7))
            ang = np.sort(rng.uniform(0.0, 2.0 * math.pi, size=n))
            rad = size / 2 * rng.uniform(0.4, 1.0, size=n)
            pts = np.stack([cx + rad * np.cos(ang), cy + rad * np.sin(ang)], axis=1).astype(np.int32)
            cv2.fillPoly(img, [pts], color, cv2.LINE_AA)
        else:
            p0 = (int(cx), int(cy))
            ang = rng.uniform(0.0, 2.0 * math.pi)
            p1 = (int(cx + size * math.cos(ang)), int(cy + size * math.sin(ang)))
            cv2.line(img, p0, p1, color, max(1, int(rng.uniform(0.005, 0.03) * scale)), cv2.LINE_AA)
    return img


def _stripes(rng: np.random.Generator, width: int, height: int) -> np.ndarray:
    x, y = _unit_grid(width, height)
    period = rng.uniform(0.02, 0.25) * max(width, height)
    ang = rng.uniform(0.0, math.pi)
    u = (math.cos(ang) * x + math.sin(ang) * y) / np.float32(period)
    if rng.uniform() < 0.3:  # checkerboard
        v = (-math.sin(ang) * x + math.cos(ang) * y) / np.float32(period)
        t = ((np.floor(u) + np.floor(v)) % 2).astype(np.float32)
    elif rng.uniform() < 0.5:  # soft sine stripes
        t = 0.5 + 0.5 * np.sin(np.float32(2.0 * math.pi) * u)
    else:  # hard stripes with a random duty cycle
        t = ((u % 1.0) < rng.uniform(0.2, 0.8)).astype(np.float32)
    return _blend(t.astype(np.float32), _random_color(rng), _random_color(rng))


_GENERATORS = {"noise": _noise, "gradient": _gradient, "shapes": _shapes, "stripes": _stripes}


def procedural_background(
    rng: np.random.Generator, width: int, height: int, kind: str | None = None
) -> np.ndarray:
    """A random procedural image: value noise, a gradient, random shapes or stripes.

    Args:
        rng: the random generator (the same state gives the same bytes).
        width, height: size in pixels.
        kind: one of ``BACKGROUND_KINDS``; None picks one at random.

    Returns:
        (height, width, 3) uint8 RGB.

    Example:
        >>> img = procedural_background(np.random.default_rng(0), 64, 48)
        >>> img.shape, img.dtype
        ((48, 64, 3), dtype('uint8'))
    """
    width, height = _check_size(width, height)
    if kind is None:
        kind = BACKGROUND_KINDS[int(rng.integers(0, len(BACKGROUND_KINDS)))]
    if kind not in _GENERATORS:
        raise field_error(RenderError, "kind", f"one of {BACKGROUND_KINDS}", kind)
    img = np.ascontiguousarray(_GENERATORS[kind](rng, width, height), dtype=np.float32)
    # A little pixel noise keeps flat regions from being trivially separable: uniform with standard
    # deviation sigma (several times cheaper to draw than Gaussian noise).
    sigma = rng.uniform(0.0, 0.03)
    noise = rng.random(size=img.shape, dtype=np.float32)
    noise -= np.float32(0.5)
    noise *= np.float32(255.0 * sigma * math.sqrt(12.0))
    import cv2

    out = cv2.scaleAdd(img, 255.0, noise)  # 255 img + noise
    cv2.max(out, 0.0, dst=out)
    return cv2.convertScaleAbs(out)  # rounds and saturates to uint8 (values are >= 0 here)


def fit_image(
    image: np.ndarray, width: int, height: int, *, rng: np.random.Generator | None = None
) -> np.ndarray:
    """Scale an image to cover (width, height) with its aspect ratio kept, then crop.

    Args:
        image: (h, w, 3) uint8 RGB.
        width, height: output size in pixels.
        rng: picks the crop window at random; None crops the centre.

    Returns:
        (height, width, 3) uint8 RGB.
    """
    import cv2

    width, height = _check_size(width, height)
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        found = f"{image.dtype} {image.shape}" if isinstance(image, np.ndarray) else type(image).__name__
        raise field_error(RenderError, "image", "an HxWx3 uint8 image", found)
    h, w = image.shape[:2]
    s = max(width / w, height / h)
    new_w, new_h = max(width, math.ceil(w * s - 1e-9)), max(height, math.ceil(h * s - 1e-9))
    interp = cv2.INTER_AREA if s < 1.0 else cv2.INTER_LINEAR
    resized = cv2.resize(image, (new_w, new_h), interpolation=interp)
    if rng is None:
        x0, y0 = (new_w - width) // 2, (new_h - height) // 2
    else:
        x0, y0 = int(rng.integers(0, new_w - width + 1)), int(rng.integers(0, new_h - height + 1))
    return np.ascontiguousarray(resized[y0 : y0 + height, x0 : x0 + width])


class ImageFolderBackgrounds:
    """Backgrounds drawn from a folder of the user's images (searched recursively, sorted by path).

    Args:
        folder: a directory holding .png, .jpg, .jpeg, .bmp, .tif or .webp files.

    Raises:
        DataError: the folder is missing or holds no images.

    Example:
        ``ImageFolderBackgrounds("~/backgrounds").sample(rng, 640, 480)``.
    """

    def __init__(self, folder: str | Path) -> None:
        root = Path(folder).expanduser()
        if not root.is_dir():
            raise field_error(DataError, "backgrounds.folder", "an existing directory", str(root))
        self.paths = sorted(
            p for p in root.rglob("*") if p.is_file() and p.suffix.lower() in IMAGE_EXTENSIONS
        )
        if not self.paths:
            raise field_error(
                DataError, "backgrounds.folder", f"images ({', '.join(IMAGE_EXTENSIONS)})", str(root)
            )
        self.root = root

    def __len__(self) -> int:
        return len(self.paths)

    def load(self, index: int) -> np.ndarray:
        """Image ``index`` as HxWx3 uint8 RGB (grey and alpha images converted)."""
        import cv2

        path = self.paths[index]
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise field_error(DataError, "backgrounds.image", "a readable image file", str(path))
        if img.dtype != np.uint8:
            img = cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
        if img.ndim == 2:
            img = cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
        elif img.shape[2] == 4:
            img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
        else:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
        return img

    def sample(self, rng: np.random.Generator, width: int, height: int) -> np.ndarray:
        """A random image of the folder, scaled to cover (width, height) and randomly cropped."""
        return fit_image(self.load(int(rng.integers(0, len(self.paths)))), width, height, rng=rng)
