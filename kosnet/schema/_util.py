"""Small helpers shared by the schema dataclasses (not public API)."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np


def frozen(array: np.ndarray) -> np.ndarray:
    """Mark an array read-only, so that a frozen dataclass holding it is immutable in fact."""
    array.setflags(write=False)
    return array


def fields_equal(a: Any, b: Any) -> bool:
    """Field-wise equality of two dataclass instances of the same type; arrays compare exactly."""
    if type(a) is not type(b):
        return False
    for f in dataclasses.fields(a):
        va, vb = getattr(a, f.name), getattr(b, f.name)
        if isinstance(va, np.ndarray) or isinstance(vb, np.ndarray):
            if not (
                isinstance(va, np.ndarray)
                and isinstance(vb, np.ndarray)
                and va.shape == vb.shape
                and np.array_equal(va, vb)
            ):
                return False
        elif va != vb:
            return False
    return True


def matrix_json(array: np.ndarray | None) -> Any:
    """Nested lists of Python floats (exact: ``float`` repr round-trips float64)."""
    return None if array is None else array.tolist()
