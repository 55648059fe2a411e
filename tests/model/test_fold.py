"""Batch norms folded into convolutions (kosnet.model.fold_batchnorm): same outputs, no BN left."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from kosnet.errors import KosnetError
from kosnet.model import build, fold_batchnorm


def _network_with_trained_statistics(arch):
    """A small network whose batch norms hold non-trivial running statistics and affine terms."""
    torch.manual_seed(0)
    net = build(arch, "small", ("mug", "plate"))
    with torch.no_grad():
        for m in net.modules():
            if isinstance(m, nn.BatchNorm2d):
                m.running_mean.uniform_(-0.2, 0.2)
                m.running_var.uniform_(0.3, 3.0)
                m.weight.uniform_(0.5, 1.5)
                m.bias.uniform_(-0.1, 0.1)
    return net.eval()


@pytest.mark.parametrize("arch", ["kosnet-kp7", "dope"])
def test_folded_network_gives_the_same_maps_without_batch_norms(arch):
    net = _network_with_trained_statistics(arch)
    image = torch.rand(2, 3, 64, 64)
    with torch.inference_mode():
        before = net(image)
    n_bn = sum(isinstance(m, nn.BatchNorm2d) for m in net.modules())
    assert n_bn > 10
    folded = fold_batchnorm(net)
    assert folded is net
    assert not any(isinstance(m, nn.BatchNorm2d) for m in folded.modules())
    assert sum(isinstance(m, nn.Identity) for m in folded.modules()) == n_bn  # indices kept
    with torch.inference_mode():
        after = folded(image)
    for head in net.heads:
        scale = before[head].abs().max().item() + 1e-6
        assert (after[head] - before[head]).abs().max().item() <= 1e-5 * scale, head
    # Folding twice changes nothing.
    with torch.inference_mode():
        again = fold_batchnorm(folded)(image)
    for head in net.heads:
        assert torch.equal(again[head], after[head])


def test_folding_a_training_model_is_refused():
    net = build("kosnet-kp2", "small", ("mug",))
    with pytest.raises(KosnetError, match="model: expected a model in eval mode"):
        fold_batchnorm(net.train())


def test_the_predictor_runs_a_folded_network():
    from kosnet.decode.predictor import Predictor

    predictor = Predictor("kosnet-small")
    assert not any(isinstance(m, nn.BatchNorm2d) for m in predictor.model.modules())
    assert predictor.model.backbone.features[0].weight.is_contiguous(memory_format=torch.channels_last)
