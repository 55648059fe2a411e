"""Building blocks shared by KOSNet and the DOPE baseline: VGG-19-BN backbone, CPM stages.

Shapes: images are (B, 3, H, W) float RGB in [0, 1]; feature maps are (B, C, H / 8, W / 8).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import torch
from torch import nn

from kosnet.errors import WeightsError, field_error
from kosnet.model.config import StageSpec

__all__ = [
    "IMAGENET_MEAN",
    "IMAGENET_STD",
    "Backbone",
    "Stage",
    "conv_block",
    "init_weights",
    "load_imagenet_backbone",
]

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)

# After which of the ten VGG-19-BN conv blocks a 2x2 max-pool follows (torchvision layout).
_POOL_AFTER = (1, 3, 7)


def conv_block(c_in: int, c_out: int, kernel: int, *, activation: bool = True) -> list[nn.Module]:
    """Conv (same padding) + BN + ReLU, or a plain conv with bias when ``activation`` is False."""
    if not activation:
        return [nn.Conv2d(c_in, c_out, kernel, padding=kernel // 2)]
    return [
        nn.Conv2d(c_in, c_out, kernel, padding=kernel // 2),
        nn.BatchNorm2d(c_out),
        nn.ReLU(inplace=True),
    ]


class Backbone(nn.Module):
    """The first ten conv blocks of VGG-19-BN (stride 8) followed by CPM-style reductions.

    ``features`` mirrors torchvision's ``vgg19_bn().features[:33]`` index for index, so an ImageNet
    state dict loads into it key for key (:func:`load_imagenet_backbone`).

    Args:
        widths: the ten conv widths (VGG: 64, 64, 128, 128, 256, 256, 256, 256, 512, 512).
        reductions: widths of the 3x3 conv+BN+ReLU blocks that follow (DOPE: 256, 128).

    Shapes:
        (B, 3, H, W) normalised image -> (B, reductions[-1], H / 8, W / 8).
    """

    def __init__(self, widths: Sequence[int], reductions: Sequence[int]) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        c_in = 3
        for i, width in enumerate(widths):
            layers += conv_block(c_in, width, 3)
            c_in = width
            if i in _POOL_AFTER:
                layers.append(nn.MaxPool2d(2, 2))
        self.features = nn.Sequential(*layers)
        red: list[nn.Module] = []
        for width in reductions:
            red += conv_block(c_in, width, 3)
            c_in = width
        self.reduction = nn.Sequential(*red)
        self.widths = tuple(widths)
        self.out_channels = c_in

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.reduction(self.features(x))


class Stage(nn.Module):
    """One CPM stage: k x k conv+BN+ReLU blocks, a 1x1 conv+BN+ReLU, a 1x1 output conv (linear).

    Shapes:
        (B, c_in, h, w) -> (B, c_out, h, w).
    """

    def __init__(self, c_in: int, c_out: int, spec: StageSpec) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        c = c_in
        for _ in range(spec.n_convs):
            layers += conv_block(c, spec.width, spec.kernel)
            c = spec.width
        layers += conv_block(c, spec.hidden, 1)
        layers += conv_block(spec.hidden, c_out, 1, activation=False)
        self.body = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.body(x)


def init_weights(module: nn.Module) -> None:
    """Paper IV-A: Xavier-uniform convolutions, zero biases.

    BN layers get weight 1 and bias 0 (today's default; the paper's "uniform" is PyTorch 1.0's old
    BN default U(0, 1), which only rescales the following conv).
    """
    for m in module.modules():
        if isinstance(m, nn.Conv2d):
            nn.init.xavier_uniform_(m.weight)
            if m.bias is not None:
                nn.init.zeros_(m.bias)
        elif isinstance(m, nn.BatchNorm2d):
            nn.init.ones_(m.weight)
            nn.init.zeros_(m.bias)


def load_imagenet_backbone(backbone: Backbone, path: str | Path) -> None:
    """Copy ImageNet VGG-19-BN weights from a local torchvision state-dict file into ``backbone``.

    The file holds ``features.N.*`` keys (a full ``vgg19_bn`` state dict, or only its features);
    it is read with ``weights_only=True``. Nothing is downloaded.

    Raises:
        WeightsError: the file is missing, unreadable, unsafe, lacks keys or has other shapes
            (the ``small`` config is narrower than VGG and cannot take these weights).
    """
    path = Path(path)
    if not path.is_file():
        raise field_error(
            WeightsError, "backbone_weights", "an existing VGG-19-BN state-dict file", str(path)
        )
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises several types for unreadable/unsafe files
        # Some carry no text (an empty file gives a bare EOFError), some several lines: name the type
        # and keep the first line so that the message stays one line with a reason.
        lines = str(exc).strip().splitlines()
        detail = f"{type(exc).__name__}: {lines[0]}" if lines else type(exc).__name__
        raise WeightsError(
            f"backbone_weights: cannot read {path} safely: not a torch state-dict file, or a corrupted, "
            f"truncated or unsafe one ({detail})",
            field="backbone_weights",
        ) from exc
    if isinstance(state, dict) and "state_dict" in state and isinstance(state["state_dict"], dict):
        state = state["state_dict"]
    if not isinstance(state, dict):
        raise field_error(WeightsError, "backbone_weights", "a state dict", type(state).__name__)
    own = backbone.features.state_dict()
    new = {}
    for key, value in own.items():
        source = f"features.{key}"
        if source not in state:
            if key.endswith("num_batches_tracked"):  # absent from older torchvision files
                new[key] = value
                continue
            raise field_error(WeightsError, "backbone_weights", f"key {source!r}", "missing")
        tensor = state[source]
        if not isinstance(tensor, torch.Tensor) or tensor.shape != value.shape:
            shape = tuple(tensor.shape) if isinstance(tensor, torch.Tensor) else type(tensor).__name__
            raise field_error(
                WeightsError, "backbone_weights", f"{source} of shape {tuple(value.shape)}", shape
            )
        new[key] = tensor.to(value.dtype)
    backbone.features.load_state_dict(new, strict=True)
