"""Augmentations follow their probabilities and ranges (paper IV-A), reproducibly."""

from __future__ import annotations

import numpy as np
import pytest

from kosnet.data.augment import CHANNEL_PERMUTATIONS, AugmentConfig, augment_image

N = 3000


def _draws(config=None, seed=1234):
    config = AugmentConfig() if config is None else config
    img = np.full((6, 6, 3), 128, np.uint8)
    img[:, :, 1] = 60
    rng = np.random.default_rng(seed)
    return [augment_image(img, rng, config) for _ in range(N)]


def test_probabilities_and_ranges():
    draws = _draws()
    blur = np.array([a["blur_sigma"] is not None for _, a in draws])
    swap = np.array([a["channel_order"] is not None for _, a in draws])
    tol = 4.5 * np.sqrt(0.25 / N)  # 4.5 sigma of a binomial proportion
    assert abs(blur.mean() - 0.7) < tol
    assert abs(swap.mean() - 0.3) < tol
    assert abs((blur & swap).mean() - 0.21) < tol  # independent draws
    sigmas = np.array([a["blur_sigma"] for _, a in draws if a["blur_sigma"] is not None])
    assert sigmas.min() >= 0.1 and sigmas.max() <= 2.0
    assert abs(sigmas.mean() - 1.05) < 0.03 and abs(sigmas.std() - 1.9 / np.sqrt(12)) < 0.03
    orders = [a["channel_order"] for _, a in draws if a["channel_order"] is not None]
    assert set(orders) == set(CHANNEL_PERMUTATIONS)
    assert all(a["noise"] for _, a in draws)


def test_noise_is_uniform_in_20():
    cfg = AugmentConfig(blur_p=0.0, channel_swap_p=0.0)
    draws = _draws(cfg)
    diff = np.stack([out.astype(int) for out, _ in draws]) - np.array([128, 60, 128])
    assert diff.min() >= -20 and diff.max() <= 20
    assert abs(diff.mean()) < 0.2 and abs(diff.std() - 40 / np.sqrt(12)) < 0.2


def test_channel_swap_permutes_exactly_and_blur_kernel():
    img = np.zeros((4, 5, 3), np.uint8)
    img[..., 0], img[..., 1], img[..., 2] = 10, 20, 30
    cfg = AugmentConfig(blur_p=0.0, noise_p=0.0, channel_swap_p=1.0)
    out, applied = augment_image(img, np.random.default_rng(0), cfg)
    assert applied["channel_order"] != (0, 1, 2)
    np.testing.assert_array_equal(out, img[..., list(applied["channel_order"])])
    # Blur: a delta spreads over exactly the 5 x 5 kernel.
    delta = np.zeros((11, 11, 3), np.uint8)
    delta[5, 5] = 255
    out, _ = augment_image(
        delta,
        np.random.default_rng(1),
        AugmentConfig(blur_p=1.0, noise_p=0.0, channel_swap_p=0.0, blur_sigma_range=(2.0, 2.0)),
    )
    nz = np.argwhere(out[..., 0] > 0)
    assert nz.min(axis=0).tolist() == [3, 3] and nz.max(axis=0).tolist() == [7, 7]


def test_reproducible_and_validated():
    img = np.random.default_rng(0).integers(0, 255, (8, 8, 3), dtype=np.uint8)
    a, _ = augment_image(img, np.random.default_rng(7))
    b, _ = augment_image(img, np.random.default_rng(7))
    np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="augment.blur_p"):
        AugmentConfig(blur_p=1.5)
    with pytest.raises(ValueError, match="uint8"):
        augment_image(img.astype(np.float32), np.random.default_rng(0))
