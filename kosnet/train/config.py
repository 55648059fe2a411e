"""The training configuration (torch-free, frozen)."""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from typing import Any

from kosnet.errors import KosnetError, check_seed, field_error
from kosnet.model.config import ARCHS, CONFIGS, PRECISIONS

__all__ = ["TrainConfig", "TrainConfigError", "PRECISIONS", "HEADS"]

HEADS = ("keypoints", "links", "circle", "elevation", "azimuth", "inplane_x", "beliefs", "affinities")


class TrainConfigError(KosnetError):
    """An invalid training setting, or a checkpoint that does not match the settings given."""


@dataclass(frozen=True)
class TrainConfig:
    """How to train (paper IV-A defaults where they apply).

    Attributes:
        arch, model_config, objects: the network (``kosnet.model.build`` arguments).
        steps, epochs: length of the run; give exactly one. ``epochs`` may be fractional.
        batch_size: global images per step, split evenly over DDP processes.
        lr: Adam's base learning rate (paper: 0.0016).
        lr_decay: factor applied every ``lr_decay_every_epochs`` epochs (paper: 0.3 every 20), or
            every ``lr_decay_every_steps`` steps when that is set (it takes precedence).
        weight_decay: L2 penalty in Adam. 0 by default: the paper's "0.9" cannot be a weight decay
            (it would shrink every weight by 0.9 * lr per step); see docs/training.md.
        loss_weights: per-head factors on the L2 loss (missing heads weigh 1.0).
        angle_ce: weight of the centre-weighted angle cross-entropy added beside the L2
            (``kosnet.train.loss.angle_cross_entropy``); 0 trains with the paper's L2 alone.
        seed: fixes the initial weights, the data order (a function of seed and epoch) and every
            sample's augmentation (a function of seed, epoch and sample index).
        precision: ``"auto"`` (bf16 where the device runs it natively, else fp32: emulated bf16 is
            far slower than fp32; ``kosnet.model.precision``), ``"bf16"`` (autocast, weights and
            optimiser in fp32) or ``"fp32"``. ``train`` resolves ``auto`` before it starts (a resumed
            run keeps its checkpoint's), and ``model.json`` records the precision used.
        channels_last: NHWC memory layout (faster bf16 convolutions on CPUs with AMX).
        num_workers: DataLoader worker processes.
        log_every: steps between log messages (``log.jsonl`` still gets every step).
        checkpoint_every: steps between checkpoints (one is also written at the end).
        init: trained weights (``.safetensors`` with sidecar) to start from, for fine-tuning.
        backbone_weights: a local torchvision VGG-19-BN state dict for ImageNet initialisation.
        device: ``"auto"`` (CUDA when present), ``"cpu"`` or ``"cuda"``.
    """

    arch: str = "kosnet-kp2"
    model_config: str = "small"
    objects: tuple[str, ...] = ("mug",)
    steps: int | None = None
    epochs: float | None = None
    batch_size: int = 32
    lr: float = 0.0016
    lr_decay: float = 0.3
    lr_decay_every_epochs: float = 20.0
    lr_decay_every_steps: int | None = None
    weight_decay: float = 0.0
    loss_weights: dict[str, float] = field(default_factory=dict)
    angle_ce: float = 0.0
    seed: int = 0
    precision: str = "auto"
    channels_last: bool = True
    num_workers: int = 0
    log_every: int = 10
    checkpoint_every: int = 500
    init: str | None = None
    backbone_weights: str | None = None
    device: str = "auto"

    def __post_init__(self) -> None:
        if self.arch not in ARCHS:
            raise field_error(TrainConfigError, "arch", f"one of {list(ARCHS)}", self.arch)
        if self.model_config not in CONFIGS:
            raise field_error(
                TrainConfigError, "model_config", f"one of {sorted(CONFIGS)}", self.model_config
            )
        if isinstance(self.objects, str) or not self.objects:
            raise field_error(TrainConfigError, "objects", "a non-empty tuple of object names", self.objects)
        object.__setattr__(self, "objects", tuple(self.objects))
        if (self.steps is None) == (self.epochs is None):
            raise field_error(
                TrainConfigError, "steps", "exactly one of steps and epochs", (self.steps, self.epochs)
            )
        if self.steps is not None and (not isinstance(self.steps, int) or self.steps < 1):
            raise field_error(TrainConfigError, "steps", "a positive integer", self.steps)
        if self.epochs is not None and not (math.isfinite(self.epochs) and self.epochs > 0):
            raise field_error(TrainConfigError, "epochs", "a positive number", self.epochs)
        positive_int("batch_size", self.batch_size)
        positive_int("log_every", self.log_every)
        positive_int("checkpoint_every", self.checkpoint_every)
        if self.lr_decay_every_steps is not None:
            positive_int("lr_decay_every_steps", self.lr_decay_every_steps)
        if not (isinstance(self.num_workers, int) and self.num_workers >= 0):
            raise field_error(TrainConfigError, "num_workers", "an integer >= 0", self.num_workers)
        check_seed(TrainConfigError, "seed", self.seed)
        for name, low in (("lr", 0.0), ("lr_decay_every_epochs", 0.0)):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > low):
                raise field_error(TrainConfigError, name, f"a finite number > {low}", value)
        if not (0.0 < self.lr_decay <= 1.0):
            raise field_error(TrainConfigError, "lr_decay", "a factor in (0, 1]", self.lr_decay)
        if not (math.isfinite(self.weight_decay) and self.weight_decay >= 0.0):
            raise field_error(TrainConfigError, "weight_decay", "a finite number >= 0", self.weight_decay)
        for head, weight in dict(self.loss_weights).items():
            if head not in HEADS:
                raise field_error(TrainConfigError, f"loss_weights.{head}", f"a head in {list(HEADS)}", head)
            if not (isinstance(weight, (int, float)) and math.isfinite(weight) and weight >= 0):
                raise field_error(TrainConfigError, f"loss_weights.{head}", "a finite weight >= 0", weight)
        object.__setattr__(self, "loss_weights", {k: float(v) for k, v in dict(self.loss_weights).items()})
        if not (
            isinstance(self.angle_ce, (int, float)) and math.isfinite(self.angle_ce) and self.angle_ce >= 0
        ):
            raise field_error(TrainConfigError, "angle_ce", "a finite weight >= 0", self.angle_ce)
        object.__setattr__(self, "angle_ce", float(self.angle_ce))
        if self.arch == "dope" and self.angle_ce > 0:
            raise TrainConfigError(
                "angle_ce: the DOPE baseline has no angle heads, so its weight must be 0, "
                f"found {self.angle_ce:g}",
                field="angle_ce",
            )
        if self.precision not in PRECISIONS:
            raise field_error(TrainConfigError, "precision", f"one of {list(PRECISIONS)}", self.precision)
        if self.device not in ("auto", "cpu", "cuda"):
            raise field_error(TrainConfigError, "device", "'auto', 'cpu' or 'cuda'", self.device)

    def to_json(self) -> dict[str, Any]:
        """A JSON-able dict (tuples as lists)."""
        data = asdict(self)
        data["objects"] = list(self.objects)
        return data

    def __hash__(self) -> int:  # loss_weights is a dict; hash its items
        return hash(json.dumps(self.to_json(), sort_keys=True))


def positive_int(name: str, value: Any) -> None:
    if not (isinstance(value, int) and not isinstance(value, bool) and value >= 1):
        raise field_error(TrainConfigError, name, "a positive integer", value)
