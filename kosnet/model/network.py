"""KOSNet (KP2 / KP7) and the DOPE baseline as one multi-stream belief-map network.

A *stream* is a group of heads that share their stages' inputs. KOSNet has the keypoint stream
(keypoint maps + link fields, CPM stages) and four one-head branches (circle, elevation, azimuth,
in-plane-x, two stages each); DOPE has one stream (beliefs + affinities). Stage 1 of a stream reads
the feature map F; stage t > 1 reads concat(F, every output of the stream at stage t - 1).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import torch
from torch import nn

from kosnet.errors import KosnetError, field_error
from kosnet.model.blocks import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    Backbone,
    Stage,
    init_weights,
    load_imagenet_backbone,
)
from kosnet.model.config import STRIDE, ModelConfig, check_arch, head_channels

__all__ = ["BeliefNetwork", "ModelInputError", "SIGNED_HEADS"]

SIGNED_HEADS = frozenset({"links", "affinities"})
"""Heads whose targets are unit-vector components in [-1, 1]; every other head is in [0, 1]."""


class ModelInputError(KosnetError):
    """An input image tensor of the wrong shape or type."""


class BeliefNetwork(nn.Module):
    """KOSNet or DOPE. Build it with :func:`kosnet.model.build`.

    Forward:
        image: (B, 3, H, W) float RGB in [0, 1], H and W multiples of 8. ImageNet normalisation
            happens inside.

    Returns:
        ``{"stages": {head: [ (B, C_head, H/8, W/8) per stage ]}, head: final map, ...}``. Stage
        outputs are linear (no activation): the L2 loss is applied to them. The final maps are the
        last stage clamped to the target range, [0, 1] for belief maps / volumes and [-1, 1] for
        ``links`` / ``affinities``, so that decoders get non-negative histograms.

    Attributes:
        arch, config, objects, heads (ordered head names), channels (head -> C), stride (8).
    """

    def __init__(
        self,
        arch: str,
        config: ModelConfig,
        objects: Sequence[str],
        *,
        backbone_weights: str | Path | None = None,
    ) -> None:
        super().__init__()
        self.arch = check_arch(arch)
        self.config = config
        self.objects = tuple(objects)
        self.stride = STRIDE
        self.channels = head_channels(arch, len(self.objects), config.bins)
        self.heads = tuple(self.channels)
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)
        self.backbone = Backbone(config.backbone_widths, config.reduction_widths)
        if arch == "dope":
            streams = [(("beliefs", "affinities"), config.dope_stages)]
        else:
            streams = [(("keypoints", "links"), config.keypoint_stages)]
            streams += [
                ((head,), config.branch_stages) for head in ("circle", "elevation", "azimuth", "inplane_x")
            ]
        self.streams = tuple(heads for heads, _ in streams)
        f = self.backbone.out_channels
        # stages[head][t]; ModuleDict keeps head order, so state-dict keys read "stages.links.3...".
        self.stages = nn.ModuleDict()
        for heads, count in streams:
            stream_out = sum(self.channels[h] for h in heads)
            for head in heads:
                self.stages[head] = nn.ModuleList(
                    [Stage(f, self.channels[head], config.first_stage)]
                    + [
                        Stage(f + stream_out, self.channels[head], config.later_stage)
                        for _ in range(count - 1)
                    ]
                )
        init_weights(self)
        if backbone_weights is not None:
            load_imagenet_backbone(self.backbone, backbone_weights)

    def _check(self, image: torch.Tensor) -> None:
        if not isinstance(image, torch.Tensor) or not image.is_floating_point():
            raise field_error(ModelInputError, "image", "a float tensor", type(image).__name__)
        if image.dim() != 4 or image.shape[1] != 3:
            raise field_error(ModelInputError, "image", "shape (B, 3, H, W)", tuple(image.shape))
        h, w = image.shape[-2:]
        if h % STRIDE or w % STRIDE or h == 0 or w == 0:
            raise field_error(ModelInputError, "image", f"H and W positive multiples of {STRIDE}", (h, w))

    def forward(self, image: torch.Tensor) -> dict:
        self._check(image)
        if self.backbone.features[0].weight.is_contiguous(memory_format=torch.channels_last):
            image = image.contiguous(memory_format=torch.channels_last)
        x = (image - self.mean) / self.std
        features = self.backbone(x)
        stages: dict[str, list[torch.Tensor]] = {head: [] for head in self.heads}
        for heads in self.streams:
            for t in range(len(self.stages[heads[0]])):
                if t == 0:
                    inp = features
                else:
                    inp = torch.cat([features] + [stages[h][t - 1] for h in heads], dim=1)
                for head in heads:
                    stages[head].append(self.stages[head][t](inp))
        out: dict = {"stages": stages}
        for head in self.heads:
            low = -1.0 if head in SIGNED_HEADS else 0.0
            out[head] = stages[head][-1].clamp(low, 1.0)
        return out

    def extra_repr(self) -> str:
        return f"arch={self.arch!r}, config={self.config.name!r}, objects={self.objects}"
