"""Data: BOP reader/writer with KOS labels, belief-map targets, augmentation, the torch Dataset and the
domain-randomised synthetic generator (DESIGN sections 5 and 7; docs/data.md).

Importing ``kosnet.data`` is cheap: torch loads only with :class:`BopKosDataset` (``kosnet.data.dataset``)
and moderngl only inside the generator's renderer. Names are resolved on first use.
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = [
    # BOP files
    "BopDataset",
    "ImageRecord",
    "InstanceGT",
    "InstanceLabel",
    "SceneImage",
    "write_scene",
    "write_models",
    "read_models",
    "align_symmetry_axis",
    "FrameAlignment",
    # targets
    "TargetConfig",
    "InstanceTarget",
    "kosnet_targets",
    "dope_targets",
    "to_output_cells",
    # augmentation
    "AugmentConfig",
    "augment_image",
    "zoom_crop",
    # torch
    "BopKosDataset",
    # generator
    "RenderConfig",
    "RandomizationRanges",
    "render_dataset",
]

_LAZY = {
    "BopDataset": "kosnet.data.bop",
    "ImageRecord": "kosnet.data.bop",
    "InstanceGT": "kosnet.data.bop",
    "InstanceLabel": "kosnet.data.bop",
    "SceneImage": "kosnet.data.bop",
    "write_scene": "kosnet.data.bop",
    "write_models": "kosnet.data.bop_models",
    "read_models": "kosnet.data.bop_models",
    "align_symmetry_axis": "kosnet.data.bop_models",
    "FrameAlignment": "kosnet.data.bop_models",
    "TargetConfig": "kosnet.data.targets",
    "InstanceTarget": "kosnet.data.targets",
    "kosnet_targets": "kosnet.data.targets",
    "dope_targets": "kosnet.data.targets",
    "to_output_cells": "kosnet.data.targets",
    "AugmentConfig": "kosnet.data.augment",
    "augment_image": "kosnet.data.augment",
    "zoom_crop": "kosnet.data.crop",
    "BopKosDataset": "kosnet.data.dataset",
    "RenderConfig": "kosnet.data.generator",
    "RandomizationRanges": "kosnet.data.randomize",
    "render_dataset": "kosnet.data.generator",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'kosnet.data' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)
