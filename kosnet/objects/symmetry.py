"""Object symmetries, declared the BOP way (models_info.json): continuous axes and discrete transforms."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from kosnet.errors import ObjectError, field_error

__all__ = ["Symmetry", "NO_SYMMETRY", "CONTINUOUS_Z", "box_symmetry"]


@dataclass(frozen=True)
class Symmetry:
    """BOP-style symmetry metadata (metres, object frame).

    Attributes:
        continuous_axes: tuple of ``{"axis": (3,), "offset": (3,)}``: rotation about ``axis`` through
            ``offset`` by any angle leaves the object unchanged.
        discrete: tuple of (4, 4) transforms (excluding identity) that leave the object unchanged.
    """

    continuous_axes: tuple[dict[str, np.ndarray], ...] = field(default=())
    discrete: tuple[np.ndarray, ...] = field(default=())

    @property
    def is_continuous_z(self) -> bool:
        """True when the object declares a continuous symmetry about its z axis (through O)."""
        for ax in self.continuous_axes:
            a = np.asarray(ax["axis"], dtype=np.float64)
            a = a / np.linalg.norm(a)
            if abs(abs(a[2]) - 1.0) < 1e-6 and np.linalg.norm(np.asarray(ax["offset"])[:2]) < 1e-6:
                return True
        return False

    @property
    def is_symmetric(self) -> bool:
        """True when any symmetry is declared."""
        return bool(self.continuous_axes or self.discrete)

    def transforms(self, continuous_steps: int = 36) -> list[np.ndarray]:
        """All symmetry transforms, identity first, as bop_toolkit's ``get_symmetry_transformations``
        builds them: the discrete ones D (with the identity) and, for each continuous axis, every
        rotation C about it (sampled every 360/steps degrees) composed with each of them, C @ D. A
        box-like object with a continuous z axis and a 180-degree flip thus gets 2 x steps transforms.
        """
        discrete = [np.eye(4), *(np.asarray(T, dtype=np.float64) for T in self.discrete)]
        out = list(discrete)
        for ax in self.continuous_axes:
            a = np.asarray(ax["axis"], dtype=np.float64)
            a = a / np.linalg.norm(a)
            o = np.asarray(ax["offset"], dtype=np.float64)
            K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
            for k in range(1, continuous_steps):
                th = 2.0 * math.pi * k / continuous_steps
                R = np.eye(3) + math.sin(th) * K + (1 - math.cos(th)) * (K @ K)
                C = np.eye(4)
                C[:3, :3] = R
                C[:3, 3] = o - R @ o
                out.extend(C @ D for D in discrete)
        return out

    def to_bop(self) -> dict[str, Any]:
        """BOP models_info entries, in millimetres."""
        doc: dict[str, Any] = {}
        if self.continuous_axes:
            doc["symmetries_continuous"] = [
                {"axis": [float(x) for x in ax["axis"]], "offset": [float(x) * 1000.0 for x in ax["offset"]]}
                for ax in self.continuous_axes
            ]
        if self.discrete:
            mats = []
            for T in self.discrete:
                M = np.asarray(T, dtype=np.float64).copy()
                M[:3, 3] *= 1000.0
                mats.append([float(x) for x in M.reshape(-1)])
            doc["symmetries_discrete"] = mats
        return doc

    @classmethod
    def from_bop(cls, info: dict[str, Any], field_name: str = "models_info") -> Symmetry:
        """Parse BOP models_info symmetry entries (millimetres) into metres."""
        axes = []
        for i, ax in enumerate(info.get("symmetries_continuous", []) or []):
            try:
                a = np.asarray(ax["axis"], dtype=np.float64).reshape(3)
                o = np.asarray(ax.get("offset", [0, 0, 0]), dtype=np.float64).reshape(3) / 1000.0
            except (KeyError, TypeError, ValueError):
                raise field_error(
                    ObjectError, f"{field_name}.symmetries_continuous[{i}]", "{axis: [3], offset: [3]}", ax
                ) from None
            if not np.all(np.isfinite(a)) or np.linalg.norm(a) < 1e-9 or not np.all(np.isfinite(o)):
                raise field_error(
                    ObjectError, f"{field_name}.symmetries_continuous[{i}].axis", "a finite non-zero axis", ax
                )
            axes.append({"axis": a / np.linalg.norm(a), "offset": o})
        discrete = []
        for i, m in enumerate(info.get("symmetries_discrete", []) or []):
            try:
                M = np.asarray(m, dtype=np.float64).reshape(4, 4).copy()
            except (TypeError, ValueError):
                raise field_error(
                    ObjectError, f"{field_name}.symmetries_discrete[{i}]", "16 numbers (a 4x4 matrix)", m
                ) from None
            if not np.all(np.isfinite(M)):
                raise field_error(ObjectError, f"{field_name}.symmetries_discrete[{i}]", "finite numbers", m)
            M[:3, 3] /= 1000.0
            discrete.append(M)
        return cls(tuple(axes), tuple(discrete))


NO_SYMMETRY = Symmetry()
CONTINUOUS_Z = Symmetry(continuous_axes=({"axis": np.array([0.0, 0.0, 1.0]), "offset": np.zeros(3)},))


def box_symmetry() -> Symmetry:
    """The discrete 180-degree rotations about x, y and z of an untextured cuboid centred at O."""
    mats = []
    for diag in ((1, -1, -1), (-1, 1, -1), (-1, -1, 1)):
        T = np.eye(4)
        T[:3, :3] = np.diag(diag).astype(np.float64)
        mats.append(T)
    return Symmetry(discrete=tuple(mats))
