"""Choosing the autocast precision: ``auto`` takes bf16 only where the device runs it natively."""

from __future__ import annotations

import logging

import pytest
import torch

from kosnet.model import precision as precision_mod
from kosnet.model.config import PRECISIONS
from kosnet.model.precision import native_bf16, resolve_precision


def test_native_bf16_is_onednns_answer_on_the_cpu():
    expected = torch.backends.mkldnn.is_available() and torch.ops.mkldnn._is_mkldnn_bf16_supported()
    assert native_bf16("cpu") is bool(expected)
    assert native_bf16(torch.device("cpu")) is bool(expected)


def test_native_bf16_without_a_gpu_is_false_for_cuda():
    if torch.cuda.is_available():
        pytest.skip("a GPU is present")
    assert native_bf16("cuda") is False


def test_auto_follows_the_hardware(monkeypatch):
    monkeypatch.setattr(precision_mod, "native_bf16", lambda device: True)
    assert resolve_precision("auto", "cpu") == "bf16"
    monkeypatch.setattr(precision_mod, "native_bf16", lambda device: False)
    assert resolve_precision("auto", "cpu") == "fp32"
    # And on this machine, with no stand-in: the same rule.
    monkeypatch.undo()
    assert resolve_precision("auto", "cpu") == ("bf16" if native_bf16("cpu") else "fp32")


def test_auto_keeps_a_resumed_runs_precision(monkeypatch):
    monkeypatch.setattr(precision_mod, "native_bf16", lambda device: True)
    assert resolve_precision("auto", "cpu", checkpoint="fp32") == "fp32"
    monkeypatch.setattr(precision_mod, "native_bf16", lambda device: False)
    assert resolve_precision("auto", "cpu", checkpoint="bf16") == "bf16"
    assert resolve_precision("auto", "cpu", checkpoint=None) == "fp32"


def test_explicit_choices_are_kept_and_emulated_bf16_warns(monkeypatch, caplog):
    monkeypatch.setattr(precision_mod, "native_bf16", lambda device: False)
    with caplog.at_level(logging.WARNING, logger="kosnet.model.precision"):
        assert resolve_precision("fp32", "cpu") == "fp32"
        assert not caplog.records
        assert resolve_precision("bf16", "cpu") == "bf16"
    assert len(caplog.records) == 1 and "emulated" in caplog.text and "--precision fp32" in caplog.text
    caplog.clear()
    monkeypatch.setattr(precision_mod, "native_bf16", lambda device: True)
    with caplog.at_level(logging.WARNING, logger="kosnet.model.precision"):
        assert resolve_precision("bf16", "cpu") == "bf16"
    assert not caplog.records


@pytest.mark.parametrize("bad", ["fp16", "", "BF16", None])
def test_unknown_precision_names_the_field(bad):
    with pytest.raises(ValueError, match="precision"):
        resolve_precision(bad, "cpu")
    assert bad not in PRECISIONS
