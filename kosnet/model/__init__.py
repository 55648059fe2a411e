"""KOSNet (KP2 / KP7) and the DOPE baseline.

``build(arch, config, objects)`` makes a network; ``save_weights`` / ``load_weights`` store it as
safetensors plus a JSON sidecar. The torch-using modules load on first use, so that
``kosnet.model.config`` (names, sizes) can be read without torch.
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = [
    "ARCHS",
    "CONFIGS",
    "STRIDE",
    "ModelConfig",
    "ModelConfigError",
    "StageSpec",
    "BeliefNetwork",
    "ModelInputError",
    "build",
    "count_flops",
    "count_params",
    "fold_batchnorm",
    "model_summary",
    "save_weights",
    "load_weights",
    "read_weights_meta",
    "PRECISIONS",
    "native_bf16",
    "resolve_precision",
]

_LAZY = {
    "ARCHS": "kosnet.model.config",
    "CONFIGS": "kosnet.model.config",
    "STRIDE": "kosnet.model.config",
    "ModelConfig": "kosnet.model.config",
    "ModelConfigError": "kosnet.model.config",
    "StageSpec": "kosnet.model.config",
    "BeliefNetwork": "kosnet.model.network",
    "ModelInputError": "kosnet.model.network",
    "build": "kosnet.model.factory",
    "count_flops": "kosnet.model.flops",
    "fold_batchnorm": "kosnet.model.fold",
    "count_params": "kosnet.model.flops",
    "model_summary": "kosnet.model.flops",
    "save_weights": "kosnet.model.weights",
    "load_weights": "kosnet.model.weights",
    "read_weights_meta": "kosnet.model.weights",
    "PRECISIONS": "kosnet.model.config",
    "native_bf16": "kosnet.model.precision",
    "resolve_precision": "kosnet.model.precision",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'kosnet.model' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)
