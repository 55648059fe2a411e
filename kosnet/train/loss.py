"""The L2 loss on every stage's output (paper IV-A), per head."""

from __future__ import annotations

from collections.abc import Mapping

import torch

from kosnet.errors import DataError, field_error

__all__ = ["ANGLE_HEADS", "angle_cross_entropy", "belief_loss", "check_batch"]

ANGLE_HEADS = ("elevation", "azimuth", "inplane_x")
"""The belief volumes, joint over the centre pixel and one angle (DESIGN section 3)."""

CE_FLOOR = 1e-3
"""Outputs are clamped to this before normalising, in :func:`angle_cross_entropy`."""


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


def angle_cross_entropy(
    out: torch.Tensor, target: torch.Tensor, n_objects: int, sample_w: torch.Tensor | None = None
) -> torch.Tensor:
    """Centre-weighted cross-entropy between the target and predicted angle histograms.

    A volume V[k, y, x] = G(y, x) g(k) holds at every pixel a histogram g scaled by the centre belief
    G = max_k V (g peaks at 1). The decoder reads the histogram at the centre peak as the clipped,
    normalised output (``kosnet.decode``); this loss scores exactly that reading:
    L = sum_{b,y,x} w G CE(p, q) / sum w G, with p = V / sum_k V and q = max(o, CE_FLOOR) / sum_k (same).
    Beside the paper's L2, which spends almost all its gradient on the zeros away from centres, it
    makes the angle branches learn the histogram's shape where it is read (docs/training.md).

    Args:
        out, target: (B, n K, h, w), n objects of K bins each.
        n_objects: n.
        sample_w: optional (B,) per-sample weights.

    Returns:
        A scalar (0 when no pixel has centre belief).
    """
    B, C, h, w = target.shape
    K = C // n_objects
    t = target.float().reshape(B, n_objects, K, h, w)
    o = out.float().reshape(B, n_objects, K, h, w).clamp_min(CE_FLOOR)
    centre = t.amax(dim=2)
    p = t / t.sum(dim=2, keepdim=True).clamp_min(1e-12)
    log_q = o.log() - o.sum(dim=2, keepdim=True).log()
    ce = -(p * log_q).sum(dim=2)
    if sample_w is not None:
        centre = centre * sample_w.float().reshape(-1, 1, 1, 1)
    return (centre * ce).sum() / centre.sum().clamp_min(1e-6)


def belief_loss(
    outputs: Mapping,
    batch: Mapping[str, torch.Tensor],
    weights: Mapping[str, float] | None = None,
    angle_ce: float = 0.0,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Weighted sum over heads of the summed-over-stages mean squared error.

    For head h with stage outputs o_1..o_T (B, C, h, w) and target y: L_h = sum_t mean_i w_i
    mean_{c,y,x} (o_t - y)^2, with w_i the per-sample ``batch["weight"]`` (1 when absent). The
    total is sum_h weights[h] * L_h. Computed in fp32 whatever the autocast dtype.

    Args:
        outputs: the network's forward dict (``outputs["stages"][head]`` lists).
        batch: targets keyed by head (team-contracts format), plus optional ``weight`` (B,).
        weights: per-head loss factors; missing heads weigh 1.
        angle_ce: weight of :func:`angle_cross_entropy`, summed over stages, added for each angle
            head (0: the paper's L2 alone). Its unweighted value is logged as ``<head>_ce``.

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
    if angle_ce > 0.0:
        n_objects = int(stages["circle"][-1].shape[1])
        for head in ANGLE_HEADS:
            ce = sum(angle_cross_entropy(out, batch[head], n_objects, sample_w) for out in stages[head])
            per_head[f"{head}_ce"] = ce.detach()
            total = total + angle_ce * ce
    return total, per_head
