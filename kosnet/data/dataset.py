"""The torch ``Dataset``: BOP images to network inputs and belief-map targets (team-contracts batches).

Each image is letterboxed into ``input_size`` (aspect ratio kept, black padding, K adjusted with
:meth:`CameraIntrinsics.letterboxed`), augmented (paper IV-A, :mod:`kosnet.data.augment`) and labelled
with the targets of :mod:`kosnet.data.targets` at the network's stride. The KOS parameters are recomputed
from the ground-truth pose and the adjusted camera (the angles do not change, the centre and radius
scale with the image); angle spreads come from the finite-difference labels in ``scene_kos.json``
(``uncertainty="fd"``) or are the 3 deg spike (``"spike"``).

Reproducibility: sample ``index`` in epoch ``e`` draws its augmentations from
``numpy.random.default_rng(SeedSequence([seed, e, index]))``, so ``__getitem__`` is a pure function of
(seed, epoch, index) whatever the DataLoader workers, and a training run resumed at epoch e with
``set_epoch(e)`` sees the same samples.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from kosnet.data.augment import AugmentConfig, augment_image
from kosnet.data.bop import BopDataset, ImageRecord
from kosnet.data.crop import zoom_crop
from kosnet.data.targets import (
    ARCH_KEYPOINTS,
    InstanceTarget,
    TargetConfig,
    dope_targets,
    kosnet_targets,
    label_stds,
    output_shape,
)
from kosnet.errors import DataError, GeometryError, KosnetError, field_error
from kosnet.geometry.camera import CameraIntrinsics

__all__ = ["BopKosDataset", "letterbox"]

_log = logging.getLogger(__name__)

_MIRROR = np.diag([-1.0, 1.0, 1.0, 1.0])
"""x -> -x: in the camera frame the left-right flip of the image, in the object frame its mirror plane."""


def letterbox(
    image: np.ndarray, camera: CameraIntrinsics, size: tuple[int, int]
) -> tuple[np.ndarray, CameraIntrinsics]:
    """Resize ``image`` into ``size`` = (W, H) keeping its aspect ratio, centred on black padding.

    Returns:
        (the (H, W, 3) uint8 canvas, the intrinsics of the canvas).
    """
    W, H = size
    cam, _, (pad_x, pad_y) = camera.letterboxed(W, H)
    h0, w0 = image.shape[:2]
    if (w0, h0) != (camera.width, camera.height):
        raise field_error(
            DataError, "image", f"{camera.width}x{camera.height} (the camera's size)", f"{w0}x{h0}"
        )
    new_w = max(1, round(camera.width * min(W / camera.width, H / camera.height)))
    new_h = max(1, round(camera.height * min(W / camera.width, H / camera.height)))
    if (new_w, new_h) == (w0, h0):
        resized = image
    else:
        interp = cv2.INTER_AREA if new_w < w0 else cv2.INTER_LINEAR
        resized = cv2.resize(image, (new_w, new_h), interpolation=interp)
    canvas = np.zeros((H, W, 3), dtype=np.uint8)
    canvas[pad_y : pad_y + new_h, pad_x : pad_x + new_w] = resized
    return canvas, cam


class BopKosDataset(Dataset):
    """Training samples from a BOP dataset, in the batch format of docs/dev/team-contracts.md.

    Args:
        root: the dataset folder (see :class:`~kosnet.data.bop.BopDataset`).
        split: the split folder; None: the only one.
        arch: ``"kosnet-kp2"``, ``"kosnet-kp7"`` or ``"dope"``.
        objects: object names or obj_ids, in channel-block order; None: every model, by obj_id.
        input_size: (W, H) network input, multiples of ``stride``.
        stride: output stride (8).
        uncertainty: ``"fd"`` (angle spreads from the finite-difference labels) or ``"spike"`` (3 deg).
        augment: apply the paper's augmentations (True), or an :class:`AugmentConfig`.
        seed: augmentation seed.
        min_visib_fract: instances less visible than this get no targets (they are background).
        target_config: target geometry; its stride must equal ``stride``.

    Each item is a dict of float32 tensors: ``image`` (3, H, W) in [0, 1]; KOSNet: ``keypoints``
    (n K, h, w), ``links`` (n 2 (K - 1), h, w), ``circle`` (n, h, w), ``elevation`` (n 36, h, w), ``azimuth``
    and ``inplane_x`` (n 72, h, w); DOPE: ``beliefs`` (n 9, h, w), ``affinities`` (n 16, h, w); ``weight`` ().

    Example:
        >>> ds = BopKosDataset("data/synth", input_size=(128, 128), uncertainty="spike")  # doctest: +SKIP
        >>> ds[0]["keypoints"].shape                                                  # doctest: +SKIP
        torch.Size([2, 16, 16])
    """

    def __init__(
        self,
        root: str | Path,
        split: str | None = None,
        arch: str = "kosnet-kp2",
        objects: Sequence[str | int] | None = None,
        input_size: tuple[int, int] = (400, 400),
        stride: int = 8,
        uncertainty: str = "fd",
        augment: bool | AugmentConfig = True,
        seed: int = 0,
        *,
        min_visib_fract: float = 0.1,
        target_config: TargetConfig | None = None,
    ) -> None:
        if arch not in ARCH_KEYPOINTS:
            raise field_error(KosnetError, "arch", f"one of {list(ARCH_KEYPOINTS)}", arch)
        if uncertainty not in ("fd", "spike"):
            raise field_error(KosnetError, "uncertainty", "'fd' or 'spike'", uncertainty)
        try:
            W, H = (int(v) for v in input_size)
        except (TypeError, ValueError):
            raise field_error(KosnetError, "input_size", "(W, H)", input_size) from None
        self.bop = BopDataset(root, split)
        self.arch = arch
        self.input_size = (W, H)
        self.config = target_config if target_config is not None else TargetConfig(stride=stride)
        if self.config.stride != stride:
            raise field_error(KosnetError, "target_config.stride", f"{stride}", self.config.stride)
        self.out_hw = output_shape((H, W), stride)
        self.uncertainty = uncertainty
        self.augment = (
            augment if isinstance(augment, AugmentConfig) else (AugmentConfig() if augment else None)
        )
        self.seed = int(seed)
        self.min_visib_fract = float(min_visib_fract)
        ids = list(self.bop.models) if objects is None else [self.bop.models.obj_id(o) for o in objects]
        if len(set(ids)) != len(ids):
            raise field_error(KosnetError, "objects", "distinct objects", list(objects or ()))
        self.obj_ids: tuple[int, ...] = tuple(ids)
        self.objects: tuple[str, ...] = tuple(self.bop.models.names[i] for i in ids)
        if uncertainty == "fd":
            missing = [
                s for s in self.bop.scene_ids if not (self.bop.scene_dir(s) / "scene_kos.json").is_file()
            ]
            if missing:
                raise DataError(
                    f"{self.bop.scene_dir(missing[0]) / 'scene_kos.json'}: expected finite-difference labels "
                    "for uncertainty='fd', found none; render the data with 'kosnet render' or use "
                    "uncertainty='spike'",
                    field="uncertainty",
                )
        self.epoch = 0

    def __len__(self) -> int:
        return len(self.bop)

    def identity(self) -> dict[str, Any]:
        """What fixes the samples of an epoch: the data (folder, split, objects, image count) and how
        they are turned into samples (input size, labels, augmentation). A training checkpoint
        records it, and a resume that would see other samples is refused
        (:func:`kosnet.train.loop.train`)."""
        return {
            "root": str(Path(self.bop.split_dir).resolve()),
            "objects": list(self.objects),
            "images": len(self),
            "input_size": list(self.input_size),
            "uncertainty": self.uncertainty,
            "augment": None if self.augment is None else _jsonable(asdict(self.augment)),
            "min_visib_fract": self.min_visib_fract,
        }

    def set_epoch(self, epoch: int) -> None:
        """Select the epoch whose augmentations ``__getitem__`` draws (call it before each epoch)."""
        self.epoch = int(epoch)

    def rng(self, index: int) -> np.random.Generator:
        """The generator of sample ``index`` in the current epoch."""
        return np.random.default_rng(np.random.SeedSequence([self.seed, self.epoch, int(index)]))

    def record(self, index: int) -> ImageRecord:
        """The BOP record behind sample ``index``."""
        return self.bop[index]

    def input_camera(self, index: int) -> CameraIntrinsics:
        """The intrinsics of sample ``index``'s network input (letterboxed)."""
        return self.bop[index].camera.letterboxed(*self.input_size)[0]

    def _instance_targets(
        self, rec: ImageRecord, camera: CameraIntrinsics, obj_id: int, mirrored: bool = False
    ) -> list[InstanceTarget]:
        """The targets of one object's instances; ``mirrored``: as the left-right flipped input sees them
        (each pose ``M cam_from_obj M``, :mod:`kosnet.data.augment`)."""
        model = self.bop.models[obj_id]
        K = ARCH_KEYPOINTS[self.arch]
        out = []
        for inst in rec.instances:
            if inst.obj_id != obj_id:
                continue
            if inst.visib_fract is not None and inst.visib_fract < self.min_visib_fract:
                continue
            if self.uncertainty == "fd" and inst.uncertainty == "spike":
                raise DataError(
                    f"{rec.scene_dir / 'scene_kos.json'}: expected finite-difference labels for "
                    "uncertainty='fd', found spike-mode labels; use uncertainty='spike'",
                    field="uncertainty",
                )
            cam_from_obj = _MIRROR @ inst.cam_from_obj @ _MIRROR if mirrored else inst.cam_from_obj
            stds = label_stds(inst.angle_stds, self.uncertainty, obj=model, cam_from_obj=cam_from_obj)
            try:
                out.append(InstanceTarget.from_pose(cam_from_obj, camera, model, keypoint_count=K, stds=stds))
            except GeometryError as err:
                _log.debug(
                    "scene %d image %d: skipping instance %d (%s)",
                    rec.scene_id,
                    rec.im_id,
                    inst.gt_index,
                    err,
                )
        return out

    def input_view(self, index: int) -> tuple[np.ndarray, CameraIntrinsics]:
        """Sample ``index``'s network input before the colour augmentations, and its camera: the
        letterboxed image, or in the current epoch the zoom augmentation's crop when it draws one, flipped
        left to right when the flip augmentation draws it (:meth:`flipped`)."""
        image, camera, _ = self._input_view(self.bop[index], index)
        return image, camera

    def flipped(self, index: int) -> bool:
        """Whether the flip augmentation flips sample ``index`` in the current epoch: drawn with
        probability ``flip_p`` from its own generator, and never for an image that holds a labelled
        object which is not its own mirror image (:attr:`~kosnet.objects.ObjectModel.mirror_symmetric_x`)."""
        return self._flips(self.bop[index], index)

    def _input_view(self, rec: ImageRecord, index: int) -> tuple[np.ndarray, CameraIntrinsics, bool]:
        """:meth:`input_view` of ``rec`` (sample ``index``), and whether it is flipped."""
        image, camera = letterbox(rec.load_rgb(), rec.camera, self.input_size)
        if self.augment is not None and self.augment.zoom_p > 0.0:
            image, camera = self._zoom(rec, image, camera, index)
        mirrored = self._flips(rec, index)
        if mirrored:
            image, camera = np.ascontiguousarray(image[:, ::-1]), camera.mirrored()
        return image, camera, mirrored

    def _flips(self, rec: ImageRecord, index: int) -> bool:
        if self.augment is None or self.augment.flip_p <= 0.0:
            return False
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, self.epoch, int(index), 2]))
        if rng.random() >= self.augment.flip_p:
            return False
        present = {inst.obj_id for inst in rec.instances if inst.obj_id in self.obj_ids}
        return all(self.bop.models[obj_id].mirror_symmetric_x for obj_id in present)

    def _zoom(
        self, rec: ImageRecord, image: np.ndarray, camera: CameraIntrinsics, index: int
    ) -> tuple[np.ndarray, CameraIntrinsics]:
        """The zoom augmentation (:mod:`kosnet.data.augment`): a magnified crop about a random instance."""
        cfg = self.augment
        assert cfg is not None
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, self.epoch, int(index), 1]))
        if rng.random() >= cfg.zoom_p:
            return image, camera
        scale = float(rng.uniform(*cfg.zoom_range))
        jitter = rng.uniform(-cfg.zoom_jitter, cfg.zoom_jitter, 2)
        centres = []
        for inst in rec.instances:
            if inst.obj_id not in self.obj_ids or inst.cam_from_obj[2, 3] <= 0.0:
                continue
            if inst.visib_fract is not None and inst.visib_fract < self.min_visib_fract:
                continue
            centres.append(camera.project(inst.cam_from_obj[:3, 3])[0])
        if not centres:
            return image, camera
        W, H = self.input_size
        centre = centres[int(rng.integers(len(centres)))] + jitter * np.array([W, H]) / scale
        crop, crop_camera, _ = zoom_crop(image, camera, centre, scale, (W, H))
        return crop, crop_camera

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        if not 0 <= index < len(self):
            raise IndexError(index)
        rec = self.bop[index]
        image, camera, mirrored = self._input_view(rec, index)
        if self.augment is not None:
            image, _ = augment_image(image, self.rng(index), self.augment)
        blocks: dict[str, list[np.ndarray]] = {}
        for obj_id in self.obj_ids:
            insts = self._instance_targets(rec, camera, obj_id, mirrored)
            if self.arch == "dope":
                maps = dope_targets(insts, self.out_hw, self.config)
            else:
                maps = kosnet_targets(insts, self.out_hw, ARCH_KEYPOINTS[self.arch], self.config)
            for key, value in maps.items():
                blocks.setdefault(key, []).append(value)
        sample: dict[str, Any] = {
            "image": torch.from_numpy(np.ascontiguousarray(image.transpose(2, 0, 1))).float().div_(255.0)
        }
        for key, parts in blocks.items():
            sample[key] = torch.from_numpy(
                np.ascontiguousarray(np.concatenate(parts, axis=0), dtype=np.float32)
            )
        sample["weight"] = torch.tensor(1.0, dtype=torch.float32)
        return sample


def _jsonable(value: Any) -> Any:
    """Tuples as lists, as JSON (and a checkpoint's config) stores them, so identities compare equal."""
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    return value
