"""Checkpoints: weights_only loading, RNG round trip, corrupted / truncated / unsafe files."""

from __future__ import annotations

import os
import random

import numpy as np
import pytest
import torch

from kosnet.errors import WeightsError
from kosnet.train import TrainConfig, train
from kosnet.train.checkpoint import get_rng_state, load_checkpoint, save_checkpoint, set_rng_state

from .synthetic import SyntheticKosDataset


@pytest.fixture(scope="module")
def checkpoint_file(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    train(
        TrainConfig(arch="dope", steps=2, batch_size=2, precision="fp32"),
        SyntheticKosDataset(4, (32, 32), "dope"),
        out,
        progress=False,
    )
    return out / "checkpoint.pt"


def _copy(src, dst, transform=lambda b: b):
    dst.write_bytes(transform(src.read_bytes()))
    return dst


def test_checkpoint_holds_the_full_state(checkpoint_file):
    state = load_checkpoint(checkpoint_file)
    assert state["step"] == 2 and state["epoch"] == 1 and state["position"] == 0
    assert state["config"]["arch"] == "dope" and state["world_size"] == 1
    assert set(state["rng"]) >= {"python", "numpy", "torch"}
    assert state["optimizer"]["state"] and state["scheduler"]["last_epoch"] == 2
    # It is a plain weights_only file.
    torch.load(checkpoint_file, weights_only=True)


def test_rng_state_round_trip(tmp_path):
    random.seed(1)
    np.random.seed(2)
    torch.manual_seed(3)
    np.random.normal()  # leaves a cached Gaussian in numpy's state
    save_checkpoint(
        tmp_path / "c.pt",
        {
            "step": 0,
            "epoch": 0,
            "position": 0,
            "config": {},
            "model": {},
            "optimizer": {},
            "scheduler": {},
            "rng": get_rng_state(),
        },
    )
    expected = (random.random(), np.random.normal(), torch.rand(2))
    random.seed(9)
    np.random.seed(9)
    torch.manual_seed(9)
    set_rng_state(load_checkpoint(tmp_path / "c.pt")["rng"])
    got = (random.random(), np.random.normal(), torch.rand(2))
    assert got[0] == expected[0] and got[1] == expected[1] and torch.equal(got[2], expected[2])


def test_truncated_checkpoint_is_a_clear_error(checkpoint_file, tmp_path):
    bad = _copy(checkpoint_file, tmp_path / "checkpoint.pt", lambda b: b[: len(b) // 2])
    with pytest.raises(WeightsError, match="truncated") as err:
        load_checkpoint(bad)
    assert err.value.field == "checkpoint" and "start afresh" in str(err.value)


def test_flipped_bytes_in_tensor_data_are_detected(checkpoint_file, tmp_path):
    def flip(blob: bytes) -> bytes:
        data = bytearray(blob)
        data[len(data) // 2] ^= 0xFF  # lands in tensor data, which torch itself does not check
        return bytes(data)

    bad = _copy(checkpoint_file, tmp_path / "checkpoint.pt", flip)
    with pytest.raises(WeightsError, match="digest mismatch"):
        load_checkpoint(bad)


def test_garbage_checkpoint_stops_a_resume(tmp_path):
    (tmp_path / "checkpoint.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(WeightsError, match="checkpoint"):
        train(TrainConfig(steps=1, batch_size=2), SyntheticKosDataset(2, (16, 16)), tmp_path, progress=False)


class _RunsCode:
    """A pickle payload that would create a directory if it were ever unpickled with code."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.mkdir, (self.marker,))


def test_pickle_that_runs_code_is_refused(tmp_path):
    marker = tmp_path / "pwned"
    path = tmp_path / "checkpoint.pt"
    torch.save({"step": _RunsCode(str(marker))}, path)
    with pytest.raises(WeightsError, match="unsafe"):
        load_checkpoint(path)
    assert not marker.exists()


def test_checkpoint_without_required_keys(tmp_path):
    path = tmp_path / "checkpoint.pt"
    torch.save({"step": 1}, path)
    with pytest.raises(WeightsError, match="missing"):
        load_checkpoint(path)
