"""Resumable training state: ``OUT/checkpoint.pt``.

The file is a ``torch.save`` dict that loads with ``weights_only=True``: tensors, numbers, strings,
lists and dicts only (RNG states are converted to those). It carries a sha256 over all its
contents, because torch does not notice bytes flipped inside tensor data. Writes are atomic
(temporary file, fsync, ``os.replace``).
"""

from __future__ import annotations

import hashlib
import random
from pathlib import Path
from typing import Any

import numpy as np
import torch

from kosnet.errors import WeightsError, field_error
from kosnet.model.weights import atomic_write

__all__ = ["CHECKPOINT_FORMAT", "save_checkpoint", "load_checkpoint", "get_rng_state", "set_rng_state"]

CHECKPOINT_FORMAT = "kosnet-checkpoint/1"
_REQUIRED = (
    "format",
    "digest",
    "step",
    "epoch",
    "position",
    "config",
    "model",
    "optimizer",
    "scheduler",
    "rng",
)


def get_rng_state() -> dict[str, Any]:
    """Python, numpy, torch CPU (and CUDA, when initialised) RNG states as weights_only-safe values."""
    version, mt, gauss = random.getstate()
    name, keys, pos, has_gauss, cached = np.random.get_state()
    state: dict[str, Any] = {
        "python": {"version": version, "state": list(mt), "gauss": gauss},
        "numpy": {
            "name": name,
            "keys": torch.from_numpy(keys.astype(np.int64)),
            "pos": int(pos),
            "has_gauss": int(has_gauss),
            "cached": float(cached),
        },
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = list(torch.cuda.get_rng_state_all())
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    """Inverse of :func:`get_rng_state`."""
    py = state["python"]
    random.setstate((py["version"], tuple(py["state"]), py["gauss"]))
    n = state["numpy"]
    np.random.set_state(
        (n["name"], n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["cached"])
    )
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def _digest(obj: Any, h: Any) -> None:
    """Feed a canonical encoding of ``obj`` (nested dicts / lists / tensors / scalars) into ``h``."""
    if isinstance(obj, torch.Tensor):
        t = obj.detach().cpu().contiguous()
        h.update(f"T{t.dtype}{tuple(t.shape)}".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
    elif isinstance(obj, dict):
        h.update(b"{")
        for key in sorted(obj, key=repr):
            h.update(repr(key).encode())
            _digest(obj[key], h)
        h.update(b"}")
    elif isinstance(obj, (list, tuple)):
        h.update(b"[")
        for item in obj:
            _digest(item, h)
        h.update(b"]")
    else:
        h.update(repr(obj).encode())


def _content_digest(state: dict[str, Any]) -> str:
    h = hashlib.sha256()
    _digest({k: v for k, v in state.items() if k != "digest"}, h)
    return h.hexdigest()


def save_checkpoint(path: str | Path, state: dict[str, Any]) -> None:
    """Atomically write ``state`` (see :func:`load_checkpoint` for the keys) with its digest."""
    state = dict(state, format=CHECKPOINT_FORMAT)
    state["digest"] = _content_digest(state)
    atomic_write(path, lambda f: _torch_save(state, f))


class _WriteErrors:
    """A file wrapper that remembers the OSError of a failed write: torch.save turns it into an
    opaque RuntimeError ("unexpected pos ..."), and a full disk must read as one."""

    def __init__(self, f: Any) -> None:
        self.f = f
        self.errors: list[OSError] = []

    def write(self, data: Any) -> int:
        try:
            return self.f.write(data)
        except OSError as err:
            self.errors.append(err)
            raise

    def flush(self) -> None:
        self.f.flush()


def _torch_save(state: dict[str, Any], f: Any) -> None:
    w = _WriteErrors(f)
    try:
        torch.save(state, w)
    except RuntimeError:
        if w.errors:
            raise w.errors[0] from None
        raise


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Read a checkpoint with ``weights_only=True`` and verify it.

    Keys: ``step``, ``epoch``, ``position`` (batches of that epoch done), ``config`` (TrainConfig
    JSON), ``world_size``, ``model``, ``optimizer``, ``scheduler``, ``rng``, ``metrics``.

    Raises:
        WeightsError: the file is unreadable, truncated, corrupted (digest mismatch), holds code
            (a pickle that would run something is refused by ``weights_only``) or lacks keys.
    """
    path = Path(path)
    hint = "delete it to start afresh, or restore a good copy"
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # zip, pickle and EOF errors of several types
        raise WeightsError(
            f"checkpoint: cannot load {path} safely (corrupted, truncated or unsafe): {exc}; {hint}",
            field="checkpoint",
        ) from exc
    if not isinstance(state, dict):
        raise field_error(WeightsError, "checkpoint", "a dict", type(state).__name__)
    missing = [k for k in _REQUIRED if k not in state]
    if missing:
        raise field_error(WeightsError, "checkpoint", f"keys {list(_REQUIRED)}", f"missing {missing}")
    if state["format"] != CHECKPOINT_FORMAT:
        raise field_error(WeightsError, "checkpoint.format", CHECKPOINT_FORMAT, state["format"])
    if _content_digest(state) != state["digest"]:
        raise WeightsError(
            f"checkpoint: {path} is corrupted (content digest mismatch); {hint}", field="checkpoint"
        )
    return state
