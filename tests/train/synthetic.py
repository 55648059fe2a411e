"""A small in-memory dataset in the team-contracts batch format, for training tests.

Each sample is a noisy image with a bright disc (the "object") and targets drawn around it:
Gaussian keypoint blobs, unit link vectors towards the centre, a ring for the bounding circle, and
angle volumes G_centre(y, x) * g(k). Sample i is a pure function of (seed, i); with
``augment=True`` a little noise is added from the global torch RNG, like a real augmentation, so
that the per-sample seeding of the training loop is exercised.
"""

from __future__ import annotations

import math

import torch
from torch.utils.data import Dataset

from kosnet.model.config import head_channels, keypoint_count

STRIDE = 8


def _blob(h: int, w: int, u: float, v: float, sigma: float) -> torch.Tensor:
    ys = torch.arange(h, dtype=torch.float32).view(-1, 1)
    xs = torch.arange(w, dtype=torch.float32).view(1, -1)
    return torch.exp(-((xs - u) ** 2 + (ys - v) ** 2) / (2 * sigma**2))


def _angle_hist(bins: int, index: float, sigma_bins: float = 1.0) -> torch.Tensor:
    k = torch.arange(bins, dtype=torch.float32)
    d = torch.remainder(k - index + bins / 2, bins) - bins / 2
    return torch.exp(-(d**2) / (2 * sigma_bins**2))


class SyntheticKosDataset(Dataset):
    """``n`` samples of size (W, H) = ``input_size`` for ``arch`` and ``objects``."""

    def __init__(
        self,
        n: int = 4,
        input_size: tuple[int, int] = (64, 64),
        arch: str = "kosnet-kp2",
        objects: tuple[str, ...] = ("mug",),
        seed: int = 0,
        augment: bool = False,
    ) -> None:
        self.n = n
        self.width, self.height = input_size
        self.arch = arch
        self.objects = tuple(objects)
        self.seed = seed
        self.augment = augment
        self.data_seeds = [seed]
        self.channels = head_channels(arch, len(self.objects))

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        g = torch.Generator().manual_seed(self.seed * 100_003 + int(index))
        H, W = self.height, self.width
        h, w = H // STRIDE, W // STRIDE
        image = 0.2 * torch.rand(3, H, W, generator=g)
        sample: dict[str, torch.Tensor] = {}
        blocks: dict[str, list[torch.Tensor]] = {k: [] for k in self.channels}
        for _ in self.objects:
            u, v = (torch.rand(2, generator=g) * torch.tensor([w - 2.0, h - 2.0]) + 1.0).tolist()
            colour = torch.rand(3, 1, 1, generator=g) * 0.7 + 0.3
            disc = _blob(H, W, u * STRIDE + 3.5, v * STRIDE + 3.5, 1.5 * STRIDE) > 0.5
            image = torch.where(disc, colour.expand(3, H, W), image)
            angles = torch.rand(4, generator=g)
            centre = _blob(h, w, u, v, 1.0)
            if self.arch == "dope":
                k, n_aff = keypoint_count(self.arch), 8
            else:
                k, n_aff = keypoint_count(self.arch), keypoint_count(self.arch) - 1
            points = [(u, v)] + [
                (u + 1.5 * math.cos(a), v + 1.5 * math.sin(a))
                for a in (2 * math.pi * (angles[0].item() + j / (k - 1)) for j in range(k - 1))
            ]
            maps = torch.stack([_blob(h, w, pu, pv, 1.0) for pu, pv in points])
            links = []
            for pu, pv in points[1 : 1 + n_aff]:
                norm = math.hypot(u - pu, v - pv)
                near = _blob(h, w, pu, pv, 1.5) > 0.3
                links += [near * (u - pu) / norm, near * (v - pv) / norm]
            links = torch.stack(links).float()
            if self.arch == "dope":
                blocks["beliefs"].append(torch.cat([maps[1:], maps[:1]]))  # 8 corners, then the centroid
                blocks["affinities"].append(links)
                continue
            ring = _blob(h, w, u, v, 2.0) * (1 - _blob(h, w, u, v, 1.0))
            blocks["keypoints"].append(maps)
            blocks["links"].append(links)
            blocks["circle"].append(ring[None] / ring.max())
            for head, bins, a in (
                ("elevation", 36, angles[1]),
                ("azimuth", 72, angles[2]),
                ("inplane_x", 72, angles[3]),
            ):
                blocks[head].append(centre[None] * _angle_hist(bins, a.item() * bins).view(-1, 1, 1))
        if self.augment:
            image = image + 0.02 * torch.randn(image.shape)  # global RNG, seeded per sample by the loop
        sample["image"] = image.clamp(0, 1)
        for head, parts in blocks.items():
            sample[head] = torch.cat(parts).float()
        sample["weight"] = torch.tensor(1.0)
        return sample
