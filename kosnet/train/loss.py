"""The L2 loss on every stage's output (paper IV-A), per head."""

from __future__ import annotations

from collections.abc import Mapping

import torch

from kosnet.errors import DataError, field_error

__all__ = ["belief_loss", "check_batch"]


def check_batch(batch: Mapping[str, torch.Tensor], outputs: Mapping, heads: tuple[str, ...]) -> None:
    """Raise :class:`DataError` naming the first target that is missing or has the wrong shape."""
    for head in heads:
        if head not in batch:
            raise field_error(
                DataError, f"batch.{head}", "a target tensor (team-contracts batch format)", "missing"
            )
        expected = tuple(outputs["stages"][head][-1].shape)
        found = tuple(batch[head].shape)
        if found != expected:
            raise field_error(DataError, f"batch.{head}", f"shape {expected}", found)


def belief_loss(
    outputs: Mapping,
    batch: Mapping[str, torch.Tensor],
    weights: Mapping[str, float] | None = None,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Weighted sum over heads of the summed-over-stages mean squared error.

    For head h with stage outputs o_1..o_T (B, C, h, w) and target y: L_h = sum_t mean_i w_i
    mean_{c,y,x} (o_t - y)^2, with w_i the per-sample ``batch["weight"]`` (1 when absent). The
    total is sum_h weights[h] * L_h. Computed in fp32 whatever the autocast dtype.

    Args:
        outputs: the network's forward dict (``outputs["stages"][head]`` lists).
        batch: targets keyed by head (team-contracts format), plus optional ``weight`` (B,).
        weights: per-head loss factors; missing heads weigh 1.

    Returns:
        ``(total, per_head)``: a scalar to backpropagate and the unweighted L_h (detached).
    """
    weights = weights or {}
    stages = outputs["stages"]
    sample_w = batch.get("weight")
    total = None
    per_head: dict[str, torch.Tensor] = {}
    for head, outs in stages.items():
        target = batch[head].float()
        loss = 0.0
        for out in outs:
            err = (out.float() - target).pow(2).mean(dim=tuple(range(1, target.dim())))
            if sample_w is not None:
                err = err * sample_w.to(err.dtype).reshape(-1)
            loss = loss + err.mean()
        per_head[head] = loss.detach()
        term = weights.get(head, 1.0) * loss
        total = term if total is None else total + term
    return total, per_head
