"""Image augmentations of paper IV-A, on 0..255 images, with an explicit random generator.

In this order, each drawn independently:

1. Gaussian blur with probability ``blur_p`` (0.7): a ``blur_kernel`` x ``blur_kernel`` (5 x 5) kernel with
   sigma uniform in ``blur_sigma_range`` ([0.1, 2.0]) pixels;
2. uniform per-pixel, per-channel noise in [-``noise_amplitude``, +``noise_amplitude``] ([-20, 20]) with
   probability ``noise_p`` (1.0: the paper adds it to every image), then clipping to [0, 255];
3. a channel swap with probability ``channel_swap_p`` (0.3): a uniformly drawn permutation of the RGB
   channels other than the identity (so that p is the probability that the colours change).

Pure numpy and OpenCV; the torch Dataset calls :func:`augment_image` with a generator seeded from
(seed, epoch, index), so augmentations are reproducible.

Not in the paper, and off by default: a **zoom** (``zoom_p``), applied by the Dataset before the
three above because it changes the camera. With probability ``zoom_p`` the input becomes a crop
magnified by a factor uniform in ``zoom_range`` about a random labelled instance's centre, moved by up
to ``zoom_jitter`` of the crop's size (:func:`kosnet.data.crop.zoom_crop`); the targets come from the
crop's camera. It shows a 128x128 network its objects larger than the data has them, as the decoder's
second looks (:mod:`kosnet.decode.zoom`) do. Its draws come from their own generator, so that runs
without it keep their augmentations.

Also off by default: a **left-right flip** (``flip_p``), applied by the Dataset after the zoom. With
probability ``flip_p`` the input is flipped left to right, its camera becomes
:meth:`~kosnet.geometry.camera.CameraIntrinsics.mirrored` and each instance's pose ``cam_from_obj``
becomes ``M cam_from_obj M`` with ``M = diag(-1, 1, 1, 1)``: the flipped image is the world mirrored in
the camera's y-z plane, and an object that is its own mirror image in its x = 0 plane
(:attr:`~kosnet.objects.ObjectModel.mirror_symmetric_x`: the mug, whose handle lies on +y, and the
plate) looks there exactly like itself at that pose, a proper rotation. The finite-difference angle
spreads of the label carry over unchanged (the mirror maps each angle to minus itself or 180 degrees
minus itself). Images that hold a labelled object without that symmetry are never flipped. It is the
training-time counterpart of the decoder's mirrored looks (``ZoomConfig.mirror``). Its draws come
from their own generator too.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from kosnet.errors import KosnetError, field_error

__all__ = ["AugmentConfig", "augment_image", "CHANNEL_PERMUTATIONS"]

CHANNEL_PERMUTATIONS = tuple(p for p in itertools.permutations(range(3)) if p != (0, 1, 2))
"""The five non-identity channel orders a swap draws from."""


@dataclass(frozen=True)
class AugmentConfig:
    """Probabilities and ranges of the augmentations (defaults: paper IV-A)."""

    blur_p: float = 0.7
    blur_kernel: int = 5
    blur_sigma_range: tuple[float, float] = (0.1, 2.0)
    noise_p: float = 1.0
    noise_amplitude: float = 20.0
    channel_swap_p: float = 0.3
    zoom_p: float = 0.0
    zoom_range: tuple[float, float] = (1.0, 2.0)
    zoom_jitter: float = 0.25
    flip_p: float = 0.0

    def __post_init__(self) -> None:
        for name in ("blur_p", "noise_p", "channel_swap_p", "zoom_p", "flip_p"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0.0 <= v <= 1.0):
                raise field_error(KosnetError, f"augment.{name}", "a probability in [0, 1]", v)
        if int(self.blur_kernel) != self.blur_kernel or self.blur_kernel < 1 or self.blur_kernel % 2 == 0:
            raise field_error(KosnetError, "augment.blur_kernel", "an odd positive integer", self.blur_kernel)
        lo, hi = self.blur_sigma_range
        if not (0.0 < lo <= hi and math.isfinite(hi)):
            raise field_error(KosnetError, "augment.blur_sigma_range", "0 < lo <= hi", self.blur_sigma_range)
        if not (math.isfinite(self.noise_amplitude) and self.noise_amplitude >= 0):
            raise field_error(KosnetError, "augment.noise_amplitude", "a number >= 0", self.noise_amplitude)
        try:
            z_lo, z_hi = (float(v) for v in self.zoom_range)
        except (TypeError, ValueError):
            raise field_error(KosnetError, "augment.zoom_range", "(lo, hi)", self.zoom_range) from None
        if not (1.0 <= z_lo <= z_hi <= 8.0):
            raise field_error(KosnetError, "augment.zoom_range", "1 <= lo <= hi <= 8", self.zoom_range)
        j = self.zoom_jitter
        if isinstance(j, bool) or not isinstance(j, (int, float)) or not 0.0 <= j <= 0.5:
            raise field_error(KosnetError, "augment.zoom_jitter", "a share of the crop in [0, 0.5]", j)


def augment_image(
    image: np.ndarray, rng: np.random.Generator, config: AugmentConfig = AugmentConfig()
) -> tuple[np.ndarray, dict[str, Any]]:
    """Apply the augmentations to an (H, W, 3) uint8 RGB image.

    Args:
        image: (H, W, 3) uint8, values 0..255.
        rng: the generator; the same generator state gives the same result.
        config: probabilities and ranges.

    Returns:
        (augmented (H, W, 3) uint8, applied): ``applied`` has ``blur_sigma`` (float or None),
        ``noise`` (bool) and ``channel_order`` (a permutation tuple or None).
    """
    img = np.asarray(image)
    if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
        raise field_error(KosnetError, "image", "an (H, W, 3) uint8 image", f"{img.dtype} {img.shape}")
    # Draw every decision up front, in a fixed order, so each one's probability is independent of the others.
    do_blur = rng.random() < config.blur_p
    sigma = float(rng.uniform(*config.blur_sigma_range))
    do_noise = rng.random() < config.noise_p
    do_swap = rng.random() < config.channel_swap_p
    perm = CHANNEL_PERMUTATIONS[int(rng.integers(len(CHANNEL_PERMUTATIONS)))]
    applied: dict[str, Any] = {"blur_sigma": None, "noise": False, "channel_order": None}
    out = img
    if do_blur:
        k = int(config.blur_kernel)
        out = cv2.GaussianBlur(out, (k, k), sigmaX=sigma, sigmaY=sigma, borderType=cv2.BORDER_REFLECT_101)
        applied["blur_sigma"] = sigma
    if do_noise and config.noise_amplitude > 0:
        a = float(config.noise_amplitude)
        noisy = out.astype(np.float32) + rng.uniform(-a, a, size=out.shape).astype(np.float32)
        out = np.clip(np.rint(noisy), 0, 255).astype(np.uint8)
        applied["noise"] = True
    if do_swap:
        out = np.ascontiguousarray(out[:, :, list(perm)])
        applied["channel_order"] = tuple(perm)
    return out, applied
