"""Network configurations (torch-free): the `paper` sizes and a `small` one for CPUs.

A configuration fixes widths, kernels and stage counts; the architecture (`kosnet-kp2`,
`kosnet-kp7`, `dope`) and the objects fix the output channels. Both are named in a weights
sidecar, so ``build(arch, config, objects)`` rebuilds the same network.
"""

from __future__ import annotations

from dataclasses import dataclass

from kosnet.errors import KosnetError, field_error

__all__ = [
    "ARCHS",
    "CONFIGS",
    "ModelConfig",
    "ModelConfigError",
    "StageSpec",
    "get_config",
    "check_arch",
    "keypoint_count",
    "head_channels",
    "STRIDE",
    "PRECISIONS",
]

STRIDE = 8
"""Output stride of every network here: maps are (H / 8, W / 8) for a (H, W) input."""

ARCHS = ("kosnet-kp2", "kosnet-kp7", "dope")

PRECISIONS = ("auto", "bf16", "fp32")
"""Training precisions: ``auto`` (bf16 where the device runs it natively, else fp32; see
``kosnet.model.precision``), ``bf16`` (autocast) or ``fp32``."""

DOPE_BELIEFS = 9
"""DOPE belief maps per object: 8 cuboid corners (team-contracts order) then the centroid."""
DOPE_AFFINITIES = 16
"""DOPE affinity channels per object: (x, y) of the unit vector from each corner to the centroid."""


class ModelConfigError(KosnetError):
    """An unknown architecture, configuration name or invalid network size."""


@dataclass(frozen=True)
class StageSpec:
    """One belief-map stage: ``n_convs`` k x k conv+BN+ReLU blocks, a 1x1 conv+BN+ReLU block of
    ``hidden`` channels, then a 1x1 output convolution without BN or activation.

    The paper's first stage is ``StageSpec(3, 128, 3, 512)`` (5 blocks) and each later stage is
    ``StageSpec(7, 128, 5, 128)`` (7 blocks), as in CPM / DOPE.
    """

    kernel: int
    width: int
    n_convs: int
    hidden: int

    @property
    def blocks(self) -> int:
        return self.n_convs + 2


@dataclass(frozen=True)
class ModelConfig:
    """Sizes of a network.

    Attributes:
        name: the registry name (``"small"``, ``"paper"``).
        backbone_widths: output channels of the ten VGG-19-BN conv blocks (3x3, BN, ReLU), with a
            2x2 max-pool after blocks 2, 4 and 8 (stride 8).
        reduction_widths: 3x3 conv+BN+ReLU blocks after the backbone (CPM / DOPE: 512 -> 256 -> 128);
            the last width is the feature map F that every stage reads.
        first_stage, later_stage: the stage block pattern.
        keypoint_stages: CPM stages of the keypoint stream (keypoint maps + link fields).
        branch_stages: stages of each of the four KOSNet branches (circle, elevation, azimuth, in-plane).
        dope_stages: stages of the DOPE baseline.
        bins: (elevation, azimuth, inplane_x) bin counts.
    """

    name: str
    backbone_widths: tuple[int, ...]
    reduction_widths: tuple[int, ...]
    first_stage: StageSpec
    later_stage: StageSpec
    keypoint_stages: int
    branch_stages: int
    dope_stages: int
    bins: tuple[int, int, int] = (36, 72, 72)

    def __post_init__(self) -> None:
        if len(self.backbone_widths) != 10:
            raise field_error(ModelConfigError, "backbone_widths", "10 widths", self.backbone_widths)
        for field, value in (
            ("keypoint_stages", self.keypoint_stages),
            ("branch_stages", self.branch_stages),
            ("dope_stages", self.dope_stages),
        ):
            if value < 1:
                raise field_error(ModelConfigError, field, "at least 1 stage", value)
        if not self.reduction_widths:
            raise field_error(ModelConfigError, "reduction_widths", "at least one width", ())

    @property
    def features(self) -> int:
        """Channels of the feature map F."""
        return self.reduction_widths[-1]


VGG19_BN_WIDTHS = (64, 64, 128, 128, 256, 256, 256, 256, 512, 512)

PAPER = ModelConfig(
    name="paper",
    backbone_widths=VGG19_BN_WIDTHS,
    reduction_widths=(256, 128),
    first_stage=StageSpec(kernel=3, width=128, n_convs=3, hidden=512),
    later_stage=StageSpec(kernel=7, width=128, n_convs=5, hidden=128),
    keypoint_stages=7,
    branch_stages=2,
    dope_stages=6,
)

# Sized for a 2-core CPU (see docs/model.md): a quarter of VGG's widths, a 64-channel feature map,
# 3x3 kernels everywhere (the 7x7 stage kernels are ~70% of the paper network's compute) and fewer,
# shorter stages. Widths are multiples of 16 so bf16 (AMX) kernels stay efficient.
SMALL = ModelConfig(
    name="small",
    backbone_widths=(16, 16, 32, 32, 64, 64, 64, 64, 128, 128),
    reduction_widths=(96, 64),
    first_stage=StageSpec(kernel=3, width=48, n_convs=2, hidden=96),
    later_stage=StageSpec(kernel=3, width=48, n_convs=3, hidden=48),
    keypoint_stages=3,
    branch_stages=2,
    dope_stages=3,
)

CONFIGS: dict[str, ModelConfig] = {"small": SMALL, "paper": PAPER}


def get_config(config: str | ModelConfig) -> ModelConfig:
    """The :class:`ModelConfig` named ``config`` (or ``config`` itself).

    Raises:
        ModelConfigError: for an unknown name (field ``config``).
    """
    if isinstance(config, ModelConfig):
        return config
    if config not in CONFIGS:
        raise field_error(ModelConfigError, "config", f"one of {sorted(CONFIGS)}", config)
    return CONFIGS[config]


def check_arch(arch: str) -> str:
    """Return ``arch`` if it is known, else raise :class:`ModelConfigError` (field ``arch``)."""
    if arch not in ARCHS:
        raise field_error(ModelConfigError, "arch", f"one of {list(ARCHS)}", arch)
    return arch


def keypoint_count(arch: str) -> int:
    """Keypoints per object: 2 (centre, north) for KP2, 7 for KP7, 9 beliefs for DOPE."""
    check_arch(arch)
    return {"kosnet-kp2": 2, "kosnet-kp7": 7, "dope": DOPE_BELIEFS}[arch]


def head_channels(arch: str, n_objects: int, bins: tuple[int, int, int] = (36, 72, 72)) -> dict[str, int]:
    """Output channels of every head (object-major blocks, team-contracts order).

    Example:
        >>> head_channels("kosnet-kp2", 1)["links"]
        2
    """
    check_arch(arch)
    if n_objects < 1:
        raise field_error(ModelConfigError, "objects", "at least one object", n_objects)
    if arch == "dope":
        return {"beliefs": DOPE_BELIEFS * n_objects, "affinities": DOPE_AFFINITIES * n_objects}
    k = keypoint_count(arch)
    elevation, azimuth, inplane = bins
    return {
        "keypoints": k * n_objects,
        "links": 2 * (k - 1) * n_objects,
        "circle": n_objects,
        "elevation": elevation * n_objects,
        "azimuth": azimuth * n_objects,
        "inplane_x": inplane * n_objects,
    }
