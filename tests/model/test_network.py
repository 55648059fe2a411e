"""KOSNet / DOPE networks: shapes, gradients, inputs, layouts and precisions."""

from __future__ import annotations

import subprocess
import sys

import pytest
import torch

from kosnet.errors import KosnetError
from kosnet.model import ModelConfigError, ModelInputError, build
from kosnet.model.config import CONFIGS, head_channels

KOS_HEADS = ("keypoints", "links", "circle", "elevation", "azimuth", "inplane_x")
EXPECTED_CHANNELS = {
    "kosnet-kp2": {"keypoints": 2, "links": 2, "circle": 1, "elevation": 36, "azimuth": 72, "inplane_x": 72},
    "kosnet-kp7": {"keypoints": 7, "links": 12, "circle": 1, "elevation": 36, "azimuth": 72, "inplane_x": 72},
    "dope": {"beliefs": 9, "affinities": 16},
}


def _stage_counts(arch: str, config: str) -> dict[str, int]:
    cfg = CONFIGS[config]
    if arch == "dope":
        return {"beliefs": cfg.dope_stages, "affinities": cfg.dope_stages}
    counts = {head: cfg.branch_stages for head in KOS_HEADS}
    counts.update(keypoints=cfg.keypoint_stages, links=cfg.keypoint_stages)
    return counts


def _check_outputs(out: dict, arch: str, config: str, batch: int, h: int, w: int) -> None:
    channels = EXPECTED_CHANNELS[arch]
    assert set(out) == {"stages", *channels}
    assert set(out["stages"]) == set(channels)
    for head, c in channels.items():
        assert out[head].shape == (batch, c, h // 8, w // 8), head
        stages = out["stages"][head]
        assert len(stages) == _stage_counts(arch, config)[head], head
        for s in stages:
            assert s.shape == (batch, c, h // 8, w // 8)
        low = -1.0 if head in ("links", "affinities") else 0.0
        assert out[head].min() >= low and out[head].max() <= 1.0
        assert torch.equal(out[head], stages[-1].clamp(low, 1.0))


@pytest.mark.parametrize("arch", ["kosnet-kp2", "kosnet-kp7", "dope"])
def test_small_output_shapes(arch):
    net = build(arch, "small").eval()
    with torch.no_grad():
        out = net(torch.rand(2, 3, 64, 48))
    _check_outputs(out, arch, "small", 2, 64, 48)


def test_paper_config_sizes_and_shapes():
    # Pinned sizes of the paper network (docs/model.md); forward only on a tiny image to stay fast.
    expected_params = {"kosnet-kp2": 76_491_590, "kosnet-kp7": 77_639_855, "dope": 50_291_926}
    for arch, params in expected_params.items():
        net = build(arch, "paper").eval()
        assert sum(p.numel() for p in net.parameters()) == params, arch
        assert len(net.stages["beliefs" if arch == "dope" else "keypoints"]) == (6 if arch == "dope" else 7)
        if arch != "kosnet-kp2":
            with torch.no_grad():
                out = net(torch.rand(1, 3, 32, 32))
            _check_outputs(out, arch, "paper", 1, 32, 32)


def test_paper_stage_block_pattern():
    net = build("kosnet-kp2", "paper")
    convs = lambda m: [c for c in m.modules() if isinstance(c, torch.nn.Conv2d)]  # noqa: E731
    first, later = net.stages["keypoints"][0], net.stages["keypoints"][1]
    assert [c.kernel_size[0] for c in convs(first)] == [3, 3, 3, 1, 1]
    assert [c.kernel_size[0] for c in convs(later)] == [7, 7, 7, 7, 7, 1, 1]
    # The last block of a stage is a plain conv: no BN / ReLU after it.
    assert isinstance(later.body[-1], torch.nn.Conv2d)
    for head in ("circle", "elevation", "azimuth", "inplane_x"):
        assert len(net.stages[head]) == 2
    # Later stages read concat(F, keypoints, links) = 128 + 2 + 2 channels; branches concat(F, own output).
    assert convs(later)[0].in_channels == 128 + 4
    assert convs(net.stages["azimuth"][1])[0].in_channels == 128 + 72
    # Backbone: ten 3x3 conv blocks of VGG-19-BN, three max-pools (stride 8), then 256 -> 128.
    backbone = convs(net.backbone.features)
    assert [c.out_channels for c in backbone] == [64, 64, 128, 128, 256, 256, 256, 256, 512, 512]
    assert sum(isinstance(m, torch.nn.MaxPool2d) for m in net.backbone.features) == 3
    assert [c.out_channels for c in convs(net.backbone.reduction)] == [256, 128]


def test_objects_get_their_own_channel_blocks():
    net = build("kosnet-kp2", "small", objects=("mug", "plate")).eval()
    with torch.no_grad():
        out = net(torch.rand(1, 3, 32, 32))
    assert out["azimuth"].shape[1] == 144 and out["keypoints"].shape[1] == 4
    assert head_channels("dope", 3)["affinities"] == 48


@pytest.mark.parametrize("arch", ["kosnet-kp2", "kosnet-kp7", "dope"])
def test_gradients_reach_every_head(arch):
    torch.manual_seed(0)
    net = build(arch, "small")
    out = net(torch.rand(2, 3, 32, 32))
    loss = sum(((s - 0.5) ** 2).mean() for stages in out["stages"].values() for s in stages)
    loss.backward()
    for name, p in net.named_parameters():
        assert p.grad is not None, name
        assert torch.isfinite(p.grad).all(), name
        assert p.grad.abs().sum() > 0, name
    # Each head's final map depends on the image through the backbone.
    image = torch.rand(1, 3, 32, 32, requires_grad=True)
    out = net(image)
    for head in EXPECTED_CHANNELS[arch]:
        (g,) = torch.autograd.grad(out["stages"][head][-1].sum(), image, retain_graph=True)
        assert g.abs().sum() > 0, head


def test_unknown_arch_and_config_name_the_field():
    with pytest.raises(ModelConfigError) as err:
        build("kosnet-kp3", "small")
    assert err.value.field == "arch" and isinstance(err.value, ValueError)
    with pytest.raises(ModelConfigError) as err:
        build("dope", "tiny")
    assert err.value.field == "config"
    with pytest.raises(ModelConfigError) as err:
        build("dope", "small", objects=())
    assert err.value.field == "objects"


@pytest.mark.parametrize(
    "image",
    [
        torch.rand(1, 3, 30, 32),
        torch.rand(3, 32, 32),
        torch.rand(1, 4, 32, 32),
        torch.zeros(1, 3, 32, 32, dtype=torch.uint8),
    ],
)
def test_bad_input_is_rejected(image):
    net = build("dope", "small")
    with pytest.raises(ModelInputError) as err:
        net(image)
    assert err.value.field == "image" and isinstance(err.value, KosnetError)


def test_normalisation_is_inside_the_network():
    # A constant ImageNet-mean image becomes zero after normalisation: the first conv sees only zeros.
    net = build("kosnet-kp2", "small").eval()
    seen = {}
    net.backbone.features[0].register_forward_pre_hook(lambda m, i: seen.update(x=i[0]))
    mean = torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1).expand(1, 3, 16, 16)
    with torch.no_grad():
        net(mean.contiguous())
    assert seen["x"].abs().max() < 1e-6


def test_channels_last_and_bf16_match_fp32():
    torch.manual_seed(0)
    net = build("kosnet-kp2", "small").eval()
    image = torch.rand(2, 3, 64, 64)
    with torch.no_grad():
        ref = net(image)
        net_cl = net.to(memory_format=torch.channels_last)
        cl = net_cl(image)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            bf = net_cl(image)
    for head in KOS_HEADS:
        a, b, c = ref["stages"][head][-1], cl["stages"][head][-1], bf["stages"][head][-1].float()
        scale = a.abs().max()
        assert (a - b).abs().max() <= 1e-4 * scale + 1e-5, head
        assert (a - c).abs().max() <= 0.1 * scale, head  # bf16 keeps ~3 significant digits per layer


def test_import_kosnet_does_not_import_torch():
    code = (
        "import kosnet, kosnet.model, kosnet.model.config, kosnet.train, kosnet.train.cli, sys; "
        "print('torch' in sys.modules)"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert result.stdout.strip() == "False"
