"""Trained weights on disk: ``NAME.safetensors`` plus the JSON sidecar ``NAME.json`` (DESIGN 7).

The sidecar holds ``arch``, ``config``, ``objects``, ``input_size`` ([W, H]), ``bins``,
``train_command``, ``data_seeds``, ``metrics`` and ``sha256`` (of the safetensors file). Loading
checks the hash first, so a corrupted or truncated file is refused with :class:`WeightsError`
before any tensor is read. safetensors holds no code, unlike a pickle.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import IO, Any

import torch
from torch import nn

from kosnet.errors import WeightsError, field_error
from kosnet.model.config import CONFIGS, STRIDE

__all__ = ["save_weights", "load_weights", "read_weights_meta", "atomic_write", "sha256_file", "META_KEYS"]

META_KEYS = (
    "arch",
    "config",
    "objects",
    "input_size",
    "bins",
    "train_command",
    "data_seeds",
    "metrics",
    "sha256",
)


def atomic_write(path: str | Path, write: Callable[[IO[bytes]], None]) -> None:
    """Write ``path`` atomically: ``write(f)`` into a temporary file beside it, fsync, os.replace.

    A crash leaves either the old file or the new one, never a partial file under ``path`` (at worst a
    ``.<name>.*.tmp`` sibling, which ``kosnet train`` removes on its next start). A write error
    (a full disk) removes the temporary file, keeps the old ``path`` and raises ``OSError`` naming ``path``.
    """
    path = Path(path)
    _publish(_stage(path, write), path)


def _stage(path: Path, write: Callable[[IO[bytes]], None]) -> str:
    """``write(f)`` into a fsynced temporary sibling of ``path``; returns its name (removed on error)."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as err:  # name the file the caller asked for, not the temporary one
        raise OSError(err.errno, err.strerror, str(path)) from None
    try:
        os.fchmod(fd, 0o644)  # mkstemp makes 0600; published files get the usual mode
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
    except BaseException as err:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(err, OSError):  # ENOSPC, EIO, ...: name the target file
            raise OSError(err.errno, err.strerror, str(path)) from err
        raise
    return tmp


def _publish(tmp: str, path: Path) -> None:
    """``os.replace`` a staged file onto ``path`` and make the rename durable."""
    try:
        os.replace(tmp, path)
    except BaseException as err:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(err, OSError):
            raise OSError(err.errno, err.strerror, str(path)) from err
        raise
    try:  # make the rename itself durable
        dir_fd = os.open(path.parent, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(dir_fd)
    except OSError:
        pass
    finally:
        os.close(dir_fd)


def sha256_file(path: str | Path) -> str:
    """Hex sha256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _sidecar(path: Path) -> Path:
    return path.with_suffix(".json")


def _unwrap(model: nn.Module) -> nn.Module:
    return model.module if hasattr(model, "module") and isinstance(model.module, nn.Module) else model


def _bins(model: nn.Module) -> dict[str, int]:
    if model.arch == "dope":
        return {}
    elevation, azimuth, inplane = model.config.bins
    return {"elevation": elevation, "azimuth": azimuth, "inplane_x": inplane}


def save_weights(
    model: nn.Module,
    path: str | Path,
    *,
    input_size: Sequence[int],
    train_command: str | Sequence[str] | None = None,
    data_seeds: Any = None,
    metrics: dict | None = None,
    extra: dict | None = None,
) -> dict:
    """Write ``path`` (safetensors) and its sidecar ``path.with_suffix(".json")``, both atomically.

    Args:
        model: a network from :func:`kosnet.model.build` (a DDP wrapper is unwrapped).
        path: the ``.safetensors`` file.
        input_size: training resolution [W, H] in pixels.
        train_command: the command line that trained it.
        data_seeds: seeds / identities of the training data.
        metrics: final training (or evaluation) figures.
        extra: further JSON-able sidecar keys (they cannot replace the standard ones).

    Returns:
        The sidecar dict.
    """
    from safetensors.torch import save as st_save

    model = _unwrap(model)
    path = Path(path)
    name = model.config.name
    if CONFIGS.get(name) != model.config:
        raise field_error(WeightsError, "config", f"a registered configuration {sorted(CONFIGS)}", name)
    state = {k: v.detach().to("cpu").contiguous() for k, v in model.state_dict().items()}
    blob = st_save(state, metadata={"arch": model.arch, "config": name})
    if isinstance(train_command, (list, tuple)):
        train_command = " ".join(str(a) for a in train_command)
    meta = dict(extra or {})
    meta.update(
        arch=model.arch,
        config=name,
        objects=list(model.objects),
        input_size=[int(v) for v in input_size],
        bins=_bins(model),
        train_command=train_command,
        data_seeds=data_seeds,
        metrics=metrics or {},
        sha256=hashlib.sha256(blob).hexdigest(),
    )
    text = json.dumps(meta, indent=2, sort_keys=True) + "\n"
    # Both files are written (and fsynced) before either is replaced: a full disk leaves the old pair
    # intact, and only a crash between the two renames can pair new weights with the old sidecar,
    # which load_weights then refuses (sha256 mismatch).
    staged = _stage(path, lambda f: f.write(blob))
    try:
        staged_meta = _stage(_sidecar(path), lambda f: f.write(text.encode()))
    except BaseException:
        Path(staged).unlink(missing_ok=True)
        raise
    try:
        _publish(staged, path)
    except BaseException:
        Path(staged_meta).unlink(missing_ok=True)
        raise
    _publish(staged_meta, _sidecar(path))
    return meta


def read_weights_meta(path: str | Path) -> dict:
    """The sidecar of ``path`` (the ``.safetensors`` or ``.json`` path), validated.

    Raises:
        WeightsError: the sidecar is missing, not JSON or lacks keys.
    """
    path = Path(path)
    side = path if path.suffix == ".json" else _sidecar(path)
    if not side.is_file():
        raise field_error(WeightsError, "weights", f"a sidecar {side.name} beside the weights", str(side))
    try:
        meta = json.loads(side.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise WeightsError(f"weights: sidecar {side} is not valid JSON: {exc}", field="weights") from exc
    if not isinstance(meta, dict):
        raise field_error(WeightsError, "weights", "a JSON object in the sidecar", type(meta).__name__)
    missing = [k for k in META_KEYS if k not in meta]
    if missing:
        raise field_error(WeightsError, "weights", f"sidecar keys {list(META_KEYS)}", f"missing {missing}")
    _check_meta(meta, side)
    return meta


def _check_meta(meta: dict, side: Path) -> None:
    """The types of the sidecar keys that loading relies on (a hand-edited sidecar is untrusted input)."""

    def bad(key: str, expected: str) -> WeightsError:
        err = field_error(WeightsError, f"weights.{key}", expected, meta.get(key))
        return WeightsError(f"{side}: {err}", field=err.field)

    def positive_int(v: Any) -> bool:
        return isinstance(v, int) and not isinstance(v, bool) and v > 0

    for key in ("arch", "config"):
        if not isinstance(meta[key], str) or not meta[key]:
            raise bad(key, "a name (string)")
    objects = meta["objects"]
    if not isinstance(objects, list) or not objects or not all(isinstance(o, str) and o for o in objects):
        raise bad("objects", "a non-empty list of object names")
    size = meta["input_size"]
    # Images are letterboxed to W x H before the network, which takes multiples of its stride only.
    fits = isinstance(size, list) and len(size) == 2 and all(positive_int(v) for v in size)
    if not fits or any(v % STRIDE for v in size):
        raise bad("input_size", f"[W, H], two positive multiples of {STRIDE}")
    bins = meta["bins"]
    if not isinstance(bins, dict) or not all(positive_int(v) for v in bins.values()):
        raise bad("bins", "an object of positive bin counts")
    if bins and sorted(bins) != ["azimuth", "elevation", "inplane_x"]:
        raise bad("bins", "{elevation, azimuth, inplane_x} (or {} for dope)")
    digest = meta["sha256"]
    if not isinstance(digest, str) or len(digest) != 64 or any(c not in "0123456789abcdef" for c in digest):
        raise bad("sha256", "64 lower-case hex digits")


def load_weights(path: str | Path, *, device: str | torch.device = "cpu") -> tuple[nn.Module, dict]:
    """Rebuild and load a network saved by :func:`save_weights`.

    Args:
        path: the ``.safetensors`` file (or its ``.json`` sidecar).
        device: where the tensors go.

    Returns:
        ``(model, meta)``: the network in eval mode and the sidecar dict.

    Raises:
        WeightsError: missing files, a sha256 mismatch (corrupted or truncated file), an unreadable
            file, or tensors that do not fit the named architecture.
    """
    from safetensors import SafetensorError
    from safetensors.torch import load as st_load

    from kosnet.model.factory import build

    path = Path(path)
    meta = read_weights_meta(path)
    weights = path.with_suffix(".safetensors") if path.suffix == ".json" else path
    if not weights.is_file():
        raise field_error(WeightsError, "weights", "an existing .safetensors file", str(weights))
    blob = weights.read_bytes()
    digest = hashlib.sha256(blob).hexdigest()
    if digest != meta["sha256"]:
        raise WeightsError(
            f"weights: sha256 of {weights} is {digest}, the sidecar says {meta['sha256']}: "
            "the file is corrupted, truncated or not the one the sidecar describes",
            field="weights.sha256",
        )
    try:
        state = st_load(blob)
    except (SafetensorError, ValueError, OSError) as exc:
        raise WeightsError(f"weights: cannot read {weights}: {exc}", field="weights") from exc
    try:
        model = build(meta["arch"], meta["config"], tuple(meta["objects"]))
    except ValueError as exc:
        raise WeightsError(
            f"weights: sidecar of {weights} names no buildable network: {exc}", field="weights"
        ) from exc
    try:
        result = model.load_state_dict(state, strict=False)
    except RuntimeError as exc:  # shape mismatches
        raise WeightsError(
            f"weights: {weights} does not fit {meta['arch']}/{meta['config']}: {exc}", field="weights"
        ) from exc
    if result.missing_keys or result.unexpected_keys:
        raise WeightsError(
            f"weights: {weights} does not fit {meta['arch']}/{meta['config']}: "
            f"missing {result.missing_keys[:3]}, unexpected {result.unexpected_keys[:3]}",
            field="weights",
        )
    return model.to(device).eval(), meta
