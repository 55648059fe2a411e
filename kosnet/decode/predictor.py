"""Run a trained network on images: weights -> model -> belief maps -> kos-detections/1 documents.

The one place that `kosnet predict`, `kosnet eval`, `kosnet demo` and the examples go through, so that
they all letterbox, normalise and decode the same way as training did.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from kosnet.decode.dope import DopeDetection, decode_dope
from kosnet.decode.kos import DecodeConfig, decode_kosnet, gaussian_pose, to_original_camera
from kosnet.decode.refine import EdgeRefineConfig, EdgeRefinement, image_gradients, refine_distance
from kosnet.decode.zoom import (
    ZoomConfig,
    crop_to_original,
    image_mirror,
    look_scales,
    mirror_histograms,
    pool_detections,
    roll_histograms,
)
from kosnet.errors import DataError, KosnetError, RenderError, WeightsError, field_error
from kosnet.geometry import CameraIntrinsics, gaussian_histogram, kos_from_pose
from kosnet.geometry.bins import circular_bins, elevation_bins
from kosnet.model.shipped import SHIPPED_WEIGHTS, resolve_weights
from kosnet.objects import ObjectModel, load_object
from kosnet.schema import Detection, View

_log = logging.getLogger(__name__)

__all__ = [
    "SHIPPED_WEIGHTS",
    "Prediction",
    "Look",
    "Predictor",
    "resolve_weights",
    "validate_image",
    "dope_as_detection",
    "fd_covariance",
]

DOPE_NOMINAL_STD_RAD = math.radians(3.0)


def validate_image(image: object, camera: CameraIntrinsics | None = None, field: str = "image") -> np.ndarray:
    """Check an RGB image: (H, W, 3) uint8 (an alpha channel is dropped); its size must match ``camera``."""
    if not isinstance(image, np.ndarray):
        raise field_error(DataError, field, "an (H, W, 3) uint8 array", type(image).__name__)
    if image.dtype != np.uint8:
        raise field_error(DataError, field, "dtype uint8 (0..255)", image.dtype)
    if image.ndim != 3 or image.shape[2] not in (3, 4):
        raise field_error(DataError, field, "shape (H, W, 3) RGB", image.shape)
    if image.shape[0] < 8 or image.shape[1] < 8:
        raise field_error(DataError, field, "at least 8x8 pixels", image.shape[:2])
    if camera is not None and (image.shape[1], image.shape[0]) != (camera.width, camera.height):
        raise field_error(
            DataError,
            field,
            f"{camera.width}x{camera.height} (the camera's size)",
            f"{image.shape[1]}x{image.shape[0]}",
        )
    return np.ascontiguousarray(image[..., :3])


def dope_as_detection(
    d: DopeDetection, camera: CameraIntrinsics, obj: ObjectModel, bins: tuple[int, int, int]
) -> Detection:
    """A DOPE pose written as a kos-detections/1 detection.

    DOPE outputs a point estimate only. Its histograms are nominal Gaussians of 3 deg around the PnP
    pose's angles (the paper's spike width), and the centre covariance is the PnP reprojection error;
    the distribution is therefore not a learned uncertainty, and the docs say so.
    """
    kos = kos_from_pose(d.cam_from_object, camera, obj)
    std = DOPE_NOMINAL_STD_RAD
    px_var = max(d.reprojection_error_px, 1.0) ** 2
    det = Detection(
        object=obj.name,
        score=float(np.clip(d.score, 0.0, 1.0)),
        center_px=kos.center_px,
        center_cov_px2=np.eye(2) * px_var,
        radius_px=float(kos.radius_px),
        radius_std_px=max(1.0, 0.05 * float(kos.radius_px)),
        elevation_hist=gaussian_histogram(elevation_bins(bins[0]), kos.elevation, std) + 1e-6,
        azimuth_hist=gaussian_histogram(circular_bins(bins[1]), kos.azimuth, std) + 1e-6,
        inplane_x_hist=gaussian_histogram(circular_bins(bins[2]), kos.inplane_x, std) + 1e-6,
        north_px=kos.north_px,
        north_cov_px2=np.eye(2) * px_var,
    )
    T, C = gaussian_pose(det, camera, obj, at=d.cam_from_object)  # the covariance at the PnP pose
    return replace(det, cam_from_object=T, pose_covariance=C)


@dataclass(frozen=True)
class Look:
    """One second look at a detection (:meth:`Predictor.second_looks`).

    Attributes:
        zoom: its magnification relative to the network input.
        crop: the (H, W, 3) uint8 crop the network saw.
        crop_camera: the crop's intrinsics.
        crop_from_image: (2, 3) map from image pixels to crop pixels.
        detection: what the network found in the crop, in ``crop_camera`` (no pose).
        mirrored: the crop was cut from the image flipped left to right (``ZoomConfig.mirror``);
            ``crop_from_image`` includes the flip, and ``detection``'s angles are the mirror image's.
        roll_deg: the crop's camera was rolled by this angle about its optical axis
            (``ZoomConfig.rolls``); ``crop_from_image`` includes the turn, and ``detection``'s in-plane
            angle is the rolled camera's.
    """

    zoom: float
    crop: np.ndarray
    crop_camera: CameraIntrinsics
    crop_from_image: np.ndarray
    detection: Detection
    mirrored: bool = False
    roll_deg: float = 0.0

    @property
    def in_image(self) -> Detection:
        """The detection mapped back to the image's camera (:func:`kosnet.decode.zoom.crop_to_original`;
        a mirrored look's histograms through :func:`kosnet.decode.zoom.mirror_histograms`, a rolled
        look's through :func:`kosnet.decode.zoom.roll_histograms`)."""
        det = crop_to_original(self.detection, self.crop_from_image)
        if self.roll_deg:
            det = roll_histograms(det, self.roll_deg)
        return mirror_histograms(det) if self.mirrored else det


@dataclass(frozen=True)
class Prediction:
    """One image's network output: the kos-detections/1 view plus the raw maps (network-input frame).

    Attributes:
        view: the detections in the original image's camera.
        maps: head -> (C, h, w) float32 belief maps of the letterboxed input.
        input_camera: intrinsics of the letterboxed network input; ``scale``/``pad`` map it back.
        scale: the letterbox's nominal scale (``CameraIntrinsics.letterboxed``); the exact per-axis
            scales of the whole-pixel resize are ``input_camera.fx / view.camera.fx`` and the same in y.
        pad: the offset of the resized image in the network input, pixels.
    """

    view: View
    maps: dict[str, np.ndarray]
    input_camera: CameraIntrinsics
    scale: float
    pad: tuple[int, int]


def _sidecar_decode_config(meta: dict, stride: int, path: Path) -> DecodeConfig:
    """The default :class:`DecodeConfig` with the sidecar's ``decode`` settings applied.

    Raises:
        WeightsError: naming ``decode.<key>`` for an unknown setting or a value of the wrong type.
    """
    settings = meta.get("decode") or {}
    if not isinstance(settings, dict):
        raise field_error(WeightsError, "decode", "an object of DecodeConfig settings", settings)
    defaults = DecodeConfig()
    names = sorted(f.name for f in fields(DecodeConfig) if f.name != "stride")
    clean: dict[str, Any] = {}
    for key, value in settings.items():
        if key not in names:
            raise field_error(WeightsError, f"decode.{key}", f"one of {names}", key)
        default = getattr(defaults, key)
        if isinstance(default, bool):
            ok = isinstance(value, bool)
        else:
            ok = (
                isinstance(value, (int, float))
                and not isinstance(value, bool)
                and math.isfinite(value)
                and value >= 0
            )
        if not ok:
            raise field_error(WeightsError, f"decode.{key}", f"a value like {default!r} ({path})", value)
        clean[key] = type(default)(value)
    try:
        return DecodeConfig(stride=stride, **clean)
    except KosnetError as exc:
        raise WeightsError(f"{exc} ({path})", field=exc.field) from None


def _sidecar_settings(meta: dict, entry: str, cls: type, path: Path) -> Any:
    """The sidecar's ``entry`` (an object of ``cls``'s fields) as a ``cls``; its defaults when absent.

    Raises:
        WeightsError: naming ``<entry>.<key>`` for an unknown setting or a bad value.
    """
    settings = meta.get(entry) or {}
    if not isinstance(settings, dict):
        raise field_error(WeightsError, entry, f"an object of {cls.__name__} settings", settings)
    names = sorted(f.name for f in fields(cls))
    for key in settings:
        if key not in names:
            raise field_error(WeightsError, f"{entry}.{key}", f"one of {names} ({path})", key)
    try:
        return cls(**settings)
    except KosnetError as exc:
        raise WeightsError(f"{exc} ({path})", field=exc.field) from None


class Predictor:
    """A loaded network ready to run on images.

    Args:
        weights: a shipped name (``kosnet-small``, ``kosnet-kp7-small``, ``dope-small``) or a
            ``.safetensors`` path (its ``.json`` sidecar beside it). The sha256 is checked before loading.
        precision: ``"fp32"`` (default) or ``"bf16"`` (autocast; faster for large inputs and batches on CPUs
            with AMX/AVX-512, no faster for one 128x128 image). The model runs channels_last, which is
            about 6x faster than NCHW on these CPUs for batch 1 (``benchmarks/bench_model.py``), with
            its batch norms folded into the convolutions (:func:`kosnet.model.fold_batchnorm`:
            the same outputs, about 15% faster).
        decode: decoder thresholds. None: the defaults, updated with the sidecar's ``decode`` entry
            when it has one (settings fitted to that network on validation data, such as the
            ``hist_floor`` that calibrates its histograms; docs/results.md).
        zoom: second looks at each KOSNet detection through magnified crops
            (:mod:`kosnet.decode.zoom`). None: the sidecar's ``zoom`` entry, else none.
        edge_refine: refine each KOSNet detection's distance by fitting its rendered silhouette to the
            image's edges (:mod:`kosnet.decode.refine`; needs the renderer). None: the sidecar's
            ``edge_refine`` entry, else off.
    """

    def __init__(
        self,
        weights: str | Path = "kosnet-small",
        *,
        precision: str = "fp32",
        decode: DecodeConfig | None = None,
        zoom: ZoomConfig | None = None,
        edge_refine: EdgeRefineConfig | None = None,
    ) -> None:
        import torch

        from kosnet.model.fold import fold_batchnorm
        from kosnet.model.weights import load_weights

        if precision not in ("bf16", "fp32"):
            raise field_error(WeightsError, "precision", "'bf16' or 'fp32'", precision)
        if precision == "bf16":
            from kosnet.model.precision import resolve_precision

            resolve_precision(precision, "cpu")  # warns where bf16 is only emulated (far slower)
        self.path = resolve_weights(weights)
        self.weights_name = str(weights)
        self.model, self.meta = load_weights(self.path)
        self.model = fold_batchnorm(self.model.eval()).to(memory_format=torch.channels_last)
        self.arch = str(self.meta["arch"])
        self.objects = [load_object(n) for n in self.meta["objects"]]
        self.input_size = tuple(int(v) for v in self.meta["input_size"])
        # DOPE has no angle heads (its sidecar says bins {}); its nominal histograms use the default bins.
        b = self.meta.get("bins") or {"elevation": 36, "azimuth": 72, "inplane_x": 72}
        self.bins = (int(b["elevation"]), int(b["azimuth"]), int(b["inplane_x"]))
        self.precision = precision
        self.decode_config = decode or _sidecar_decode_config(
            self.meta, int(getattr(self.model, "stride", 8)), self.path
        )
        self.zoom_config = (
            zoom if zoom is not None else _sidecar_settings(self.meta, "zoom", ZoomConfig, self.path)
        )
        self.edge_refine = (
            edge_refine
            if edge_refine is not None
            else _sidecar_settings(self.meta, "edge_refine", EdgeRefineConfig, self.path)
        )
        self._renderers: dict[tuple, Any] = {}
        self._torch = torch

    def object_model(self, name: str) -> ObjectModel:
        """The model of one of the network's objects."""
        for obj in self.objects:
            if obj.name == name:
                return obj
        raise field_error(
            WeightsError, "object", f"one of {[o.name for o in self.objects]} (this network's objects)", name
        )

    def run_maps(self, images: Sequence[np.ndarray]) -> list[dict[str, np.ndarray]]:
        """Forward letterboxed (H, W, 3) uint8 images through the network -> per-image head maps."""
        torch = self._torch
        x = torch.from_numpy(np.stack(images)).permute(0, 3, 1, 2).float().div_(255.0)
        with torch.inference_mode():
            if self.precision == "bf16":
                with torch.autocast("cpu", dtype=torch.bfloat16):
                    out = self.model(x)
            else:
                out = self.model(x)
        heads = [h for h in out if h != "stages"]
        return [{h: out[h][i].float().numpy() for h in heads} for i in range(len(images))]

    def predict(
        self,
        image: np.ndarray,
        camera: CameraIntrinsics,
        *,
        world_from_camera: np.ndarray | None = None,
        objects: Sequence[str] | None = None,
    ) -> Prediction:
        """Detect this network's objects in one image.

        Args:
            image: (H, W, 3) uint8 RGB of the camera's size.
            camera: its intrinsics.
            world_from_camera: the camera's pose (identity by default), copied into the view.
            objects: keep only these object names (all by default).
        """
        from kosnet.data.dataset import letterbox

        image = validate_image(image, camera)
        if isinstance(objects, str):  # one name, not its letters
            objects = (objects,)
        if objects is not None:
            for name in objects:
                self.object_model(name)
        boxed, boxed_cam = letterbox(image, camera, self.input_size)
        _, scale, pad = camera.letterboxed(*self.input_size)
        axis_scales = (boxed_cam.fx / camera.fx, boxed_cam.fy / camera.fy)  # exact: whole-pixel resize
        maps = self.run_maps([boxed])[0]
        detections: list[Detection] = []
        if self.arch == "dope":
            for d in decode_dope(maps, self.objects, boxed_cam, stride=self.decode_config.stride):
                obj = self.object_model(d.object)
                try:
                    det = dope_as_detection(d, boxed_cam, obj, self.bins)
                except Exception:  # noqa: BLE001 - an impossible PnP pose is not a detection
                    continue
                detections.append(to_original_camera(det, axis_scales, pad, camera))  # keeps the PnP pose
        else:
            for det in decode_kosnet(maps, self.objects, boxed_cam, self.decode_config, only=objects):
                obj = self.object_model(det.object)
                north_arm = self.decode_config.use_north_arm
                detections.append(
                    to_original_camera(det, axis_scales, pad, camera, obj, north_arm=north_arm)
                )
        if objects is not None:
            detections = [d for d in detections if d.object in set(objects)]
        if self.zoom_config.enabled and self.arch != "dope":
            detections = self._second_looks(image, camera, detections)
        if self.edge_refine.enabled and self.arch != "dope":
            gradients = image_gradients(image, self.edge_refine.blur_sigma_px)
            detections = [self.refine(image, camera, d, gradients).detection for d in detections]
        view = View(
            camera=camera,
            world_from_camera=np.eye(4)
            if world_from_camera is None
            else np.asarray(world_from_camera, dtype=np.float64),
            detections=tuple(detections),
        )
        return Prediction(view, maps, boxed_cam, scale, pad)

    def refine(
        self,
        image: np.ndarray,
        camera: CameraIntrinsics,
        det: Detection,
        gradients: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> EdgeRefinement:
        """One detection's edge refinement (``edge_refine``, :func:`kosnet.decode.refine.refine_distance`);
        a detection without a pose comes back unchanged (scale 1, no scores). ``gradients``
        (:func:`kosnet.decode.refine.image_gradients` of the image) are shared by its detections."""
        if det.cam_from_object is None:
            return EdgeRefinement(det, 1.0, self.edge_refine.scales, None)
        try:
            return refine_distance(
                image,
                camera,
                det,
                self.object_model(det.object),
                self.edge_refine,
                self.render_depth,
                gradients,
            )
        except RenderError as err:
            # No renderer here (no EGL, say): keep the network's distances, once said, from now on.
            _log.warning("edge refinement turned off: the renderer is unavailable (%s)", err)
            self.edge_refine = replace(self.edge_refine, enabled=False)
            return EdgeRefinement(det, 1.0, self.edge_refine.scales, None)

    def render_depth(
        self, obj: ObjectModel, cam_from_obj: np.ndarray, camera: CameraIntrinsics
    ) -> np.ndarray:
        """The (H, W) depth image (metres, 0 off the object) of ``obj`` alone at ``cam_from_obj``, as the
        edge refinement renders it (:func:`kosnet.decode.refine.silhouette_outline`). The renderers of
        the last four cameras are kept.

        Raises:
            RenderError: no EGL context (the renderer is unavailable).
        """
        from kosnet.render import Renderer, Scene, SceneObject

        key = (camera.fx, camera.fy, camera.cx, camera.cy, camera.width, camera.height)
        renderer = self._renderers.pop(key, None) or Renderer(camera)
        self._renderers[key] = renderer  # the most recent last
        while len(self._renderers) > 4:
            self._renderers.pop(next(iter(self._renderers))).release()
        scene = Scene(objects=[SceneObject(obj, cam_from_obj, color=obj.color)], background=(0.0, 0.0, 0.0))
        return renderer.render(scene, ssaa=1).depth

    def second_looks(
        self, image: np.ndarray, camera: CameraIntrinsics, detections: Sequence[Detection]
    ) -> list[list[Look]]:
        """Each detection's extra looks (``zoom``): the network run on magnified crops around it.

        All crops of an image run as one batch. In each crop, the detection of the same object nearest
        the crop's centre (within half its radius, at least ``gate_cells``) is the look; a crop that
        shows none gives no look. With ``zoom_config.mirror``, crops of the image flipped left to right
        follow, at the first look's scale and then at each magnification, for the objects that are
        mirror-symmetric (``ObjectModel.mirror_symmetric_x``). With ``zoom_config.rolls``, crops whose
        camera is rolled by each angle follow, at the first look's scale and then at each magnification.

        Args:
            image: the (H, W, 3) uint8 image the detections came from.
            camera: its intrinsics.
            detections: detections in that camera (``predict``'s first look).

        Returns:
            One list of :class:`Look` per detection, in ``zoom_config.zooms`` order (empty when the
            detection is already too large to magnify, or the looks are off).
        """
        from kosnet.data.crop import zoom_crop

        cfg, size = self.zoom_config, self.input_size
        scale = camera.letterboxed(*size)[1]
        if cfg.mirror:
            flip = image_mirror(camera.width)
            flipped, flipped_camera = np.ascontiguousarray(image[:, ::-1]), camera.mirrored()
        jobs: list[tuple[int, float, np.ndarray, CameraIntrinsics, np.ndarray, bool, float]] = []
        for i, det in enumerate(detections):
            zooms = look_scales(det.radius_px * scale, cfg)
            for z in zooms:
                crop, crop_camera, A = zoom_crop(image, camera, det.center_px, scale * z, size)
                jobs.append((i, z, crop, crop_camera, A, False, 0.0))
            if cfg.mirror and self.object_model(det.object).mirror_symmetric_x:
                center = flip[:, :2] @ det.center_px + flip[:, 2]
                for z in (1.0, *zooms):
                    crop, crop_camera, A = zoom_crop(flipped, flipped_camera, center, scale * z, size)
                    # crop_from_image = crop_from_flipped o flipped_from_image
                    A = np.column_stack([A[:, :2] @ flip[:, :2], A[:, :2] @ flip[:, 2] + A[:, 2]])
                    jobs.append((i, z, crop, crop_camera, A, True, 0.0))
            for z in (1.0, *zooms):
                for roll in cfg.rolls:
                    crop, crop_camera, A = zoom_crop(image, camera, det.center_px, scale * z, size, roll)
                    jobs.append((i, z, crop, crop_camera, A, False, roll))
        looks: list[list[Look]] = [[] for _ in detections]
        if not jobs:
            return looks
        crops = [job[2] for job in jobs]
        maps = [m for b in range(0, len(crops), 16) for m in self.run_maps(crops[b : b + 16])]
        middle = (np.array(size, dtype=np.float64) - 1.0) / 2.0
        gate_px = cfg.gate_cells * self.decode_config.stride
        for (i, z, crop, crop_camera, A, mirrored, roll), m in zip(jobs, maps, strict=True):
            name = detections[i].object
            found = decode_kosnet(  # only the object nearest the crop's middle is decoded
                m, self.objects, crop_camera, self.decode_config,
                with_pose=False, only=(name,), nearest_px=middle,
            )
            if not found:
                continue
            (best,) = found
            if float(np.linalg.norm(best.center_px - middle)) <= max(0.5 * best.radius_px, gate_px):
                looks[i].append(Look(z, crop, crop_camera, A, best, mirrored, roll))
        return looks

    def _second_looks(
        self, image: np.ndarray, camera: CameraIntrinsics, detections: list[Detection]
    ) -> list[Detection]:
        """Each detection pooled with its :meth:`second_looks`; one without looks is returned unchanged."""
        out = []
        for det, seen in zip(detections, self.second_looks(image, camera, detections), strict=True):
            if not seen:
                out.append(det)
                continue
            pooled = pool_detections([det, *(look.in_image for look in seen)], self.zoom_config.hist_power)
            try:
                T, C = gaussian_pose(
                    pooled, camera, self.object_model(det.object), north_arm=self.decode_config.use_north_arm
                )
            except KosnetError:
                out.append(det)  # the pooled pose is impossible (inside the sphere): keep the first look
                continue
            out.append(replace(pooled, cam_from_object=T, pose_covariance=C))
        return out


def fd_covariance(view: View, image: np.ndarray, objects: dict[str, ObjectModel]) -> View:
    """Replace each detection's Gaussian pose covariance with the paper's finite-difference one.

    The object is rendered at the detection's MAP pose over the observed image (the image is the
    background, so camouflage against the real scene counts), and its information matrix comes from
    :func:`kosnet.uncertainty.pose_information`; the covariance is
    :func:`kosnet.uncertainty.pose_covariance` of it (the declared symmetry is applied, and a weak prior
    keeps it finite). Other objects in the scene are not modelled, so occlusion by them is not seen.
    """
    from kosnet.render import Renderer, Scene, SceneObject
    from kosnet.uncertainty import pose_covariance, pose_information

    image = validate_image(image, view.camera)
    renderer = Renderer(view.camera)
    out = []
    for det in view.detections:
        obj = objects.get(det.object)
        if obj is None or det.cam_from_object is None:
            out.append(det)
            continue
        scene = Scene(objects=[SceneObject(obj, det.cam_from_object, color=obj.color)], background=image)
        info = pose_information(renderer, scene, 0)
        out.append(replace(det, pose_covariance=pose_covariance(info, obj)))
    return replace(view, detections=tuple(out))
