"""Which autocast precision a device runs fast: ``resolve_precision("auto", device)``.

bf16 autocast pays only where the hardware multiplies bf16 natively: NVIDIA GPUs from Ampere on, and
CPUs with AVX512-BF16 or AMX, where oneDNN runs bf16 convolutions. Elsewhere PyTorch emulates it, and
emulated bf16 is far slower than fp32, not faster: on an AVX2-only AMD EPYC (2 cores),
``python -m benchmarks.bench_model --quick`` timed a bf16 matmul at about 1% of fp32's rate and a
small-config training step at 128x128 9-12x slower than in fp32 (docs/training.md). ``auto`` picks
bf16 only where it is native.
"""

from __future__ import annotations

import logging

import torch

from kosnet.model.config import PRECISIONS

__all__ = ["native_bf16", "resolve_precision"]

log = logging.getLogger(__name__)


def native_bf16(device: torch.device | str) -> bool:
    """Whether ``device`` runs bf16 convolutions and matmuls natively (not emulated).

    CUDA: ``torch.cuda.is_bf16_supported()``. CPU: oneDNN's own check (AVX512-BF16 / AMX and the
    AVX512 cores oneDNN runs bf16 kernels on); False where PyTorch has no oneDNN or cannot say.
    """
    device = torch.device(device)
    if device.type == "cuda":
        return bool(torch.cuda.is_available() and torch.cuda.is_bf16_supported())
    if device.type != "cpu":
        return False
    try:
        return bool(torch.backends.mkldnn.is_available() and torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):  # a build without the op
        return False


def resolve_precision(requested: str, device: torch.device | str, *, checkpoint: str | None = None) -> str:
    """The concrete precision (``"bf16"`` or ``"fp32"``) to run ``requested`` with on ``device``.

    Args:
        requested: one of :data:`kosnet.model.config.PRECISIONS`.
        device: where the network runs.
        checkpoint: the precision a run being resumed was trained with; ``auto`` keeps it, so that a
            run started on one machine resumes on another with the same numerics.

    Returns:
        ``"bf16"`` or ``"fp32"``. An explicit ``bf16`` on a device that only emulates it is kept (it
        is what was asked for), with a warning that says how to get the fast path.

    Raises:
        ValueError: ``requested`` is not one of :data:`kosnet.model.config.PRECISIONS`.
    """
    if requested not in PRECISIONS:
        raise ValueError(f"precision: expected one of {list(PRECISIONS)}, got {requested!r}")
    native = native_bf16(device)
    if requested == "auto":
        if checkpoint in ("bf16", "fp32"):
            chosen = checkpoint
        else:
            chosen = "bf16" if native else "fp32"
        log.info("precision auto: %s on %s (native bf16: %s)", chosen, torch.device(device), native)
    else:
        chosen = requested
    if chosen == "bf16" and not native:
        log.warning(
            "bf16 on %s is emulated (no AVX512-BF16/AMX or bf16 GPU) and runs far slower than fp32; "
            "use --precision fp32 (or auto for a new run)",
            torch.device(device),
        )
    return chosen
