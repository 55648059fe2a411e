"""Inference-only conversion: batch norms folded into the convolutions before them.

In eval mode a ``BatchNorm2d`` is a per-channel affine map, ``y = (x - mean) / sqrt(var + eps) *
gamma + beta``, so a ``Conv2d`` followed by one is the same function as a single convolution with
scaled weights and a shifted bias. Every conv + BN block of the network (``blocks.conv_block``) is a
pair of neighbours in an ``nn.Sequential``; folding them removes one full pass over each feature
map. :class:`~kosnet.decode.predictor.Predictor` folds the networks it loads: about 15% less time
per 128x128 image in fp32 on this machine (``benchmarks/bench_model.py``, the ``fold`` rows), with
outputs equal to the unfolded network's to float rounding (tests/model/test_fold.py).
"""

from __future__ import annotations

from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_eval

from kosnet.errors import KosnetError, field_error

__all__ = ["fold_batchnorm"]


def fold_batchnorm(model: nn.Module) -> nn.Module:
    """Fold each ``BatchNorm2d`` that directly follows a ``Conv2d`` in an ``nn.Sequential`` into it.

    The conv is replaced by the folded one and the batch norm by ``nn.Identity``, so module indices
    (and code such as ``features[0]``) stay valid; the model's state dict loses the batch-norm
    entries, so save weights before folding, not after. Changes ``model`` in place and returns it;
    folding a folded model changes nothing.

    Raises:
        KosnetError: the model is in training mode (field ``model``), where batch norm uses batch
            statistics and cannot be folded.
    """
    if model.training:
        raise field_error(KosnetError, "model", "a model in eval mode (call .eval() first)", "training mode")
    for module in model.modules():
        if not isinstance(module, nn.Sequential):
            continue
        for i in range(len(module) - 1):
            conv, bn = module[i], module[i + 1]
            if isinstance(conv, nn.Conv2d) and isinstance(bn, nn.BatchNorm2d) and bn.track_running_stats:
                folded = fuse_conv_bn_eval(conv, bn)
                folded.weight.requires_grad_(False)
                folded.bias.requires_grad_(False)
                module[i] = folded
                module[i + 1] = nn.Identity()
    return model
