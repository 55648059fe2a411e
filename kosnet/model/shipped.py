"""The weights that ship inside the package, and how a name or a path is resolved to a file (torch-free)."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from kosnet.errors import WeightsError

__all__ = ["SHIPPED_WEIGHTS", "resolve_weights"]

SHIPPED_WEIGHTS = ("kosnet-small", "kosnet-kp7-small", "dope-small")
"""Weights that ship inside the package (``kosnet/weights/NAME.safetensors`` + ``NAME.json``)."""


def resolve_weights(name_or_path: str | Path, field: str = "weights") -> Path:
    """A shipped weights name (``SHIPPED_WEIGHTS``), a run folder or a path -> the ``.safetensors``
    path (``field`` names the option in errors: ``weights``, ``--init``)."""
    key = str(name_or_path)
    if key in SHIPPED_WEIGHTS:
        path = Path(str(resources.files("kosnet") / "weights" / f"{key}.safetensors"))
        if not path.is_file():
            raise WeightsError(
                f"{field}: the shipped weights {key!r} are not in this installation ({path} is missing)",
                field=field,
            )
        return path
    path = Path(key)
    if path.is_dir():
        path = path / "model.safetensors"
    if not path.is_file():
        raise WeightsError(
            f"{field}: {key!r} is neither a shipped name ({', '.join(SHIPPED_WEIGHTS)}) "
            "nor a .safetensors file (or a run folder holding model.safetensors)",
            field=field,
        )
    return path
