"""``ObjectModel``: a mesh in the KOS object frame, with its bounding sphere, keypoints and symmetry."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
import trimesh

from kosnet.errors import ObjectError, field_error
from kosnet.objects.procedural import BUILTIN_SPECS
from kosnet.objects.symmetry import CONTINUOUS_Z, NO_SYMMETRY, Symmetry, box_symmetry

__all__ = ["ObjectModel", "load_object", "BUILTIN_OBJECTS", "KEYPOINT_NAMES"]

BUILTIN_OBJECTS = tuple(BUILTIN_SPECS)
KEYPOINT_NAMES = ("center", "north", "+x", "-x", "+y", "-y", "-z")
"""Row names of ``ObjectModel.keypoints(7)``; the first two rows are ``keypoints(2)``."""

MAX_RADIUS_M = 5.0
MIN_RADIUS_M = 0.002


@dataclass(frozen=True, eq=False)
class ObjectModel:
    """A rigid object in its KOS frame (metres): origin O on the symmetric body, z its symmetry axis.

    Attributes:
        name: object name (``"mug"``, or a mesh file's stem).
        mesh: the triangle mesh in the object frame, metres.
        symmetry: BOP-style symmetry metadata.
        color: default albedo (r, g, b) in [0, 1] for rendering.
    """

    name: str
    mesh: trimesh.Trimesh
    symmetry: Symmetry = field(default=NO_SYMMETRY)
    color: tuple[float, float, float] = (0.7, 0.7, 0.7)

    @cached_property
    def bounding_radius(self) -> float:
        """Radius R_s of the bounding sphere around O (metres): the farthest vertex from O."""
        return float(np.max(np.linalg.norm(self.mesh.vertices, axis=1)))

    @cached_property
    def bbox(self) -> np.ndarray:
        """(2, 3) axis-aligned bounding box [min, max] in the object frame, metres."""
        return np.asarray(self.mesh.bounds, dtype=np.float64)

    @property
    def extents(self) -> np.ndarray:
        """(3,) box extents, metres."""
        return self.bbox[1] - self.bbox[0]

    @cached_property
    def diameter(self) -> float:
        """Largest distance between two vertices (metres), as in BOP models_info."""
        hull = self.mesh.convex_hull.vertices
        d = np.linalg.norm(hull[:, None, :] - hull[None, :, :], axis=-1)
        return float(d.max())

    @cached_property
    def mirror_symmetric_x(self) -> bool:
        """Whether the mesh is its own mirror image in the object's x = 0 plane (x -> -x).

        The built-ins all are (the mug's handle points along +y, in that plane). Then the image of the
        object flipped left to right is an image of the same object, and the second looks can use it
        (``ZoomConfig.mirror``). Measured on surface samples: the farthest mirrored sample from the mesh's
        samples must be within 1.5 times the farthest unmirrored one (the sampling's own spacing). Only
        the shape is tested: an object whose texture is not mirror-symmetric (a printed logo) is not.
        """
        from scipy.spatial import cKDTree

        dense, _ = trimesh.sample.sample_surface(self.mesh, 20000, seed=0)
        probe, _ = trimesh.sample.sample_surface(self.mesh, 2000, seed=1)
        tree = cKDTree(np.asarray(dense))
        spacing = float(tree.query(probe)[0].max())
        mirrored = float(tree.query(np.asarray(probe) * [-1.0, 1.0, 1.0])[0].max())
        return mirrored <= 1.5 * spacing + 1e-9 * self.diameter

    @property
    def north_point(self) -> np.ndarray:
        """N = (0, 0, h): where the +z axis leaves the 3D bounding box."""
        return np.array([0.0, 0.0, self.bbox[1, 2]])

    def keypoints(self, count: int = 2) -> np.ndarray:
        """Keypoints in the object frame, metres.

        Args:
            count: 2 (centre, north) or 7 (plus where the +x, -x, +y, -y and -z axes leave the box).

        Returns:
            (count, 3): row 0 the centre O, row 1 the north point; names in :data:`KEYPOINT_NAMES`.
        """
        if count not in (2, 7):
            raise field_error(ObjectError, "count", "2 or 7", count)
        lo, hi = self.bbox
        pts = np.array(
            [
                [0.0, 0.0, 0.0],
                [0.0, 0.0, hi[2]],
                [hi[0], 0.0, 0.0],
                [lo[0], 0.0, 0.0],
                [0.0, hi[1], 0.0],
                [0.0, lo[1], 0.0],
                [0.0, 0.0, lo[2]],
            ]
        )
        return pts[:count].copy()

    def cuboid_corners(self) -> np.ndarray:
        """(8, 3) corners of the bounding box.

        Corner i has x = max if i & 4, y = max if i & 2, z = max if i & 1."""
        lo, hi = self.bbox
        return np.array(
            [
                [hi[0] if i & 4 else lo[0], hi[1] if i & 2 else lo[1], hi[2] if i & 1 else lo[2]]
                for i in range(8)
            ]
        )

    def points(self, count: int = 1000, seed: int = 0) -> np.ndarray:
        """(count, 3) surface samples (deterministic for a seed), for ADD/ADI."""
        pts, _ = trimesh.sample.sample_surface(self.mesh, count, seed=seed)
        return np.asarray(pts, dtype=np.float64)

    def scaled_to(self, factor: float) -> ObjectModel:
        """A copy scaled by ``factor`` about O (symmetry offsets scale too)."""
        mesh = self.mesh.copy()
        mesh.apply_scale(factor)
        axes = tuple(
            {"axis": a["axis"], "offset": np.asarray(a["offset"]) * factor}
            for a in self.symmetry.continuous_axes
        )
        disc = []
        for T in self.symmetry.discrete:
            M = np.array(T, dtype=np.float64)
            M[:3, 3] *= factor
            disc.append(M)
        return ObjectModel(self.name, mesh, Symmetry(axes, tuple(disc)), self.color)


def _parse_symmetry(symmetry: Symmetry | str | None, default: Symmetry) -> Symmetry:
    if symmetry is None:
        return default
    if isinstance(symmetry, Symmetry):
        return symmetry
    table = {"none": NO_SYMMETRY, "continuous_z": CONTINUOUS_Z, "box": box_symmetry()}
    if symmetry not in table:
        raise field_error(ObjectError, "symmetry", "a Symmetry or one of none, continuous_z, box", symmetry)
    return table[symmetry]


def _validate_mesh(mesh: trimesh.Trimesh, source: str) -> None:
    if len(mesh.vertices) == 0 or len(mesh.faces) == 0:
        raise ObjectError(f"{source}: the mesh is empty (no vertices or faces)", field="mesh")
    if not np.all(np.isfinite(mesh.vertices)):
        raise ObjectError(f"{source}: the mesh has NaN or infinite vertex coordinates", field="mesh.vertices")
    if float(mesh.area) <= 0.0 or float(np.min(mesh.extents)) <= 0.0 and float(np.max(mesh.extents)) <= 0.0:
        raise ObjectError(f"{source}: the mesh is degenerate (zero area)", field="mesh")
    radius = float(np.max(np.linalg.norm(mesh.vertices, axis=1)))
    if radius > MAX_RADIUS_M:
        raise ObjectError(
            f"{source}: bounding radius {radius:.4g} m is larger than {MAX_RADIUS_M} m; a model in "
            "millimetres needs scale=0.001 (--scale 0.001)",
            field="mesh",
        )
    if radius < MIN_RADIUS_M:
        raise ObjectError(
            f"{source}: bounding radius {radius:.4g} m is below {MIN_RADIUS_M} m; is the scale right?",
            field="mesh",
        )


def _validate_raw(mesh: trimesh.Trimesh, source: str, scale: float) -> None:
    """Checks on the mesh as stored, before trimesh's processing can hide or choke on them."""
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces)
    if len(vertices) == 0 or len(faces) == 0:
        raise ObjectError(f"{source}: the mesh is empty (no vertices or faces)", field="mesh")
    if not np.all(np.isfinite(vertices)):
        bad = int(np.argwhere(~np.all(np.isfinite(vertices), axis=1))[0, 0])
        raise ObjectError(
            f"{source}: the mesh has NaN or infinite vertex coordinates "
            f"(vertex {bad}: {vertices[bad].tolist()})",
            field="mesh.vertices",
        )
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise ObjectError(
            f"{source}: face indices must lie in [0, {len(vertices)}), "
            f"found {int(faces.min())}..{int(faces.max())}",
            field="mesh.faces",
        )
    with np.errstate(over="ignore", invalid="ignore"):
        radius = float(np.max(np.linalg.norm(vertices, axis=1))) * scale
    if not radius <= MAX_RADIUS_M:
        raise ObjectError(
            f"{source}: bounding radius {radius:.4g} m is larger than {MAX_RADIUS_M} m; a model in "
            "millimetres needs scale=0.001 (--scale 0.001)",
            field="mesh",
        )


_STL_HEADER_BYTES = 84  # 80-byte header + uint32 triangle count
_STL_TRIANGLE_BYTES = 50  # normal + 3 vertices (12 float32) + uint16 attribute


def _check_stl(path: Path, key: str) -> None:
    """Reject a binary STL whose length does not match its triangle count (84 + 50 n bytes).

    trimesh retries such a file as ASCII STL and fails with an unrelated reason, so say here that the
    file is truncated (or has trailing bytes). A text STL (starting with ``solid``) is left to trimesh.
    """
    try:
        size = path.stat().st_size
        with path.open("rb") as f:
            head = f.read(_STL_HEADER_BYTES)
    except OSError as err:
        reason = err.strerror or str(err)
        raise ObjectError(f"object: cannot read mesh {key!r}: {reason}", field="object") from None
    if head.lstrip().lower().startswith(b"solid"):
        return  # ASCII STL, or a binary one whose header starts with "solid": trimesh tells them apart
    if size < _STL_HEADER_BYTES:
        raise ObjectError(
            f"object: cannot read mesh {key!r}: not a valid STL: {size} bytes is shorter than the "
            f"{_STL_HEADER_BYTES}-byte binary header",
            field="object",
        )
    n_triangles = int(np.frombuffer(head[80:84], dtype="<u4")[0])
    expected = _STL_HEADER_BYTES + _STL_TRIANGLE_BYTES * n_triangles
    if size != expected:
        what = "truncated" if size < expected else f"{size - expected} bytes past the last triangle"
        raise ObjectError(
            f"object: cannot read mesh {key!r}: not a valid STL: {what} (the header declares "
            f"{n_triangles} triangles, i.e. {expected} bytes, the file has {size})",
            field="object",
        )


def load_object(
    name_or_path: str | Path, *, symmetry: Symmetry | str | None = None, scale: float = 1.0
) -> ObjectModel:
    """Load a built-in object by name, or a mesh file (.obj, .ply, .stl, .glb) through trimesh.

    A mesh file's coordinates are taken as the object frame (put O on the symmetric body and z on its
    axis before loading). Built-ins: ``mug`` (no symmetry; handle along +y), ``plate`` and ``can``
    (continuous about z), ``box`` (discrete 180-degree rotations about x, y, z).

    Args:
        name_or_path: built-in name or path to a mesh file.
        symmetry: override the symmetry: a :class:`Symmetry` or ``"none"``, ``"continuous_z"``, ``"box"``.
        scale: multiply coordinates (0.001 for a model in millimetres).

    Raises:
        ObjectError: unknown name, unreadable file, empty / NaN / degenerate / implausibly sized mesh.
    """
    if not (isinstance(scale, (int, float)) and math.isfinite(scale) and scale > 0):
        raise field_error(ObjectError, "scale", "a positive finite number", scale)
    key = str(name_or_path)
    if key in BUILTIN_SPECS:
        spec = BUILTIN_SPECS[key]
        mesh = spec["builder"]()  # type: ignore[operator]
        sym = _parse_symmetry(symmetry, _parse_symmetry(spec["symmetry"], NO_SYMMETRY))  # type: ignore[arg-type]
        model = ObjectModel(key, mesh, sym, spec["color"])  # type: ignore[arg-type]
        return model.scaled_to(scale) if scale != 1.0 else model
    path = Path(key)
    if not path.suffix:
        raise ObjectError(
            f"object: unknown built-in {key!r}; built-ins are {', '.join(BUILTIN_OBJECTS)} "
            "(or give a mesh file)",
            field="object",
        )
    if not path.is_file():
        raise ObjectError(f"object: mesh file {key!r} does not exist", field="object")
    if path.suffix.lower() == ".stl":
        _check_stl(path, key)
    try:
        # process=False first: trimesh's processing silently drops NaN / infinite vertices (and the
        # faces that use them), and warns on overflowing coordinates, so check the raw file first.
        loaded = trimesh.load(path, force="mesh", process=False)
    except ImportError:
        # trimesh reaches for an optional text-encoding detector when a file is neither valid binary
        # nor UTF-8 text; the missing module is not the user's problem, the corrupt file is.
        raise ObjectError(
            f"object: cannot read mesh {key!r}: not a valid {path.suffix.lstrip('.').upper()} file "
            "(corrupt or truncated data)",
            field="object",
        ) from None
    except Exception as err:  # noqa: BLE001 - trimesh raises many types for bad files
        raise ObjectError(f"object: cannot read mesh {key!r}: {err}", field="object") from None
    if not isinstance(loaded, trimesh.Trimesh):
        raise ObjectError(f"object: {key!r} holds no triangle mesh", field="object")
    _validate_raw(loaded, key, scale)
    try:
        loaded.process()
    except Exception as err:  # noqa: BLE001 - e.g. face indices past the vertex list
        raise ObjectError(f"object: cannot read mesh {key!r}: {err}", field="object") from None
    mesh = loaded.copy()
    if scale != 1.0:
        mesh.apply_scale(scale)
    _validate_mesh(mesh, key)
    return ObjectModel(path.stem, mesh, _parse_symmetry(symmetry, NO_SYMMETRY))
