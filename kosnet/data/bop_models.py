"""BOP object models: ``models/obj_XXXXXX.ply`` (mm), ``models_info.json``, ``objects.json``.

Units: models and ``models_info.json`` are in millimetres on disk and metres in memory; this module
and :mod:`kosnet.data.bop` are the only places that convert.

Frames: the models this toolkit writes are in the KOS object frame already (DESIGN section 3). A real
BOP dataset's models keep their own frames, except that the KOS representation needs a declared
continuous symmetry axis on z: :func:`align_symmetry_axis` finds the rigid transform
``model_from_obj`` that puts it there (p_model = model_from_obj @ p_obj), the mesh is moved into the new
frame, and the reader applies the same transform to every ground-truth pose
(``cam_from_obj = cam_from_model @ model_from_obj``). Where that cannot be done (several distinct
continuous axes, e.g. a sphere) the frame is kept and :attr:`FrameAlignment.status` says so.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from kosnet.data._io import dumps_json, read_json, write_bytes_atomic
from kosnet.errors import DataError, ObjectError, field_error
from kosnet.geometry.se3 import inverse
from kosnet.objects import ObjectModel, Symmetry

__all__ = [
    "FrameAlignment",
    "ModelSet",
    "align_symmetry_axis",
    "model_info",
    "models_info_path",
    "read_models",
    "write_models",
    "MODEL_DIR_CANDIDATES",
]

_log = logging.getLogger(__name__)

MODEL_DIR_CANDIDATES = ("models", "models_eval", "models_cad", "models_reconst", "models_fine")
"""Model folders tried in order when none is named (BOP datasets ship several: T-LESS ``models_cad``,
YCB-V ``models`` and ``models_eval``, ...); the first with a ``models_info.json`` wins."""

_MM = 1000.0


# ------------------------------------------------------------------------------------------ frames
@dataclass(frozen=True)
class FrameAlignment:
    """How a dataset model's frame relates to the KOS object frame.

    Attributes:
        model_from_obj: (4, 4) rigid transform, metres: p_model = model_from_obj @ p_obj.
        symmetry: the object's symmetry expressed in the KOS frame.
        status: ``"kos"`` (identity, nothing to do), ``"aligned"`` (a continuous axis was moved onto
            z) or ``"cannot: <reason>"`` (frame kept as it is).
    """

    model_from_obj: np.ndarray
    symmetry: Symmetry
    status: str

    @property
    def is_identity(self) -> bool:
        return bool(np.allclose(self.model_from_obj, np.eye(4), atol=1e-12))


def _rotation_z_onto(a: np.ndarray) -> np.ndarray:
    """The minimal rotation taking (0, 0, 1) onto the unit vector ``a``."""
    z = np.array([0.0, 0.0, 1.0])
    c = float(np.dot(z, a))
    if c < -1.0 + 1e-12:
        return np.diag([1.0, -1.0, -1.0])
    v = np.cross(z, a)
    K = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + K + K @ K / (1.0 + c)


def align_symmetry_axis(symmetry: Symmetry) -> FrameAlignment:
    """The frame change that puts a declared continuous symmetry axis on z (through the origin).

    The new origin is the point of the axis closest to the model's origin, the new z is the axis
    (its declared direction), and the rotation is the minimal one, so a model whose axis is already z
    through the origin is left unchanged. Discrete symmetries are conjugated into the new frame.

    Args:
        symmetry: the model's symmetry in its own frame (metres).

    Returns:
        A :class:`FrameAlignment`; ``status`` starts with ``"cannot"`` when the model declares several
        distinct continuous axes (no single axis can be z), in which case the frame is kept.
    """
    axes = []
    for ax in symmetry.continuous_axes:
        a = np.asarray(ax["axis"], dtype=np.float64)
        a = a / np.linalg.norm(a)
        o = np.asarray(ax["offset"], dtype=np.float64)
        origin = o - a * float(np.dot(a, o))  # the point of the axis closest to the model origin
        if not any(
            abs(abs(float(np.dot(a, b))) - 1.0) < 1e-6 and np.linalg.norm(origin - p) < 1e-6 for b, p in axes
        ):
            axes.append((a, origin))
    if not axes:
        return FrameAlignment(np.eye(4), symmetry, "kos")
    if len(axes) > 1:
        return FrameAlignment(
            np.eye(4),
            symmetry,
            f"cannot: {len(axes)} distinct continuous symmetry axes, no single one can be the KOS z axis",
        )
    a, origin = axes[0]
    M = np.eye(4)
    M[:3, :3] = _rotation_z_onto(a)
    M[:3, 3] = origin
    if np.allclose(M, np.eye(4), atol=1e-9):
        return FrameAlignment(np.eye(4), symmetry, "kos")
    M_inv = inverse(M)
    discrete = tuple(M_inv @ np.asarray(S, dtype=np.float64) @ M for S in symmetry.discrete)
    cont = ({"axis": np.array([0.0, 0.0, 1.0]), "offset": np.zeros(3)},)
    return FrameAlignment(M, Symmetry(cont, discrete), "aligned")


# ---------------------------------------------------------------------------------------- writing
def model_info(obj: ObjectModel) -> dict[str, Any]:
    """The ``models_info.json`` entry of an object (millimetres)."""
    lo, hi = obj.bbox
    info: dict[str, Any] = {
        "diameter": float(obj.diameter) * _MM,
        "min_x": float(lo[0]) * _MM,
        "min_y": float(lo[1]) * _MM,
        "min_z": float(lo[2]) * _MM,
        "size_x": float(hi[0] - lo[0]) * _MM,
        "size_y": float(hi[1] - lo[1]) * _MM,
        "size_z": float(hi[2] - lo[2]) * _MM,
    }
    info.update(obj.symmetry.to_bop())
    return info


def _ply_bytes(obj: ObjectModel) -> bytes:
    import trimesh

    mesh = trimesh.Trimesh(
        vertices=np.asarray(obj.mesh.vertices, dtype=np.float64) * _MM,
        faces=np.asarray(obj.mesh.faces),
        process=False,
    )
    return trimesh.exchange.ply.export_ply(mesh, encoding="binary", include_attributes=False)


def _write_if_changed(path: Path, data: bytes) -> None:
    try:
        if path.read_bytes() == data:
            return
    except OSError:
        pass
    write_bytes_atomic(path, data)


def write_models(root: str | Path, objects: Sequence[ObjectModel]) -> dict[int, str]:
    """Write ``root/models/`` for ``objects``: obj_ids are 1, 2, ... in the given order.

    Files: ``obj_000001.ply`` (binary PLY, mm, KOS object frame), ``models_info.json`` and
    ``objects.json`` (obj_id -> name). Each file is written atomically and only when its bytes change,
    so several processes (shards) may call this concurrently with the same objects.

    Returns:
        {obj_id: name}.
    """
    models = Path(root) / "models"
    models.mkdir(parents=True, exist_ok=True)
    names: dict[int, str] = {}
    infos: dict[str, Any] = {}
    for i, obj in enumerate(objects):
        obj_id = i + 1
        names[obj_id] = obj.name
        infos[str(obj_id)] = model_info(obj)
        _write_if_changed(models / f"obj_{obj_id:06d}.ply", _ply_bytes(obj))
    _write_if_changed(
        models / "objects.json", dumps_json({str(k): v for k, v in names.items()}).encode("ascii")
    )
    _write_if_changed(models / "models_info.json", dumps_json(infos).encode("ascii"))
    return names


# ---------------------------------------------------------------------------------------- reading
def models_info_path(dataset_root: Path, models_dir: str | None = None) -> Path:
    """The ``models_info.json`` of a dataset: in ``models_dir`` or the first of MODEL_DIR_CANDIDATES."""
    if models_dir is not None:
        path = Path(models_dir)
        path = path if path.is_absolute() else dataset_root / path
        info = path / "models_info.json"
        if not info.is_file():
            raise DataError(
                f"{info}: expected models_info.json in the models folder, found none", field=str(info)
            )
        return info
    for name in MODEL_DIR_CANDIDATES:
        info = dataset_root / name / "models_info.json"
        if info.is_file():
            return info
    raise DataError(
        f"{dataset_root}: expected a models folder with models_info.json "
        f"({', '.join(MODEL_DIR_CANDIDATES)}), found none",
        field=str(dataset_root),
    )


def _parse_obj_id(key: Any, where: str) -> int:
    try:
        obj_id = int(key)
    except (TypeError, ValueError):
        raise field_error(DataError, where, "an integer obj_id key", key) from None
    if obj_id < 0:
        raise field_error(DataError, where, "a non-negative obj_id", key)
    return obj_id


class ModelSet(Mapping[int, ObjectModel]):
    """obj_id -> :class:`ObjectModel` (KOS frame, metres), loaded from the PLY files on first access.

    Attributes:
        folder: the models folder.
        info: obj_id -> the raw ``models_info.json`` entry (millimetres).
        names: obj_id -> name (``objects.json``, else ``obj_XXXXXX``).
        alignments: obj_id -> :class:`FrameAlignment` (model frame -> KOS frame).
    """

    def __init__(
        self,
        folder: Path,
        info: dict[int, dict[str, Any]],
        names: dict[int, str],
        alignments: dict[int, FrameAlignment],
    ) -> None:
        self.folder = folder
        self.info = info
        self.names = names
        self.alignments = alignments
        self._cache: dict[int, ObjectModel] = {}

    def __getitem__(self, obj_id: int) -> ObjectModel:
        if obj_id not in self.info:
            raise KeyError(obj_id)
        if obj_id not in self._cache:
            self._cache[obj_id] = self._load(obj_id)
        return self._cache[obj_id]

    def __iter__(self) -> Iterator[int]:
        return iter(self.info)

    def __len__(self) -> int:
        return len(self.info)

    def __getstate__(self) -> dict[str, Any]:
        # DataLoader workers receive the set without loaded meshes and load what they use.
        state = dict(self.__dict__)
        state["_cache"] = {}
        return state

    def path(self, obj_id: int) -> Path:
        """The model file of ``obj_id`` (``obj_XXXXXX.ply``)."""
        return self.folder / f"obj_{obj_id:06d}.ply"

    def obj_id(self, name_or_id: str | int) -> int:
        """The obj_id of a name (``"mug"``, ``"obj_000005"``) or an id (int or digits)."""
        if isinstance(name_or_id, (int, np.integer)) and not isinstance(name_or_id, bool):
            if int(name_or_id) in self.info:
                return int(name_or_id)
        else:
            key = str(name_or_id)
            for obj_id, name in self.names.items():
                if name == key:
                    return obj_id
            m = re.fullmatch(r"(?:obj_)?0*(\d+)", key)
            if m and int(m.group(1)) in self.info:
                return int(m.group(1))
        raise DataError(
            f"objects: expected one of {sorted(self.names.values())} (or their obj_ids {sorted(self.info)}), "
            f"found {name_or_id!r}",
            field="objects",
        )

    def _load(self, obj_id: int) -> ObjectModel:
        import trimesh

        path = self.path(obj_id)
        if not path.is_file():
            raise DataError(f"{path}: expected the model of obj_id {obj_id}, found no file", field=str(path))
        try:
            # process=False: trimesh's processing would silently drop NaN / infinite vertices.
            mesh = trimesh.load(path, force="mesh", process=False)
        except Exception as err:  # noqa: BLE001 - trimesh raises many types for bad files
            raise DataError(
                f"{path}: cannot read the PLY model ({type(err).__name__}: {err})", field=str(path)
            ) from None
        if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
            raise DataError(f"{path}: expected a triangle mesh, found none", field=str(path))
        if not np.all(np.isfinite(mesh.vertices)):
            raise DataError(f"{path}: expected finite vertex coordinates, found NaN or inf", field=str(path))
        faces = np.asarray(mesh.faces)
        if faces.min() < 0 or faces.max() >= len(mesh.vertices):
            raise DataError(
                f"{path}: expected face indices in [0, {len(mesh.vertices)}), found {int(faces.min())}.."
                f"{int(faces.max())}",
                field=str(path),
            )
        mesh.process()
        if len(mesh.faces) == 0 or float(mesh.area) <= 0.0:
            raise DataError(
                f"{path}: expected a triangle mesh with area, found a degenerate one", field=str(path)
            )
        mesh = mesh.copy()
        mesh.apply_scale(1.0 / _MM)
        align = self.alignments[obj_id]
        if not align.is_identity:
            mesh.apply_transform(inverse(align.model_from_obj))
        return ObjectModel(self.names[obj_id], mesh, align.symmetry)


def read_models(dataset_root: str | Path, models_dir: str | None = None) -> ModelSet:
    """Read a dataset's models folder (``models_info.json`` and, when present, ``objects.json``).

    Raises:
        DataError: missing or malformed files, naming the file and the key.
    """
    root = Path(dataset_root)
    info_path = models_info_path(root, models_dir)
    folder = info_path.parent
    raw = read_json(info_path)
    if not isinstance(raw, dict) or not raw:
        raise field_error(DataError, str(info_path), "an object {obj_id: {diameter, ...}}", raw)
    info: dict[int, dict[str, Any]] = {}
    alignments: dict[int, FrameAlignment] = {}
    for key in sorted(raw, key=lambda k: _parse_obj_id(k, f"{info_path}: key")):
        obj_id = _parse_obj_id(key, f"{info_path}: key")
        entry = raw[key]
        where = f"{info_path}: {key}"
        if not isinstance(entry, dict):
            raise field_error(DataError, where, "an object with diameter, min_x, ..., size_z", entry)
        for name in ("diameter",):
            value = entry.get(name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
                raise field_error(DataError, f"{where}.{name}", "a positive number (mm)", value)
        try:
            symmetry = Symmetry.from_bop(entry, field_name=where)
        except ObjectError as err:
            raise DataError(str(err), field=err.field) from None
        info[obj_id] = entry
        alignments[obj_id] = align_symmetry_axis(symmetry)
        if alignments[obj_id].status.startswith("cannot"):
            _log.warning(
                "obj_id %d (%s): %s; its model frame is kept", obj_id, folder, alignments[obj_id].status
            )
    names = {obj_id: f"obj_{obj_id:06d}" for obj_id in info}
    objects_json = folder / "objects.json"
    if objects_json.is_file():
        doc = read_json(objects_json)
        if not isinstance(doc, dict):
            raise field_error(DataError, str(objects_json), "an object {obj_id: name}", doc)
        for key, name in doc.items():
            obj_id = _parse_obj_id(key, f"{objects_json}: key")
            if not isinstance(name, str) or not name:
                raise field_error(DataError, f"{objects_json}: {key}", "a non-empty name", name)
            if obj_id in names:
                names[obj_id] = name
    return ModelSet(folder, info, names, alignments)
