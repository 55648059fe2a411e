"""Parameter and FLOP counts of a network, from forward hooks on its convolutions.

A FLOP here is one multiply or one add: a multiply-accumulate counts 2. Only convolutions are
counted (bias adds included); BN, ReLU, pooling and concatenation are a fraction of a percent.
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["count_params", "count_flops", "model_summary"]


def count_params(model: nn.Module) -> int:
    """Number of trainable parameters (BN running statistics excluded)."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)


def _conv_flops(module: nn.Conv2d, out: torch.Tensor) -> int:
    kh, kw = module.kernel_size
    per_output = 2 * (module.in_channels // module.groups) * kh * kw
    if module.bias is not None:
        per_output += 1
    return per_output * out.numel()


@torch.no_grad()
def count_flops(model: nn.Module, input_size: tuple[int, int], batch: int = 1) -> int:
    """FLOPs of one forward pass of ``model`` on a (batch, 3, H, W) image.

    Args:
        model: any module whose forward takes one image tensor.
        input_size: (W, H) in pixels.
        batch: images per pass.

    Returns:
        Total convolution FLOPs (2 per multiply-accumulate).

    Example:
        >>> conv = nn.Conv2d(3, 8, 3, padding=1)
        >>> count_flops(conv, (4, 4))  # 8 * 16 outputs * (2 * 27 + 1)
        7040
    """
    width, height = input_size
    total = 0

    def hook(module: nn.Module, _inputs: tuple, out: torch.Tensor) -> None:
        nonlocal total
        total += _conv_flops(module, out)

    handles = [m.register_forward_hook(hook) for m in model.modules() if isinstance(m, nn.Conv2d)]
    was_training = model.training
    try:
        model.eval()
        param = next(model.parameters(), None)
        device = param.device if param is not None else torch.device("cpu")
        model(torch.zeros(batch, 3, height, width, device=device))
    finally:
        for h in handles:
            h.remove()
        model.train(was_training)
    return total


def model_summary(
    model: nn.Module, input_sizes: tuple[tuple[int, int], ...] = ((128, 128), (400, 400))
) -> dict:
    """``{"params": int, "gflops": {"WxH": float}}`` for a network (one image, forward only)."""
    return {
        "params": count_params(model),
        "gflops": {f"{w}x{h}": count_flops(model, (w, h)) / 1e9 for w, h in input_sizes},
    }


def main() -> None:
    """Print the parameter / FLOP table of docs/model.md: ``python -m kosnet.model.flops``."""
    from kosnet.model.config import ARCHS, CONFIGS
    from kosnet.model.factory import build

    print("| config | arch | parameters | GFLOPs 128x128 | GFLOPs 400x400 |")
    print("|---|---|---:|---:|---:|")
    for config in CONFIGS:
        for arch in ARCHS:
            s = model_summary(build(arch, config))
            print(
                f"| {config} | {arch} | {s['params']:,} | {s['gflops']['128x128']:.2f} "
                f"| {s['gflops']['400x400']:.1f} |"
            )


if __name__ == "__main__":
    main()
