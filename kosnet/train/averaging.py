"""Weight averaging: one network from several trained networks of the same architecture.

Averaging the weights of checkpoints taken along one training run (stochastic weight averaging,
Izmailov et al., 2018) or of runs fine-tuned from one network (model soups, Wortsman et al., 2022)
gives a network that sits nearer the middle of the low-loss region than any one of them, for no
extra cost at inference. It works only for networks that share an ancestor: two networks trained
from different random starts are not averaged into anything useful.

The BatchNorm running statistics of an average are not those of the averaged network's activations;
:func:`recompute_batchnorm` estimates them again from training images, with
``torch.optim.swa_utils.update_bn``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch
from torch import nn
from torch.utils.data import DataLoader, Dataset, Subset

from kosnet.errors import WeightsError, field_error
from kosnet.model.weights import load_weights

# Sidecar entries that must agree for two networks to be averaged.
_SAME = ("arch", "config", "objects", "input_size", "bins")


def average_weights(
    paths: Sequence[str | Path], factors: Sequence[float] | None = None
) -> tuple[nn.Module, list[dict[str, Any]]]:
    """The weighted mean of the floating-point tensors of several networks.

    Args:
        paths: ``.safetensors`` files (each with its sidecar; the sha256 is checked on loading).
        factors: one non-negative weight per file, not all zero (default: equal weights).

    Returns:
        The network of the first file with the averaged tensors loaded, in eval mode, and the
        sidecars of all files in order. Integer buffers (BatchNorm's ``num_batches_tracked``) are
        the first file's.

    Raises:
        WeightsError: no files, a factor list of the wrong length or with a negative, non-finite or
            all-zero weight, or networks whose arch, config, objects, input size or bins differ (the
            field is named).
    """
    paths = [Path(p) for p in paths]
    if not paths:
        raise field_error(WeightsError, "paths", "at least one .safetensors file", "none")
    if factors is None:
        factors = [1.0] * len(paths)
    factors = [float(f) for f in factors]
    if len(factors) != len(paths):
        raise field_error(WeightsError, "factors", f"{len(paths)} weights, one per file", len(factors))
    if not all(math.isfinite(f) and f >= 0 for f in factors) or sum(factors) <= 0:
        raise field_error(WeightsError, "factors", "finite weights >= 0, not all zero", factors)
    loaded = [load_weights(p) for p in paths]
    first_model, first_meta = loaded[0]
    for path, (_, meta) in zip(paths[1:], loaded[1:], strict=True):
        for key in _SAME:
            if meta.get(key) != first_meta.get(key):
                expected = f"{first_meta.get(key)!r} (as in {paths[0]})"
                raise field_error(WeightsError, f"{path}: {key}", expected, meta.get(key))
    total = sum(factors)
    states = [model.state_dict() for model, _ in loaded]
    averaged = {}
    for key, value in states[0].items():
        if value.is_floating_point():
            acc = torch.zeros_like(value, dtype=torch.float64)
            for factor, state in zip(factors, states, strict=True):
                acc += factor * state[key].to(torch.float64)
            averaged[key] = (acc / total).to(value.dtype)
        else:
            averaged[key] = value.clone()
    first_model.load_state_dict(averaged)
    first_model.eval()
    return first_model, [meta for _, meta in loaded]


def recompute_batchnorm(
    model: nn.Module,
    dataset: Dataset,
    *,
    images: int = 1024,
    batch_size: int = 32,
    seed: int = 0,
    channels_last: bool = True,
) -> int:
    """Estimate every BatchNorm layer's running mean and variance again from ``dataset``'s images.

    The statistics are the plain (cumulative) average over the batches of a seeded random subset of
    ``images`` items, as ``torch.optim.swa_utils.update_bn`` computes them (every batch weighs alike,
    so a short last batch is dropped when there is a full one); no weight changes. The batches go
    to the model's device. The model is left in eval mode.

    Args:
        model: the network (its BatchNorm layers are updated in place).
        dataset: items with an ``"image"`` tensor (``kosnet.data.dataset.BopKosDataset``, with the
            training augmentation so that the statistics are those the network was trained under).
        images: how many items to draw (at most ``len(dataset)``).
        batch_size: images per forward pass.
        seed: seed of the subset's draw.
        channels_last: the memory format training used.

    Returns:
        The number of images seen (a multiple of ``batch_size`` unless fewer were drawn).

    Raises:
        WeightsError: ``images`` or ``batch_size`` below 1, or an empty dataset.
    """
    if isinstance(images, bool) or not isinstance(images, int) or images < 1:
        raise field_error(WeightsError, "images", "an integer >= 1", images)
    if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
        raise field_error(WeightsError, "batch_size", "an integer >= 1", batch_size)
    if len(dataset) == 0:
        raise field_error(WeightsError, "dataset", "at least one image", 0)
    generator = torch.Generator().manual_seed(seed)
    chosen = torch.randperm(len(dataset), generator=generator)[: min(images, len(dataset))].tolist()
    # update_bn weighs every batch alike, so a short last batch is dropped when there is a full one.
    drop_last = len(chosen) >= batch_size
    loader = DataLoader(Subset(dataset, chosen), batch_size=batch_size, shuffle=False, drop_last=drop_last)
    memory_format = torch.channels_last if channels_last else torch.contiguous_format
    device = next(model.parameters()).device
    batches = (batch["image"].contiguous(memory_format=memory_format) for batch in loader)
    torch.optim.swa_utils.update_bn(batches, model, device=device)
    model.eval()
    return len(chosen) - len(chosen) % batch_size if drop_last else len(chosen)
