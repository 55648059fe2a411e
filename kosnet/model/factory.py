"""``build(arch, config, objects)``: the one way to make a network.

(The module is not called ``build`` so that it does not shadow the function in ``kosnet.model``.)
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from kosnet.errors import field_error
from kosnet.model.config import ModelConfig, ModelConfigError, check_arch, get_config
from kosnet.model.network import BeliefNetwork

__all__ = ["build"]


def build(
    arch: str,
    config: str | ModelConfig = "small",
    objects: Sequence[str] = ("mug",),
    *,
    backbone_weights: str | Path | None = None,
) -> BeliefNetwork:
    """Build KOSNet-KP2, KOSNet-KP7 or the DOPE baseline.

    Args:
        arch: ``"kosnet-kp2"``, ``"kosnet-kp7"`` or ``"dope"``.
        config: ``"small"`` or ``"paper"`` (or a :class:`ModelConfig`).
        objects: object names; each gets its own block of output channels (object-major). One
            object per network is the paper's setup.
        backbone_weights: optional local torchvision VGG-19-BN state-dict file (``features.*``
            keys) for ImageNet initialisation of the backbone; only the ``paper`` widths fit it.

    Returns:
        A fully convolutional :class:`BeliefNetwork` in training mode, Xavier-initialised.

    Raises:
        ModelConfigError: unknown ``arch`` / ``config``, or no objects.
        WeightsError: ``backbone_weights`` unreadable or of the wrong shapes.

    Example:
        >>> import torch
        >>> net = build("kosnet-kp2", "small").eval()
        >>> net(torch.rand(1, 3, 64, 64))["azimuth"].shape
        torch.Size([1, 72, 8, 8])
    """
    check_arch(arch)
    cfg = get_config(config)
    if isinstance(objects, str):
        objects = (objects,)
    objects = tuple(objects)
    if not objects or not all(isinstance(o, str) and o for o in objects):
        raise field_error(ModelConfigError, "objects", "a non-empty sequence of object names", objects)
    if len(set(objects)) != len(objects):
        raise field_error(ModelConfigError, "objects", "distinct object names", objects)
    return BeliefNetwork(arch, cfg, objects, backbone_weights=backbone_weights)
