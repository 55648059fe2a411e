"""Weight averaging (SWA, model soups) and the BatchNorm statistics recomputed after it."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from kosnet.errors import WeightsError
from kosnet.model import build, load_weights, save_weights
from kosnet.train.averaging import average_weights, recompute_batchnorm
from tests.train.synthetic import SyntheticKosDataset


def _saved(tmp_path, name, seed, objects=("mug",)):
    torch.manual_seed(seed)
    net = build("kosnet-kp7", "small", objects=objects).eval()
    for m in net.modules():  # non-default statistics, so that averaging them is checked too
        if isinstance(m, nn.BatchNorm2d):
            m.running_mean.uniform_(-1, 1)
            m.running_var.uniform_(0.5, 2)
            m.num_batches_tracked.fill_(seed)
    path = tmp_path / f"{name}.safetensors"
    save_weights(net, path, input_size=(64, 64), train_command=f"train {name}")
    return net, path


def test_the_average_is_the_weighted_mean_of_every_float_tensor(tmp_path):
    a, path_a = _saved(tmp_path, "a", 1)
    b, path_b = _saved(tmp_path, "b", 2)
    avg, metas = average_weights([path_a, path_b], [1.0, 3.0])
    assert [m["train_command"] for m in metas] == ["train a", "train b"]
    assert not avg.training
    sa, sb, s = a.state_dict(), b.state_dict(), avg.state_dict()
    assert set(s) == set(sa)
    for key, value in s.items():
        if value.is_floating_point():
            torch.testing.assert_close(value, (sa[key] + 3 * sb[key]) / 4, rtol=1e-6, atol=1e-7)
        else:  # num_batches_tracked: the first file's
            assert torch.equal(value, sa[key])
    # One network averaged with itself is itself, output for output.
    same, _ = average_weights([path_a, path_a, path_a])
    image = torch.rand(1, 3, 64, 64)
    with torch.no_grad():
        out_a, out_same = a(image), same(image)
    for head in a.heads:
        torch.testing.assert_close(out_same[head], out_a[head], rtol=1e-5, atol=1e-6)


def test_networks_that_differ_or_bad_factors_are_refused_by_name(tmp_path):
    _, path_a = _saved(tmp_path, "a", 1)
    _, path_p = _saved(tmp_path, "p", 2, objects=("plate",))
    with pytest.raises(WeightsError, match=r"p\.safetensors: objects: expected \['mug'\]"):
        average_weights([path_a, path_p])
    with pytest.raises(WeightsError, match="paths: expected at least one"):
        average_weights([])
    with pytest.raises(WeightsError, match="factors: expected 1 weights"):
        average_weights([path_a], [1.0, 2.0])
    for bad in ([-1.0], [0.0], [float("nan")]):
        with pytest.raises(WeightsError, match="factors: expected finite weights >= 0"):
            average_weights([path_a], bad)
    side = path_a.with_suffix(".json")
    side.write_text(side.read_text().replace('"sha256": "', '"sha256": "0'))
    with pytest.raises(WeightsError, match="sha256"):
        average_weights([path_a])


def test_batchnorm_statistics_are_those_of_the_images_seen(tmp_path):
    _, path = _saved(tmp_path, "a", 3)
    net, _ = load_weights(path)
    weights_before = {k: v.clone() for k, v in net.state_dict().items() if "running" not in k}
    first_bn = next(m for m in net.modules() if isinstance(m, nn.BatchNorm2d))
    seen: list[torch.Tensor] = []
    first_bn.register_forward_pre_hook(lambda _m, args: seen.append(args[0].detach().clone()))
    dataset = SyntheticKosDataset(n=12, input_size=(64, 64))
    n = recompute_batchnorm(net, dataset, images=8, batch_size=4, channels_last=False)
    assert n == 8 and len(seen) == 2 and not net.training
    inputs = torch.cat(seen)  # (8, C, H, W): two equal batches, so the running mean is their mean
    torch.testing.assert_close(first_bn.running_mean, inputs.mean(dim=(0, 2, 3)), rtol=1e-4, atol=1e-5)
    # The running variance is the mean of the batches' unbiased variances, near the pooled one.
    pooled = inputs.transpose(0, 1).reshape(inputs.shape[1], -1).var(dim=1)
    torch.testing.assert_close(first_bn.running_var, pooled, rtol=0.05, atol=1e-4)
    for key, value in net.state_dict().items():  # only the statistics moved
        if key in weights_before and "num_batches" not in key:
            assert torch.equal(value, weights_before[key]), key
    # The subset is seeded: the same call gives the same statistics.
    again, _ = load_weights(path)
    recompute_batchnorm(again, dataset, images=8, batch_size=4, channels_last=False)
    torch.testing.assert_close(again.state_dict(), net.state_dict())
    # A short last batch would weigh as much as a full one: it is dropped (10 drawn, 8 seen).
    seen.clear()
    assert recompute_batchnorm(net, dataset, images=10, batch_size=4, channels_last=False) == 8
    assert [len(x) for x in seen] == [4, 4]
    assert recompute_batchnorm(net, dataset, images=3, batch_size=4, channels_last=False) == 3
    with pytest.raises(WeightsError, match="images: expected an integer >= 1"):
        recompute_batchnorm(net, dataset, images=0)
    with pytest.raises(WeightsError, match="batch_size: expected an integer >= 1"):
        recompute_batchnorm(net, dataset, batch_size=0)
