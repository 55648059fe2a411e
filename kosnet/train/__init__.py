"""Training: ``train(config, dataset, out_dir)``, checkpoints, DDP (torchrun), the ``kosnet train`` CLI.

``kosnet.train.config`` (``TrainConfig``) and ``kosnet.train.cli.add_arguments`` are torch-free;
the rest loads torch on first use.
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = [
    "TrainConfig",
    "TrainConfigError",
    "TrainResult",
    "TrainingError",
    "train",
    "belief_loss",
    "save_checkpoint",
    "load_checkpoint",
]

_LAZY = {
    "TrainConfig": "kosnet.train.config",
    "TrainConfigError": "kosnet.train.config",
    "TrainResult": "kosnet.train.loop",
    "TrainingError": "kosnet.train.loop",
    "train": "kosnet.train.loop",
    "belief_loss": "kosnet.train.loss",
    "save_checkpoint": "kosnet.train.checkpoint",
    "load_checkpoint": "kosnet.train.checkpoint",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'kosnet.train' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)
