"""Weights files (safetensors + JSON sidecar), ImageNet backbone loading, FLOP counting."""

from __future__ import annotations

import hashlib
import json

import pytest
import torch
from torch import nn
from torch.utils.flop_counter import FlopCounterMode

from kosnet.errors import WeightsError
from kosnet.model import build, count_flops, count_params, load_weights, save_weights
from kosnet.model.blocks import Backbone, load_imagenet_backbone
from kosnet.model.config import SMALL, VGG19_BN_WIDTHS
from kosnet.model.weights import META_KEYS


@pytest.fixture
def saved(tmp_path):
    torch.manual_seed(1)
    net = build("kosnet-kp7", "small", objects=("mug",)).eval()
    path = tmp_path / "model.safetensors"
    meta = save_weights(
        net,
        path,
        input_size=(64, 48),
        train_command="kosnet train --steps 2",
        data_seeds=[7],
        metrics={"final_loss": 0.5},
    )
    return net, path, meta


def test_round_trip(saved):
    net, path, meta = saved
    loaded, meta2 = load_weights(path)
    assert meta2 == meta == json.loads(path.with_suffix(".json").read_text())
    assert set(META_KEYS) <= set(meta)
    assert meta["input_size"] == [64, 48] and meta["arch"] == "kosnet-kp7" and meta["config"] == "small"
    assert meta["bins"] == {"elevation": 36, "azimuth": 72, "inplane_x": 72}
    assert meta["sha256"] == hashlib.sha256(path.read_bytes()).hexdigest()
    assert not loaded.training
    image = torch.rand(1, 3, 32, 32)
    with torch.no_grad():
        a, b = net(image), loaded(image)
    for head in net.heads:
        assert torch.equal(a[head], b[head])
    # The sidecar path works too.
    assert load_weights(path.with_suffix(".json"))[1] == meta


def test_channels_last_model_saves(tmp_path):
    net = build("dope", "small").to(memory_format=torch.channels_last)
    meta = save_weights(net, tmp_path / "w.safetensors", input_size=(32, 32))
    assert meta["bins"] == {}
    load_weights(tmp_path / "w.safetensors")


def test_corrupted_weights_are_refused(saved):
    _, path, _ = saved
    blob = bytearray(path.read_bytes())
    blob[len(blob) // 2] ^= 0x55
    path.write_bytes(bytes(blob))
    with pytest.raises(WeightsError, match="sha256"):
        load_weights(path)


def test_truncated_weights_are_refused(saved):
    _, path, _ = saved
    path.write_bytes(path.read_bytes()[:1000])
    with pytest.raises(WeightsError, match="truncated"):
        load_weights(path)


def test_truncated_file_with_matching_hash_is_still_refused(saved):
    # Someone truncated the file and "fixed" the sidecar: safetensors itself must refuse it.
    _, path, meta = saved
    blob = path.read_bytes()[:1000]
    path.write_bytes(blob)
    meta["sha256"] = hashlib.sha256(blob).hexdigest()
    path.with_suffix(".json").write_text(json.dumps(meta))
    with pytest.raises(WeightsError, match="cannot read"):
        load_weights(path)


def test_missing_or_bad_sidecar(saved):
    _, path, meta = saved
    side = path.with_suffix(".json")
    side.write_text("{not json")
    with pytest.raises(WeightsError, match="JSON"):
        load_weights(path)
    side.write_text(json.dumps({k: v for k, v in meta.items() if k != "bins"}))
    with pytest.raises(WeightsError, match="bins"):
        load_weights(path)
    side.unlink()
    with pytest.raises(WeightsError, match="sidecar"):
        load_weights(path)


def test_weights_of_another_arch_are_refused(saved):
    _, path, meta = saved
    meta["arch"] = "kosnet-kp2"  # hash still matches: the tensors do not fit
    path.with_suffix(".json").write_text(json.dumps(meta))
    with pytest.raises(WeightsError, match="does not fit"):
        load_weights(path)


def _fake_vgg19_bn_state(widths) -> dict[str, torch.Tensor]:
    """A torchvision-format vgg19_bn state dict (features.* of the first ten blocks + a classifier)."""
    backbone = Backbone(widths, ())
    state = {
        f"features.{k}": torch.randn_like(v.float()).to(v.dtype)
        for k, v in backbone.features.state_dict().items()
    }
    state = {k: v for k, v in state.items() if not k.endswith("num_batches_tracked")}  # older files lack them
    state["features.34.weight"] = torch.zeros(512, 512, 3, 3)  # later VGG blocks are ignored
    state["classifier.0.weight"] = torch.zeros(4, 4)
    return state


def test_imagenet_backbone_loads_torchvision_keys(tmp_path):
    # The paper backbone mirrors torchvision's vgg19_bn().features indices.
    backbone = Backbone(VGG19_BN_WIDTHS, (256, 128))
    keys = backbone.features.state_dict()
    assert keys["0.weight"].shape == (64, 3, 3, 3)
    assert keys["1.running_var"].shape == (64,)
    assert keys["30.weight"].shape == (512, 512, 3, 3)
    assert len(backbone.features) == 33
    # Loading, exercised on the small widths (same layout) to stay fast.
    state = _fake_vgg19_bn_state(SMALL.backbone_widths)
    path = tmp_path / "vgg19_bn.pth"
    torch.save(state, path)
    net = build("kosnet-kp2", SMALL, backbone_weights=path)
    assert torch.equal(net.backbone.features[30].weight, state["features.30.weight"])
    assert torch.equal(net.backbone.features[31].running_mean, state["features.31.running_mean"])


def test_imagenet_backbone_errors(tmp_path):
    backbone = Backbone(SMALL.backbone_widths, ())
    with pytest.raises(WeightsError, match="backbone_weights"):
        load_imagenet_backbone(backbone, tmp_path / "missing.pth")
    wrong = tmp_path / "wrong.pth"
    state = _fake_vgg19_bn_state(SMALL.backbone_widths)
    state["features.0.weight"] = torch.zeros(64, 3, 3, 3)  # paper width into the small network
    torch.save(state, wrong)
    with pytest.raises(WeightsError, match="shape"):
        load_imagenet_backbone(backbone, wrong)
    state = _fake_vgg19_bn_state(SMALL.backbone_widths)
    del state["features.3.weight"]
    torch.save(state, wrong)
    with pytest.raises(WeightsError, match="missing"):
        load_imagenet_backbone(backbone, wrong)


@pytest.mark.parametrize(
    ("content", "exc_name"), [(b"", "EOFError"), (b"hello world\n", "KeyError"), (b"\x80\x02junk", "error")]
)
def test_unreadable_backbone_weights_give_a_reason(tmp_path, content, exc_name):
    # an empty file makes torch raise a bare EOFError(): the message must still say why
    bad = tmp_path / "afile"
    bad.write_bytes(content)
    expected = "backbone_weights: cannot read .* safely: not a torch state-dict"
    with pytest.raises(WeightsError, match=expected) as info:
        load_imagenet_backbone(Backbone(SMALL.backbone_widths, ()), bad)
    message = str(info.value)
    assert info.value.field == "backbone_weights"
    assert "\n" not in message
    assert message.endswith(")") and not message.endswith("()")
    assert f"({exc_name}" in message


def test_flop_count_matches_torch_counter():
    net = build("kosnet-kp2", "small").eval()
    ours = count_flops(net, (64, 48))
    with FlopCounterMode(display=False) as counter, torch.no_grad():
        net(torch.zeros(1, 3, 48, 64))
    bias_adds = 0
    hooks = []

    def hook(m, _i, out):
        nonlocal bias_adds
        bias_adds += out.numel() if m.bias is not None else 0

    hooks = [m.register_forward_hook(hook) for m in net.modules() if isinstance(m, nn.Conv2d)]
    with torch.no_grad():
        net(torch.zeros(1, 3, 48, 64))
    for h in hooks:
        h.remove()
    assert ours - bias_adds == counter.get_total_flops()


def test_param_count_excludes_buffers():
    net = build("dope", "small")
    assert count_params(net) == sum(p.numel() for p in net.parameters())
    assert "mean" not in net.state_dict()  # normalisation constants are not weights
