"""BOP scene-wise datasets: writer and reader (DESIGN section 7), plus the KOS labels ``scene_kos.json``.

Layout of one split (``DATASET/<split>/<scene_id:06d>/``)::

    scene_camera.json   {im_id: {cam_K (9), depth_scale, cam_R_w2c (9), cam_t_w2c (3, mm)}}
    scene_gt.json       {im_id: [{cam_R_m2c (9), cam_t_m2c (3, mm), obj_id}, ...]}
    scene_gt_info.json  {im_id: [{bbox_obj, bbox_visib, px_count_all, px_count_valid, px_count_visib,
                                  visib_fract}, ...]}
    scene_kos.json      {im_id: [{obj_id, kos: KOSParams.to_json(), information: 6x6 | null,
                                  angle_stds: {...} , uncertainty: "fd" | "spike"}, ...]}
    rgb/NNNNNN.png      (real datasets: .png, .jpg or .tif; T-LESS-like gray/ is read too)
    depth/NNNNNN.png    uint16, depth_mm = value * depth_scale
    mask/NNNNNN_MMMMMM.png, mask_visib/NNNNNN_MMMMMM.png   (MMMMMM = index in scene_gt)

and ``DATASET/models/`` (:mod:`kosnet.data.bop_models`). Lists in ``scene_gt_info.json`` and
``scene_kos.json`` are parallel to ``scene_gt.json``. Boxes are ``[x, y, width, height]`` in pixels with
(x, y) the top-left pixel; an empty box is ``[-1, -1, -1, -1]``.

Units and frames: millimetres in the files, metres in memory (converted only here and in
``bop_models``); poses are ``a_from_b`` 4x4 float64; ``InstanceGT.cam_from_obj`` is in the KOS object
frame (see ``bop_models.align_symmetry_axis`` for real datasets whose symmetry axis is not z).
"""

from __future__ import annotations

import hashlib
import logging
import math
from collections import OrderedDict
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from kosnet.data._io import dumps_json, encode_png, read_image, read_json, write_bytes, write_bytes_atomic
from kosnet.data.bop_models import ModelSet, read_models
from kosnet.errors import CameraError, DataError, PoseError, check_int, field_error
from kosnet.geometry.camera import CameraIntrinsics
from kosnet.geometry.kos import KOSParams
from kosnet.geometry.se3 import inverse, validate_pose

__all__ = [
    "DEPTH_SCALE_MM",
    "EMPTY_BBOX",
    "BopDataset",
    "ImageRecord",
    "InstanceGT",
    "InstanceLabel",
    "SceneImage",
    "mask_bbox",
    "projected_bbox",
    "write_scene",
]

_log = logging.getLogger(__name__)

DEPTH_SCALE_MM = 0.1
"""Depth PNG unit written by this toolkit: 0.1 mm per step (as BOP's PBR data), up to 6.5535 m."""
EMPTY_BBOX = (-1, -1, -1, -1)
_MM = 1000.0
_MAX_T_MM = 1e7
"""Translations beyond 10 km are garbage (or not millimetres), and would overflow in squared norms."""
_RGB_DIRS = ("rgb", "gray")
_RGB_EXTS = (".png", ".jpg", ".jpeg", ".tif", ".tiff")
_SCENE_CACHE = 32


# ------------------------------------------------------------------------------------------- types
@dataclass(frozen=True)
class InstanceGT:
    """One ground-truth object instance of an image, as read.

    Attributes:
        obj_id: BOP object id.
        name: the object's name (``models/objects.json``, else ``obj_XXXXXX``).
        cam_from_obj: (4, 4) metres, the object's KOS frame in the camera frame.
        visib_fract: visible fraction of the silhouette (None when ``scene_gt_info.json`` is missing).
        bbox: ``bbox_obj`` [x, y, w, h] in pixels (None when missing).
        kos: the stored KOS parameters (None without ``scene_kos.json``).
        information: (6, 6) finite-difference information (None without FD labels).
        angle_stds: ``kosnet.uncertainty.angle_stds`` output (radians), None without labels.
        gt_index: index in ``scene_gt.json`` (mask file names use it).
        bbox_visib: ``bbox_visib`` or None.
        px_count_visib: visible pixel count or None.
        px_count_all: pixels of the whole silhouette, the part outside the image included (BOP's
            ``px_count_all``, the denominator of ``visib_fract``), or None.
        cam_from_model: (4, 4) metres, the pose of the dataset's model frame (equal to ``cam_from_obj``
            unless the reader moved a symmetry axis onto z).
        uncertainty: ``"fd"`` or ``"spike"`` as labelled, None without labels.
    """

    obj_id: int
    name: str
    cam_from_obj: np.ndarray
    visib_fract: float | None = None
    bbox: tuple[int, int, int, int] | None = None
    kos: KOSParams | None = None
    information: np.ndarray | None = None
    angle_stds: dict[str, Any] | None = None
    gt_index: int = 0
    bbox_visib: tuple[int, int, int, int] | None = None
    px_count_visib: int | None = None
    px_count_all: int | None = None
    cam_from_model: np.ndarray | None = None
    uncertainty: str | None = None


@dataclass(frozen=True)
class ImageRecord:
    """One image of a BOP scene with its camera and ground truth.

    Attributes:
        scene_id, im_id: BOP ids.
        camera: intrinsics of this image.
        world_from_camera: (4, 4) metres (identity when ``cam_R_w2c`` / ``cam_t_w2c`` are absent).
        rgb_path: the colour (or gray) image file.
        depth_path: the depth PNG or None.
        depth_scale: millimetres per depth unit.
        instances: ground truth, in ``scene_gt.json`` order.
        scene_dir: the scene folder.
    """

    scene_id: int
    im_id: int
    camera: CameraIntrinsics
    world_from_camera: np.ndarray
    rgb_path: Path
    depth_path: Path | None
    depth_scale: float
    instances: tuple[InstanceGT, ...]
    scene_dir: Path

    def load_rgb(self) -> np.ndarray:
        """(H, W, 3) uint8 RGB (gray images replicated)."""
        return read_image(self.rgb_path, color=True)

    def load_depth(self) -> np.ndarray | None:
        """(H, W) float32 depth in metres (0 where invalid), or None when there is no depth file."""
        if self.depth_path is None or not self.depth_path.is_file():
            return None
        raw = read_image(self.depth_path, color=False)
        return (raw.astype(np.float32) * np.float32(self.depth_scale / _MM)).astype(np.float32)

    def mask_path(self, gt_index: int, *, visible: bool = True) -> Path:
        """``mask_visib/`` (or ``mask/``) file of instance ``gt_index``."""
        folder = "mask_visib" if visible else "mask"
        return self.scene_dir / folder / f"{self.im_id:06d}_{gt_index:06d}.png"

    def load_mask(self, gt_index: int, *, visible: bool = True) -> np.ndarray | None:
        """(H, W) bool mask of instance ``gt_index``, or None when the file does not exist."""
        path = self.mask_path(gt_index, visible=visible)
        if not path.is_file():
            return None
        m = read_image(path, color=False)
        return (m if m.ndim == 2 else m[..., 0]) > 0


@dataclass(frozen=True)
class InstanceLabel:
    """What the writer needs of one instance (masks are computed by the caller's renderer).

    Attributes:
        obj_id: BOP object id (an integer >= 1).
        cam_from_obj: (4, 4) metres, KOS object frame.
        mask: (H, W) bool, the whole silhouette (occluders ignored) inside the image.
        mask_visib: (H, W) bool, the visible part.
        bbox_obj: [x, y, w, h] of the whole silhouette, possibly reaching outside the image (see
            :func:`projected_bbox`); None: the box of ``mask``.
        px_count_all: pixels of the whole silhouette, the part outside the image included, counted as
            BOP does on a canvas grown by the image's size on every side (3W x 3H, the image in its
            middle: ``kosnet.data.synth.silhouette``); it is ``px_count_all`` in ``scene_gt_info.json``
            and the denominator of ``visib_fract``. None: the pixels of ``mask``, which is right only
            when the silhouette lies inside the image, so give it for objects cut by the border.
        kos, information, angle_stds, uncertainty: the KOS labels (``scene_kos.json``); ``kos`` None
            writes no label for this instance.
    """

    obj_id: int
    cam_from_obj: np.ndarray
    mask: np.ndarray
    mask_visib: np.ndarray
    bbox_obj: tuple[int, int, int, int] | None = None
    px_count_all: int | None = None
    kos: KOSParams | None = None
    information: np.ndarray | None = None
    angle_stds: dict[str, Any] | None = None
    uncertainty: str = "fd"


@dataclass(frozen=True)
class SceneImage:
    """One rendered image to write: arrays, camera and labelled instances."""

    im_id: int
    rgb: np.ndarray
    camera: CameraIntrinsics
    world_from_camera: np.ndarray
    instances: Sequence[InstanceLabel] = field(default=())
    depth_m: np.ndarray | None = None


# ----------------------------------------------------------------------------------------- helpers
def mask_bbox(mask: np.ndarray) -> tuple[int, int, int, int]:
    """[x, y, w, h] of the True pixels of an (H, W) mask, or ``EMPTY_BBOX``."""
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return EMPTY_BBOX
    x0, x1, y0, y1 = int(xs.min()), int(xs.max()), int(ys.min()), int(ys.max())
    return (x0, y0, x1 - x0 + 1, y1 - y0 + 1)


def projected_bbox(
    vertices_obj: np.ndarray, cam_from_obj: np.ndarray, camera: CameraIntrinsics
) -> tuple[int, int, int, int]:
    """[x, y, w, h] of the pixels whose centres the projected mesh can cover (not clipped to the image).

    The silhouette of a triangle mesh in front of the camera reaches its extremes at vertices, so the
    box of the projected vertices bounds it; pixel i is covered when its centre i lies inside (OpenCV
    pixels, as the renderer samples them: docs/conventions.md), hence x0 = ceil(min u) and
    x1 = floor(max u), and w = x1 - x0 + 1 (at least 1). Vertices behind the camera are ignored.
    """
    p = np.asarray(vertices_obj, dtype=np.float64) @ cam_from_obj[:3, :3].T + cam_from_obj[:3, 3]
    p = p[p[:, 2] > 1e-9]
    if len(p) == 0:
        return EMPTY_BBOX
    uv = camera.project(p)
    x0, y0 = np.ceil(uv.min(axis=0)).astype(int)
    x1, y1 = np.floor(uv.max(axis=0)).astype(int)
    return (int(x0), int(y0), int(max(x1 - x0 + 1, 1)), int(max(y1 - y0 + 1, 1)))


def _check_pose(value: Any, where: str, *, written_inverse: bool = False) -> None:
    """A finite rigid 4x4 pose whose written translation (of its inverse, if so) the reader takes. The
    rotation's tolerance is the reader's (1e-3: published rotations are rounded), not a stricter one."""
    try:
        T = validate_pose(value, where, tol=1e-3)
    except PoseError as err:
        raise DataError(str(err), field=err.field) from None
    t_mm = (inverse(T) if written_inverse else T)[:3, 3] * _MM
    if np.abs(t_mm).max() > _MAX_T_MM:
        raise field_error(
            DataError, where, f"a translation within {_MAX_T_MM:g} mm (10 km) of the camera", t_mm.tolist()
        )


def _check_image(img: SceneImage, seen: set[int]) -> None:
    """Raise DataError naming the field for anything of ``img`` that the reader would refuse."""
    im_id = check_int(DataError, "image.im_id", img.im_id, at_least=0)
    key = str(im_id)
    if im_id in seen:
        raise field_error(DataError, f"image {key}.im_id", "an im_id not used before in the scene", im_id)
    seen.add(im_id)
    shape = np.shape(img.rgb)
    if len(shape) < 2 or (shape[1], shape[0]) != (img.camera.width, img.camera.height):
        found = f"{shape[1]}x{shape[0]}" if len(shape) >= 2 else f"shape {shape}"
        raise field_error(DataError, f"image {key}.rgb", f"{img.camera.width}x{img.camera.height}", found)
    H, W = shape[:2]
    dtype = np.asarray(img.rgb).dtype
    if len(shape) != 3 or shape[2] != 3 or dtype != np.uint8:  # the rgb PNG the reader expects
        found = f"shape {shape}, dtype {dtype}"
        raise field_error(DataError, f"image {key}.rgb", f"an ({H}, {W}, 3) uint8 RGB image", found)
    if img.depth_m is not None and np.shape(img.depth_m) != (H, W):
        raise field_error(
            DataError,
            f"image {key}.depth_m",
            f"a ({H}, {W}) array (the image's size)",
            f"shape {np.shape(img.depth_m)}",
        )
    _check_pose(img.world_from_camera, f"image {key}.world_from_camera", written_inverse=True)
    for j, inst in enumerate(img.instances):
        where = f"image {key}.instances[{j}]"
        check_int(DataError, f"{where}.obj_id", inst.obj_id, at_least=1)
        _check_pose(inst.cam_from_obj, f"{where}.cam_from_obj")
        for name in ("mask", "mask_visib"):
            found = np.shape(getattr(inst, name))
            if found != (H, W):
                raise field_error(
                    DataError, f"{where}.{name}", f"a ({H}, {W}) mask (the image's size)", f"shape {found}"
                )
        if inst.px_count_all is not None:
            n_in = int(np.count_nonzero(inst.mask))
            n_all = inst.px_count_all
            if isinstance(n_all, bool) or not isinstance(n_all, (int, np.integer)) or n_all < n_in:
                raise field_error(
                    DataError, f"{where}.px_count_all", f"an integer >= {n_in} (the pixels of mask)", n_all
                )
    n_kos = sum(inst.kos is not None for inst in img.instances)
    if 0 < n_kos < len(img.instances):
        raise DataError(f"image {key}: KOS labels must cover every instance or none", field="kos")


def _pose_mm(cam_from_obj: np.ndarray) -> tuple[list[float], list[float]]:
    T = np.asarray(cam_from_obj, dtype=np.float64)
    return [float(x) for x in T[:3, :3].reshape(-1)], [float(x) * _MM for x in T[:3, 3]]


# ----------------------------------------------------------------------------------------- writing
def write_scene(
    scene_dir: str | Path,
    images: Sequence[SceneImage],
    *,
    depth_scale: float = DEPTH_SCALE_MM,
    atomic: bool = True,
    fsync: bool = True,
) -> None:
    """Write one BOP scene folder: images, depth, masks and the scene JSON files.

    Args:
        scene_dir: the folder (created). The generator writes into a temporary folder and renames it
            when complete; standalone callers keep ``atomic=True``, which writes every file atomically.
        images: the scene's images, written in the given order (im_ids should be increasing).
        depth_scale: millimetres per uint16 depth step; depths beyond the range are written as 0.
        atomic: write each file through a temporary name (False: plain writes, for a folder that is
            itself renamed into place).
        fsync: with ``atomic=False``, fsync each file (False: the caller syncs the folder once).

    Raises:
        DataError: naming the field (``image 3.instances[1].mask``, ``image 3.world_from_camera``) of an
            image that the reader would refuse: a mask or depth map of another size than the image, a
            pose that is not a finite rigid transform (or lies beyond 10 km), a bad obj_id or im_id, a
            ``px_count_all`` below the pixels of ``mask``, KOS labels on only some instances. Every
            image is checked before the first file is written, so a refused scene leaves nothing.
    """
    seen: set[int] = set()
    for img in images:
        _check_image(img, seen)
    scene = Path(scene_dir)
    for sub in ("rgb", "depth", "mask", "mask_visib"):
        (scene / sub).mkdir(parents=True, exist_ok=True)
    put = write_bytes_atomic if atomic else (lambda p, d: write_bytes(p, d, fsync=fsync))
    cams: dict[str, Any] = {}
    gts: dict[str, Any] = {}
    infos: dict[str, Any] = {}
    kos: dict[str, Any] = {}
    for img in images:
        key = str(int(img.im_id))
        put(scene / "rgb" / f"{img.im_id:06d}.png", encode_png(np.asarray(img.rgb)))
        valid = None
        if img.depth_m is not None:
            d = np.asarray(img.depth_m, dtype=np.float64) * (_MM / depth_scale)
            d = np.where((d > 0) & (d < 65535.5) & np.isfinite(d), np.rint(d), 0).astype(np.uint16)
            valid = d > 0
            put(scene / "depth" / f"{img.im_id:06d}.png", encode_png(d))
        cam_from_world = inverse(np.asarray(img.world_from_camera, dtype=np.float64))
        R_w2c, t_w2c = _pose_mm(cam_from_world)
        cams[key] = {
            "cam_K": [float(x) for x in img.camera.K.reshape(-1)],
            "depth_scale": float(depth_scale),
            "cam_R_w2c": R_w2c,
            "cam_t_w2c": t_w2c,
        }
        gt_list, info_list, kos_list = [], [], []
        for j, inst in enumerate(img.instances):
            R, t = _pose_mm(inst.cam_from_obj)
            gt_list.append({"cam_R_m2c": R, "cam_t_m2c": t, "obj_id": int(inst.obj_id)})
            mask = np.asarray(inst.mask, dtype=bool)
            visib = np.asarray(inst.mask_visib, dtype=bool) & mask
            n_mask = int(mask.sum())
            # BOP: px_count_all counts the silhouette outside the image too; the masks stay in-image.
            n_all = n_mask if inst.px_count_all is None else int(inst.px_count_all)
            n_visib = int(visib.sum())
            n_valid = int((mask & valid).sum()) if valid is not None else n_mask
            info_list.append(
                {
                    "bbox_obj": list(inst.bbox_obj if inst.bbox_obj is not None else mask_bbox(mask)),
                    "bbox_visib": list(mask_bbox(visib)),
                    "px_count_all": n_all,
                    "px_count_valid": n_valid,
                    "px_count_visib": n_visib,
                    "visib_fract": float(n_visib / n_all) if n_all > 0 else 0.0,
                }
            )
            name = f"{img.im_id:06d}_{j:06d}.png"
            put(scene / "mask" / name, encode_png(mask.astype(np.uint8) * 255))
            put(scene / "mask_visib" / name, encode_png(visib.astype(np.uint8) * 255))
            if inst.kos is not None:
                kos_list.append(
                    {
                        "obj_id": int(inst.obj_id),
                        "kos": inst.kos.to_json(),
                        "information": None
                        if inst.information is None
                        else np.asarray(inst.information).tolist(),
                        "angle_stds": inst.angle_stds,
                        "uncertainty": inst.uncertainty,
                    }
                )
        gts[key], infos[key] = gt_list, info_list
        if kos_list:  # every instance or none (checked above)
            kos[key] = kos_list
    docs = [("scene_camera.json", cams), ("scene_gt.json", gts), ("scene_gt_info.json", infos)]
    if kos:
        docs.append(("scene_kos.json", kos))
    for name, doc in docs:
        put(scene / name, dumps_json(doc, where=str(scene / name)).encode("ascii"))


# ----------------------------------------------------------------------------------------- reading
def _floats(value: Any, n: int, where: str) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise field_error(DataError, where, f"{n} numbers", value) from None
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise field_error(DataError, where, f"{n} finite numbers", value)
    return a


def _int(value: Any, where: str, *, minimum: int | None = None) -> int:
    """An integer field (an integral float such as 1.0 is accepted; 1.5, "1" and true are not)."""
    ok = isinstance(value, int) and not isinstance(value, bool)
    if isinstance(value, float) and math.isfinite(value) and value.is_integer():
        value, ok = int(value), True
    if not ok or (minimum is not None and value < minimum):
        bound = "an integer" if minimum is None else f"an integer >= {minimum}"
        raise field_error(DataError, where, bound, value)
    return int(value)


def _positive(value: Any, where: str) -> float:
    """A finite number > 0."""
    number = isinstance(value, (int, float)) and not isinstance(value, bool)
    if not number or not math.isfinite(value) or value <= 0:
        raise field_error(DataError, where, "a finite number > 0", value)
    return float(value)


def _pose_from_bop(R_value: Any, t_value: Any, where: str) -> np.ndarray:
    R = _floats(R_value, 9, f"{where}.cam_R").reshape(3, 3)
    t_mm = _floats(t_value, 3, f"{where}.cam_t")
    if np.abs(t_mm).max() > _MAX_T_MM:
        raise field_error(
            DataError,
            f"{where}.cam_t",
            f"millimetres within {_MAX_T_MM:g} mm (10 km) of the camera",
            t_mm.tolist(),
        )
    t = t_mm / _MM
    # Published rotations are rounded (8 digits); project them back onto SO(3), refuse real garbage.
    U, _, Vt = np.linalg.svd(R)
    R_ortho = U @ np.diag([1.0, 1.0, float(np.sign(np.linalg.det(U @ Vt)))]) @ Vt
    if np.abs(R - R_ortho).max() > 1e-3 or np.linalg.det(R) <= 0:
        raise field_error(DataError, f"{where}.cam_R", "a rotation matrix (row-major, 9 numbers)", R.tolist())
    T = np.eye(4)
    T[:3, :3] = R_ortho
    T[:3, 3] = t
    return T


def _entries(doc: Any, path: Path) -> dict[int, Any]:
    if not isinstance(doc, dict):
        raise field_error(DataError, str(path), "an object keyed by image id", type(doc).__name__)
    out: dict[int, Any] = {}
    for key, value in doc.items():
        try:
            out[int(key)] = value
        except ValueError:
            raise field_error(DataError, f"{path}: key", "an integer image id", key) from None
    return out


def _is_scene_dir(path: Path) -> bool:
    return path.is_dir() and path.name.isdigit() and (path / "scene_gt.json").is_file()


@dataclass
class _Scene:
    cameras: dict[int, Any]
    gt: dict[int, Any]
    info: dict[int, Any] | None
    kos: dict[int, Any] | None
    size: tuple[int, int] | None = None
    rgb: tuple[str, str] | None = None


class BopDataset:
    """A BOP dataset split: scenes, images, ground truth and (when present) KOS labels.

    Reads the datasets written by ``kosnet render`` and real BOP datasets (YCB-V, T-LESS, HOPE, ...):
    split folders such as ``train_pbr`` or ``test``, models in ``models``/``models_eval``/``models_cad``
    (mm), colour images as PNG or JPEG (or ``gray/``). Images are listed in scene and id order.

    Args:
        root: the dataset folder (with ``models/`` and split folders), or a split folder itself.
        split: the split folder name; None: the only split of ``root`` (an error when there are several).
        models_dir: the models folder (relative to the dataset root), else the first of
            ``bop_models.MODEL_DIR_CANDIDATES`` with a ``models_info.json``.
        scenes: restrict to these scene ids.

    Attributes:
        root: dataset root; split: split name; split_dir: its folder.
        models: obj_id -> ObjectModel (KOS frame, metres; loaded on first access), with ``.names``,
            ``.alignments`` (model frame -> KOS frame) and ``.obj_id(name)``.
        scene_ids: tuple of scene ids; keys: list of (scene_id, im_id).

    Raises:
        DataError: missing or malformed files, naming the file and key.

    Example:
        >>> ds = BopDataset("data/ycbv", split="test")          # doctest: +SKIP
        >>> rec = ds[0]; rec.instances[0].cam_from_obj.shape    # doctest: +SKIP
        (4, 4)
    """

    def __init__(
        self,
        root: str | Path,
        split: str | None = None,
        *,
        models_dir: str | None = None,
        scenes: Sequence[int] | None = None,
    ) -> None:
        root = Path(root)
        if not root.is_dir():
            raise DataError(f"{root}: expected a BOP dataset folder, found none", field="root")
        if split is None and any(_is_scene_dir(p) for p in root.iterdir()):
            self.split_dir, self.root = root, root if (root / "models").is_dir() else root.parent
        elif split is None:
            splits = sorted(
                p.name for p in root.iterdir() if p.is_dir() and any(_is_scene_dir(q) for q in p.iterdir())
            )
            if len(splits) != 1:
                raise DataError(
                    f"{root}: expected exactly one split folder with scenes or split=..., found "
                    f"{splits if splits else 'none'}",
                    field="split",
                )
            self.root, self.split_dir = root, root / splits[0]
        else:
            self.root, self.split_dir = root, root / split
            if not self.split_dir.is_dir():
                raise DataError(
                    f"{self.split_dir}: expected the split folder {split!r}, found none", field="split"
                )
        self.split = self.split_dir.name
        self.models: ModelSet = read_models(self.root, models_dir)
        ids = sorted(int(p.name) for p in self.split_dir.iterdir() if _is_scene_dir(p))
        if scenes is not None:
            wanted = {int(s) for s in scenes}
            ids = [s for s in ids if s in wanted]
        if not ids:
            raise DataError(
                f"{self.split_dir}: expected scene folders (NNNNNN/scene_gt.json), found none", field="split"
            )
        self.scene_ids: tuple[int, ...] = tuple(ids)
        self._cache: OrderedDict[int, _Scene] = OrderedDict()
        self.keys: list[tuple[int, int]] = []
        for s in self.scene_ids:
            self.keys.extend((s, im) for im in sorted(self._scene(s).gt))
        self._default_size = self._camera_file_size()

    # -- public
    def __len__(self) -> int:
        return len(self.keys)

    def __getitem__(self, index: int) -> ImageRecord:
        scene_id, im_id = self.keys[index]
        return self.image(scene_id, im_id)

    def __iter__(self) -> Iterator[ImageRecord]:
        for scene_id, im_id in self.keys:
            yield self.image(scene_id, im_id)

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_cache"] = OrderedDict()
        return state

    def scene_dir(self, scene_id: int) -> Path:
        return self.split_dir / f"{scene_id:06d}"

    def ground_truth_sha256(self) -> str:
        """A sha256 over what identifies this dataset's ground truth, wherever it lies.

        It hashes the split's name, each scene's number, ``scene_gt.json`` and ``scene_camera.json``
        (in scene order) and ``models/models_info.json``; the images are not read (a render seed
        changes the poses and cameras with them). Use it to tell whether two paths hold the same
        data, for instance to resume an evaluation on another machine.
        """
        digest = hashlib.sha256(self.split.encode())
        for s in self.scene_ids:
            digest.update(f"/{s:06d}".encode())
            for name in ("scene_gt.json", "scene_camera.json"):
                digest.update((self.scene_dir(s) / name).read_bytes())
        info = self.root / "models" / "models_info.json"
        if info.is_file():
            digest.update(info.read_bytes())
        return digest.hexdigest()

    def image_ids(self, scene_id: int) -> tuple[int, ...]:
        """The image ids of a scene, in order."""
        return tuple(sorted(self._scene(scene_id).gt))

    def image(self, scene_id: int, im_id: int) -> ImageRecord:
        """The :class:`ImageRecord` of one image."""
        sc = self._scene(scene_id)
        sdir = self.scene_dir(scene_id)
        where = f"{sdir / 'scene_camera.json'}: {im_id}"
        cam_doc = sc.cameras.get(im_id)
        if not isinstance(cam_doc, dict):
            raise DataError(f"{where}: expected an entry for image {im_id}, found none", field="scene_camera")
        if "cam_K" not in cam_doc:
            raise DataError(f"{where}: expected key 'cam_K', found none", field="cam_K")
        K = _floats(cam_doc["cam_K"], 9, f"{where}.cam_K").reshape(3, 3)
        rgb_path = self._rgb_path(sc, sdir, im_id)
        width, height = self._size(sc, sdir, rgb_path, cam_doc)
        try:
            camera = CameraIntrinsics.from_K(K, width, height)
        except CameraError as err:
            raise DataError(f"{where}.cam_K: {err}", field="cam_K") from None
        depth_scale = _positive(cam_doc.get("depth_scale", 1.0), f"{where}.depth_scale")
        world_from_camera = np.eye(4)
        if "cam_R_w2c" in cam_doc and "cam_t_w2c" in cam_doc:
            world_from_camera = inverse(
                _pose_from_bop(cam_doc["cam_R_w2c"], cam_doc["cam_t_w2c"], f"{where}.w2c")
            )
        depth_path = None
        for ext in (".png", ".tif"):
            if (sdir / "depth" / f"{im_id:06d}{ext}").is_file():
                depth_path = sdir / "depth" / f"{im_id:06d}{ext}"
                break
        instances = self._instances(sc, sdir, im_id)
        return ImageRecord(
            scene_id, im_id, camera, world_from_camera, rgb_path, depth_path, depth_scale, instances, sdir
        )

    # -- internals
    def _scene(self, scene_id: int) -> _Scene:
        if scene_id in self._cache:
            self._cache.move_to_end(scene_id)
            return self._cache[scene_id]
        sdir = self.scene_dir(scene_id)
        cams = _entries(read_json(sdir / "scene_camera.json"), sdir / "scene_camera.json")
        gt = _entries(read_json(sdir / "scene_gt.json"), sdir / "scene_gt.json")
        info = kos = None
        if (sdir / "scene_gt_info.json").is_file():
            info = _entries(read_json(sdir / "scene_gt_info.json"), sdir / "scene_gt_info.json")
        if (sdir / "scene_kos.json").is_file():
            kos = _entries(read_json(sdir / "scene_kos.json"), sdir / "scene_kos.json")
        sc = _Scene(cams, gt, info, kos)
        self._cache[scene_id] = sc
        while len(self._cache) > _SCENE_CACHE:
            self._cache.popitem(last=False)
        return sc

    def _camera_file_size(self) -> tuple[int, int] | None:
        files = sorted(self.root.glob("camera*.json"))
        suffix = self.split.split("_", 1)[1] if "_" in self.split else ""
        preferred = [p for p in files if p.stem == f"camera_{suffix}"] or [
            p for p in files if p.stem == "camera"
        ]
        sizes = set()
        for p in preferred or files:
            doc = read_json(p)
            if isinstance(doc, dict) and ("width" in doc or "height" in doc):
                sizes.add(
                    (
                        _int(doc.get("width"), f"{p}: width", minimum=1),
                        _int(doc.get("height"), f"{p}: height", minimum=1),
                    )
                )
        return sizes.pop() if len(sizes) == 1 else None

    def _size(self, sc: _Scene, sdir: Path, rgb_path: Path, cam_doc: dict[str, Any]) -> tuple[int, int]:
        if "width" in cam_doc or "height" in cam_doc:
            where = f"{sdir / 'scene_camera.json'}"
            return (
                _int(cam_doc.get("width"), f"{where}: width", minimum=1),
                _int(cam_doc.get("height"), f"{where}: height", minimum=1),
            )
        if self._default_size is not None:
            return self._default_size
        if sc.size is None:  # no camera file: every image of a BOP scene has the same size
            img = read_image(rgb_path, color=False)
            sc.size = (int(img.shape[1]), int(img.shape[0]))
        return sc.size

    def _rgb_path(self, sc: _Scene, sdir: Path, im_id: int) -> Path:
        if sc.rgb is not None:
            path = sdir / sc.rgb[0] / f"{im_id:06d}{sc.rgb[1]}"
            if path.is_file():
                return path
        for folder in _RGB_DIRS:
            for ext in _RGB_EXTS:
                path = sdir / folder / f"{im_id:06d}{ext}"
                if path.is_file():
                    sc.rgb = (folder, ext)
                    return path
        raise DataError(
            f"{sdir}: expected an image rgb/{im_id:06d}.png (or .jpg, .tif, or gray/...), found none",
            field="rgb",
        )

    def _instances(self, sc: _Scene, sdir: Path, im_id: int) -> tuple[InstanceGT, ...]:
        gt_path = sdir / "scene_gt.json"
        gt_list = sc.gt.get(im_id)
        if not isinstance(gt_list, list):
            raise field_error(DataError, f"{gt_path}: {im_id}", "a list of instances", gt_list)
        info_list = sc.info.get(im_id) if sc.info is not None else None
        kos_list = sc.kos.get(im_id) if sc.kos is not None else None
        for name, lst in (("scene_gt_info.json", info_list), ("scene_kos.json", kos_list)):
            if lst is not None and (not isinstance(lst, list) or len(lst) != len(gt_list)):
                raise DataError(
                    f"{sdir / name}: {im_id}: expected a list of {len(gt_list)} entries parallel to "
                    f"scene_gt.json, found {len(lst) if isinstance(lst, list) else type(lst).__name__}",
                    field=name,
                )
        out = []
        for j, g in enumerate(gt_list):
            where = f"{gt_path}: {im_id}[{j}]"
            if not isinstance(g, dict):
                raise field_error(DataError, where, "an object {cam_R_m2c, cam_t_m2c, obj_id}", g)
            for key in ("cam_R_m2c", "cam_t_m2c", "obj_id"):
                if key not in g:
                    raise DataError(f"{where}: expected key '{key}', found none", field=key)
            obj_id = _int(g["obj_id"], f"{where}.obj_id")
            if obj_id not in self.models.info:
                raise DataError(
                    f"{where}.obj_id: expected one of {sorted(self.models.info)}, found {obj_id}",
                    field="obj_id",
                )
            cam_from_model = _pose_from_bop(g["cam_R_m2c"], g["cam_t_m2c"], f"{where}.m2c")
            cam_from_obj = cam_from_model @ self.models.alignments[obj_id].model_from_obj
            kw: dict[str, Any] = {}
            if info_list is not None:
                kw.update(self._info_fields(info_list[j], f"{sdir / 'scene_gt_info.json'}: {im_id}[{j}]"))
            if kos_list is not None:
                kw.update(self._kos_fields(kos_list[j], obj_id, f"{sdir / 'scene_kos.json'}: {im_id}[{j}]"))
            out.append(
                InstanceGT(
                    obj_id,
                    self.models.names[obj_id],
                    cam_from_obj,
                    gt_index=j,
                    cam_from_model=cam_from_model,
                    **kw,
                )
            )
        return tuple(out)

    @staticmethod
    def _info_fields(entry: Any, where: str) -> dict[str, Any]:
        if not isinstance(entry, dict):
            raise field_error(
                DataError, where, "an object {bbox_obj, bbox_visib, px_count_*, visib_fract}", entry
            )
        out: dict[str, Any] = {}
        for key, name in (("bbox_obj", "bbox"), ("bbox_visib", "bbox_visib")):
            if key in entry:
                out[name] = tuple(int(x) for x in _floats(entry[key], 4, f"{where}.{key}"))
        if "visib_fract" in entry:
            out["visib_fract"] = float(_floats([entry["visib_fract"]], 1, f"{where}.visib_fract")[0])
        if "px_count_visib" in entry:
            out["px_count_visib"] = _int(entry["px_count_visib"], f"{where}.px_count_visib", minimum=0)
        if "px_count_all" in entry:
            n_all = _int(entry["px_count_all"], f"{where}.px_count_all", minimum=0)
            if n_all < out.get("px_count_visib", 0):
                expected = f"an integer >= px_count_visib ({out['px_count_visib']})"
                raise field_error(DataError, f"{where}.px_count_all", expected, n_all)
            out["px_count_all"] = n_all
        return out

    @staticmethod
    def _kos_fields(entry: Any, obj_id: int, where: str) -> dict[str, Any]:
        if not isinstance(entry, dict) or "kos" not in entry:
            raise DataError(
                f"{where}: expected an object with key 'kos', found {type(entry).__name__}", field="kos"
            )
        if _int(entry.get("obj_id", obj_id), f"{where}.obj_id") != obj_id:
            raise field_error(
                DataError, f"{where}.obj_id", f"{obj_id} (as in scene_gt.json)", entry.get("obj_id")
            )
        try:
            kos = KOSParams.from_json(entry["kos"])
        except (KeyError, TypeError, ValueError) as err:
            raise DataError(
                f"{where}.kos: expected KOSParams fields, found an error: {err}", field="kos"
            ) from None
        for name in ("center_px", "north_px"):
            _floats(getattr(kos, name), 2, f"{where}.kos.{name}")
        for name in ("radius_px", "distance"):
            _positive(getattr(kos, name), f"{where}.kos.{name}")
        for name in ("azimuth", "elevation", "inplane_x", "inplane_z"):
            _floats([getattr(kos, name)], 1, f"{where}.kos.{name}")
        info = entry.get("information")
        information = None if info is None else _floats(info, 36, f"{where}.information").reshape(6, 6)
        stds = entry.get("angle_stds")
        if stds is not None and not (
            isinstance(stds, dict) and all(k in stds for k in ("azimuth", "elevation", "inplane_x"))
        ):
            raise field_error(
                DataError, f"{where}.angle_stds", "an object with azimuth, elevation, inplane_x", stds
            )
        if stds is not None:
            for name in ("azimuth", "elevation", "inplane_x", "inplane_z"):
                if name in stds:
                    _positive(stds[name], f"{where}.angle_stds.{name}")
        return {
            "kos": kos,
            "information": information,
            "angle_stds": stds,
            "uncertainty": entry.get("uncertainty"),
        }
