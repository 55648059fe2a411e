"""Untrusted files: weights are safetensors checked by sha256, checkpoints load with weights_only=True,
and a pickle that would run code is refused without the code ever running."""

from __future__ import annotations

import ast
import hashlib
import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from kosnet.errors import WeightsError
from kosnet.model.weights import load_weights, read_weights_meta

from .conftest import REPO, assert_one_line_error, child_env, kosnet


class _WritesAFile:
    """Unpickling this runs ``exec``, which writes ``marker``: a checkpoint that would run code."""

    def __init__(self, marker: Path) -> None:
        self.marker = str(marker)

    def __reduce__(self):
        return (exec, (f"open({self.marker!r}, 'w').write('the payload ran')",))


def _malicious_checkpoint(path: Path, marker: Path) -> Path:
    # A plausible checkpoint: the keys a resume looks for, with the payload inside the RNG state.
    torch.save(
        {"format": "kosnet-checkpoint/1", "step": 2, "model": {}, "rng": {"python": _WritesAFile(marker)}},
        path,
    )
    return path


def test_the_payload_is_live_when_unpickled_unsafely(tmp_path):
    """Control: with weights_only=False the crafted file really does run its code (in a child)."""
    marker = tmp_path / "ran.txt"
    path = _malicious_checkpoint(tmp_path / "checkpoint.pt", marker)
    code = f"import torch; torch.load({str(path)!r}, weights_only=False)"
    subprocess.run([sys.executable, "-c", code], check=True, cwd=REPO, env=child_env(), timeout=120)
    assert marker.read_text() == "the payload ran"


def test_malicious_checkpoint_is_refused_by_the_loader(tmp_path):
    from kosnet.train.checkpoint import load_checkpoint

    marker = tmp_path / "pwned.txt"
    path = _malicious_checkpoint(tmp_path / "checkpoint.pt", marker)
    with pytest.raises(WeightsError, match="unsafe"):
        load_checkpoint(path)
    assert not marker.exists()


def test_malicious_checkpoint_is_refused_by_kosnet_train(tmp_path, tiny_dataset):
    """``kosnet train --out DIR`` resumes from DIR/checkpoint.pt: the crafted one stops the run."""
    out = tmp_path / "run"
    out.mkdir()
    marker = tmp_path / "pwned.txt"
    _malicious_checkpoint(out / "checkpoint.pt", marker)
    res = kosnet(
        "train",
        "--data",
        str(tiny_dataset),
        "--out",
        str(out),
        "--steps",
        "2",
        "--batch-size",
        "2",
        "--input-size",
        "32x32",
        "--uncertainty",
        "spike",
        "--no-progress",
    )
    assert_one_line_error(res, "checkpoint", "unsafe", str(out / "checkpoint.pt"))
    assert not marker.exists(), "the pickled code ran"
    assert sorted(p.name for p in out.iterdir()) == ["checkpoint.pt"], "nothing was trained or written"


def test_truncated_checkpoint_stops_a_resume_with_one_line(tmp_path, tiny_dataset):
    from kosnet.train.checkpoint import save_checkpoint

    out = tmp_path / "run"
    save_checkpoint(out / "checkpoint.pt", {"step": 1, "model": {"w": torch.zeros(1000)}})
    blob = (out / "checkpoint.pt").read_bytes()
    (out / "checkpoint.pt").write_bytes(blob[: len(blob) // 2])
    res = kosnet(
        "train",
        "--data",
        str(tiny_dataset),
        "--out",
        str(out),
        "--steps",
        "2",
        "--batch-size",
        "2",
        "--input-size",
        "32x32",
        "--uncertainty",
        "spike",
        "--no-progress",
    )
    assert_one_line_error(res, "checkpoint", "truncated", "delete it")


def test_pickle_posing_as_safetensors_is_refused_and_never_runs(tmp_path):
    """A pickle renamed ``.safetensors``, even with a sidecar whose sha256 matches it."""
    marker = tmp_path / "pwned.txt"
    path = tmp_path / "evil.safetensors"
    torch.save({"w": _WritesAFile(marker)}, path)
    meta = {
        "arch": "kosnet-kp2",
        "config": "small",
        "objects": ["mug"],
        "input_size": [64, 64],
        "bins": {"elevation": 36, "azimuth": 72, "inplane_x": 72},
        "train_command": "t",
        "data_seeds": [0],
        "metrics": {},
        "sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
    }
    path.with_suffix(".json").write_text(json.dumps(meta))
    with pytest.raises(WeightsError, match="cannot read"):
        load_weights(path)
    assert not marker.exists()


def test_malicious_backbone_weights_are_refused(tmp_path):
    from kosnet.model.blocks import load_imagenet_backbone
    from kosnet.model.factory import build

    marker = tmp_path / "pwned.txt"
    path = tmp_path / "vgg19_bn.pth"
    torch.save({"features.0.weight": _WritesAFile(marker)}, path)
    with pytest.raises(WeightsError, match="safely"):
        load_imagenet_backbone(build("kosnet-kp2", "paper", ("mug",)).backbone, path)
    assert not marker.exists()


def test_every_torch_load_in_the_package_is_weights_only():
    """Static check: every ``torch.load`` call in kosnet/ and fusion/ passes ``weights_only=True``."""
    calls = []
    for path in sorted([*(REPO / "kosnet").rglob("*.py"), *(REPO / "fusion").rglob("*.py")]):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if (
                isinstance(node, ast.Call)
                and isinstance(node.func, ast.Attribute)
                and node.func.attr == "load"
            ):
                if isinstance(node.func.value, ast.Name) and node.func.value.id == "torch":
                    kw = {k.arg: k.value for k in node.keywords}
                    safe = (
                        isinstance(kw.get("weights_only"), ast.Constant) and kw["weights_only"].value is True
                    )
                    calls.append((f"{path.relative_to(REPO)}:{node.lineno}", safe))
    assert calls, "found no torch.load at all"
    assert all(safe for _, safe in calls), [c for c, safe in calls if not safe]
    # Nothing unpickles by other routes either.
    for path in sorted([*(REPO / "kosnet").rglob("*.py"), *(REPO / "fusion").rglob("*.py")]):
        text = path.read_text()
        assert "pickle.load" not in text and "allow_pickle=True" not in text, path


@pytest.mark.parametrize("name", ["kosnet-small", "kosnet-kp7-small", "dope-small"])
def test_shipped_weights_are_safetensors_with_a_matching_sha256(name):
    from safetensors import safe_open

    from kosnet.decode.predictor import resolve_weights

    try:
        path = resolve_weights(name)
    except WeightsError as err:  # not yet trained into this checkout: the error says so plainly
        assert "not in this installation" in str(err)
        return
    meta = read_weights_meta(path)
    assert hashlib.sha256(path.read_bytes()).hexdigest() == meta["sha256"]
    with safe_open(str(path), framework="pt") as f:  # parses as safetensors: no pickle inside
        assert len(list(f.keys())) > 0
    model, _ = load_weights(path)
    assert model.arch == meta["arch"]
