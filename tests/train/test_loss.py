"""The training losses: the paper's L2 per head and the centre-weighted angle cross-entropy."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from kosnet.train.loss import CE_FLOOR, angle_cross_entropy, belief_loss


def _volume(hist: np.ndarray, centre: np.ndarray) -> torch.Tensor:
    """(1, K, h, w) V = G g for one object."""
    return torch.from_numpy(np.einsum("k,yx->kyx", hist, centre)[None].astype(np.float32))


def test_angle_cross_entropy_matches_a_hand_computation():
    rng = np.random.default_rng(0)
    K, h, w = 6, 3, 4
    g = np.array([0.1, 0.5, 1.0, 0.5, 0.1, 0.0])
    G = np.zeros((h, w))
    G[1, 2], G[1, 1] = 1.0, 0.5
    target = _volume(g, G)
    out = torch.from_numpy(rng.uniform(-0.2, 1.0, (1, K, h, w)).astype(np.float32))
    p = g / g.sum()
    expected_num, expected_den = 0.0, 0.0
    for y, x in ((1, 2), (1, 1)):
        q = np.maximum(out[0, :, y, x].numpy().astype(np.float64), CE_FLOOR)
        q = q / q.sum()
        expected_num += G[y, x] * -(p * np.log(q)).sum()
        expected_den += G[y, x]
    got = angle_cross_entropy(out, target, n_objects=1)
    assert got.item() == pytest.approx(expected_num / expected_den, rel=1e-5)


def test_angle_cross_entropy_is_least_at_the_target_and_chance_when_flat():
    K = 72
    bins = np.arange(K)
    g = np.exp(-0.5 * ((bins - 30) / 2.0) ** 2)
    G = np.zeros((4, 4))
    G[2, 2] = 1.0
    target = _volume(g, G)
    at_target = angle_cross_entropy(target.clone(), target, 1).item()
    entropy = -(g / g.sum() * np.log(np.maximum(g, CE_FLOOR) / np.maximum(g, CE_FLOOR).sum())).sum()
    assert at_target == pytest.approx(entropy, rel=1e-4)
    flat = angle_cross_entropy(torch.ones_like(target), target, 1).item()
    assert flat == pytest.approx(math.log(K), rel=1e-6)
    shifted = angle_cross_entropy(torch.roll(target, 10, dims=1), target, 1).item()
    assert at_target < flat < shifted


def test_angle_cross_entropy_weighs_objects_blocks_and_samples():
    g1, g2 = np.array([1.0, 0.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0, 0.0])
    G = np.ones((1, 1))
    target = torch.cat([_volume(g1, G), _volume(g2, G)], dim=1)  # two objects, one pixel
    perfect = target.clone()
    wrong = torch.cat([_volume(g1, G), _volume(g1, G)], dim=1)  # object 2 predicts object 1's bin
    assert angle_cross_entropy(perfect, target, 2).item() < 1e-2
    # Object 2 alone is wrong: CE = -log(floor / (1 + 3 floor)), averaged over 2 equal-weight objects.
    expected = 0.5 * -math.log(CE_FLOOR / (1 + 3 * CE_FLOOR)) + 0.5 * -math.log(1 / (1 + 3 * CE_FLOOR))
    assert angle_cross_entropy(wrong, target, 2).item() == pytest.approx(expected, rel=1e-5)
    # A zero sample weight takes a sample out; an image with no centres gives 0, not NaN.
    batch = torch.cat([perfect, wrong])
    both = torch.cat([target, target])
    assert angle_cross_entropy(batch, both, 2, torch.tensor([1.0, 0.0])).item() < 1e-2
    empty = angle_cross_entropy(wrong, torch.zeros_like(target), 2)
    assert torch.isfinite(empty) and empty.item() == 0.0


def _outputs_and_batch(seed: int = 0):
    rng = torch.Generator().manual_seed(seed)
    heads = {"keypoints": 2, "links": 2, "circle": 1, "elevation": 36, "azimuth": 72, "inplane_x": 72}
    batch = {k: torch.rand(2, c, 4, 4, generator=rng) for k, c in heads.items()}
    outs = {
        k: [torch.rand(2, c, 4, 4, generator=rng, requires_grad=True) for _ in range(2)]
        for k, c in heads.items()
    }
    return {"stages": outs}, batch


def test_belief_loss_adds_the_weighted_cross_entropy_and_logs_it():
    outputs, batch = _outputs_and_batch()
    l2_total, l2_heads = belief_loss(outputs, batch)
    total, per_head = belief_loss(outputs, batch, angle_ce=0.25)
    assert set(per_head) == set(l2_heads) | {"elevation_ce", "azimuth_ce", "inplane_x_ce"}
    ce = sum(per_head[f"{h}_ce"] for h in ("elevation", "azimuth", "inplane_x"))
    assert total.item() == pytest.approx(l2_total.item() + 0.25 * ce.item(), rel=1e-6)
    expected_az = sum(angle_cross_entropy(o, batch["azimuth"], 1) for o in outputs["stages"]["azimuth"])
    assert per_head["azimuth_ce"].item() == pytest.approx(expected_az.item(), rel=1e-6)
    total.backward()
    assert all(o.grad is not None and o.grad.abs().sum() > 0 for o in outputs["stages"]["azimuth"])


def test_belief_loss_is_the_mean_squared_error_summed_over_stages():
    outputs, batch = _outputs_and_batch(1)
    total, per_head = belief_loss(outputs, batch, {"circle": 3.0})
    for head, outs in outputs["stages"].items():
        expected = sum(((o - batch[head]) ** 2).mean() for o in outs)
        assert per_head[head].item() == pytest.approx(expected.item(), rel=1e-6)
    expected_total = sum(per_head.values()) + 2.0 * per_head["circle"]
    assert total.item() == pytest.approx(expected_total.item(), rel=1e-6)
