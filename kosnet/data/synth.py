"""Render and label one synthetic scene (the GL side of the generator).

For each of a scene's cameras: the colour image (supersampled), exact depth and instance maps, each
foreground instance's whole silhouette (rendered alone; counted on BOP's padded canvas, so that
``visib_fract`` counts the part outside the image) and visible mask, its KOS parameters and its
uncertainty label: the finite-difference information of the whole scene (background, plane,
distractors and the other instances included) and the angle spreads (``kosnet.uncertainty``), or the
constant spike. moderngl is imported here (through ``kosnet.render``), never at ``import kosnet.data``.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from kosnet.data.bop import InstanceLabel, SceneImage, projected_bbox
from kosnet.data.randomize import RandomizationRanges, SceneSpec, sample_camera, sample_scene
from kosnet.geometry.camera import CameraIntrinsics
from kosnet.geometry.kos import kos_from_pose
from kosnet.geometry.se3 import inverse
from kosnet.objects import ObjectModel
from kosnet.uncertainty import DEFAULT_SSAA

__all__ = ["SceneSettings", "scene_seeds", "render_scene_images", "padded_camera", "silhouette"]


@dataclass(frozen=True)
class SceneSettings:
    """How a scene is rendered (all of it is part of the dataset's identity).

    Attributes:
        resolution: (W, H) pixels.
        images_per_scene: cameras per scene.
        uncertainty: ``"fd"`` or ``"spike"``.
        rgb_ssaa: supersampling of the colour image (depth, instance and masks are exact point samples).
        fd_ssaa: supersampling of the finite-difference renders (``kosnet.uncertainty.DEFAULT_SSAA``).
        fd_long_side: the FD renders use the camera resized to this longer side (see ``fd_camera``).
        ranges: the randomisation ranges.
    """

    resolution: tuple[int, int]
    images_per_scene: int
    uncertainty: str = "fd"
    rgb_ssaa: int = 2
    fd_ssaa: int = DEFAULT_SSAA
    fd_long_side: int = 128
    ranges: RandomizationRanges = RandomizationRanges()


def scene_seeds(
    seed: int, scene_id: int, images: int
) -> tuple[np.random.SeedSequence, list[np.random.SeedSequence]]:
    """The scene's random streams: one for the arrangement, one per camera (independent of the others).

    Derived from ``SeedSequence([seed, scene_id])`` only, so a scene is the same whichever shard,
    worker or run renders it, and image k of a scene does not depend on how many images follow it.
    """
    root = np.random.SeedSequence([int(seed), int(scene_id)])
    arrangement, cameras = root.spawn(2)
    return arrangement, cameras.spawn(int(images))


def _render_scene_in_camera(spec: SceneSpec, cam_from_world: np.ndarray, background: Any) -> Any:
    from kosnet.render import DirectionalLight, Scene, SceneObject

    objs = [
        SceneObject(p.model, cam_from_world @ p.world_from_obj, material=p.material) for p in spec.objects
    ]
    R = cam_from_world[:3, :3]
    lights = [DirectionalLight(direction=tuple(R @ d), color=c, intensity=i) for d, c, i in spec.lights_world]
    return Scene(objs, background=background, lights=lights, ambient=spec.ambient)


def padded_camera(camera: CameraIntrinsics) -> CameraIntrinsics:
    """BOP's canvas for ``px_count_all``: the image grown by its size on every side (3W x 3H).

    The principal point moves by (W, H), a whole number of pixels, so pixel (u, v) of the image is pixel
    (u + W, v + H) of the canvas, with its centre on the same ray: the two sample the same pixel grid.
    """
    W, H = camera.width, camera.height
    return CameraIntrinsics(camera.fx, camera.fy, camera.cx + W, camera.cy + H, 3 * W, 3 * H)


def silhouette(renderer: Any, alone: Any) -> tuple[np.ndarray, int]:
    """The whole silhouette of an object rendered alone: its in-image mask and its ``px_count_all``.

    As bop_toolkit's ``calc_gt_info.py``, the pixel count covers the silhouette on the padded canvas of
    :func:`padded_camera`, the part outside the image included, so that ``visib_fract`` of an object cut
    by the border is its visible share of the whole silhouette. The in-image pixels are those of the mask
    (the same point samples as the scene's instance map); the canvas render adds the pixels outside the
    image. It is skipped when the projected mesh stays a pixel inside the image (then nothing lies outside).
    A silhouette larger than the canvas (an object very close to the camera) is counted as far as it goes.

    Args:
        renderer: a ``kosnet.render.Renderer`` of the image's camera.
        alone: a ``kosnet.render.Scene`` holding only the object (index 0).

    Returns:
        (mask, px_count_all): (H, W) bool, and the pixel count (>= ``mask.sum()``).
    """
    from kosnet.render import Renderer

    mask = renderer.render(alone, ssaa=1).instance == 0
    n_in = int(np.count_nonzero(mask))
    camera = renderer.camera
    W, H = camera.width, camera.height
    obj = alone.objects[0]
    vertices = np.asarray(obj.mesh.vertices, dtype=np.float64)
    pose = obj.cam_from_obj
    z = vertices @ pose[2, :3] + pose[2, 3]
    x, y, w, h = projected_bbox(vertices, pose, camera)
    # The box bounds the silhouette only when the whole mesh is in front of the camera; one pixel of
    # margin absorbs the rasteriser's rounding at the box's edge.
    if np.all(z > 1e-9) and x >= 1 and y >= 1 and x + w <= W - 1 and y + h <= H - 1:
        return mask, n_in
    big = Renderer(padded_camera(camera)).render(alone, ssaa=1).instance == 0
    big[H : 2 * H, W : 2 * W] = False
    return mask, n_in + int(np.count_nonzero(big))


def _label(
    mode: str,
    scene: Any,
    index: int,
    obj: ObjectModel,
    pose: np.ndarray,
    fd_renderer: Any,
    visible: bool,
    settings: SceneSettings,
) -> tuple[np.ndarray | None, dict[str, Any]]:
    from kosnet.uncertainty import NoInformationWarning, angle_stds, pose_information, spike_stds

    if mode == "spike":
        return None, spike_stds(obj, pose)
    if visible:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", NoInformationWarning)  # hidden instances are expected
            info = pose_information(fd_renderer, scene, index, ssaa=settings.fd_ssaa)
    else:
        info = np.zeros((6, 6))
    return info, angle_stds(info, pose, fd_renderer.camera, obj)


def render_scene_images(
    objects: Sequence[ObjectModel], settings: SceneSettings, seed: int, scene_id: int, backgrounds: Any = None
) -> list[SceneImage]:
    """Sample scene ``scene_id`` and render its images with labels.

    Args:
        objects: the foreground objects; object ``i`` has obj_id ``i + 1``.
        settings: resolution, cameras, label mode, supersampling and ranges.
        seed: the dataset seed.
        scene_id: the scene id.
        backgrounds: an ``ImageFolderBackgrounds`` or None for procedural backgrounds.

    Returns:
        The scene's :class:`SceneImage` list (im_ids 0 .. images_per_scene - 1).
    """
    from kosnet.render import Renderer, Scene, SceneObject, procedural_background
    from kosnet.uncertainty import fd_camera

    W, H = settings.resolution
    arrangement, camera_seeds = scene_seeds(seed, scene_id, settings.images_per_scene)
    spec = sample_scene(np.random.default_rng(arrangement), tuple(objects), settings.ranges, width=W)
    images = []
    for im_id, cam_seed in enumerate(camera_seeds):
        rng = np.random.default_rng(cam_seed)
        camera, world_from_cam = sample_camera(rng, spec, settings.ranges, W, H)
        if backgrounds is not None:
            background = backgrounds.sample(rng, W, H)
        else:
            background = procedural_background(rng, W, H)
        cam_from_world = inverse(world_from_cam)
        scene = _render_scene_in_camera(spec, cam_from_world, background)
        renderer = Renderer(camera, ssaa=settings.rgb_ssaa)
        result = renderer.render(scene)
        fd_renderer, fd_scene = None, scene
        if settings.uncertainty == "fd":
            fd_cam = fd_camera(camera, settings.fd_long_side)
            fd_renderer = Renderer(fd_cam)
            if (fd_cam.width, fd_cam.height) != (W, H):
                # Resized here (as the renderer would) so that the FD code can crop it to the target.
                small = cv2.resize(background, (fd_cam.width, fd_cam.height), interpolation=cv2.INTER_AREA)
                fd_scene = Scene(
                    list(scene.objects), background=small, lights=scene.lights, ambient=scene.ambient
                )
        instances = []
        for j in spec.foreground:
            placed = spec.objects[j]
            obj = placed.model
            pose = scene.objects[j].cam_from_obj
            alone = Scene([SceneObject(obj, pose, material=placed.material)], background=(0.0, 0.0, 0.0))
            mask, px_count_all = silhouette(renderer, alone)
            visib = result.instance == j
            info, stds = _label(
                settings.uncertainty, fd_scene, j, obj, pose, fd_renderer, bool(visib.any()), settings
            )
            instances.append(
                InstanceLabel(
                    obj_id=placed.object_index + 1,
                    cam_from_obj=np.asarray(pose, dtype=np.float64),
                    mask=mask,
                    mask_visib=visib,
                    bbox_obj=projected_bbox(np.asarray(obj.mesh.vertices), pose, camera),
                    px_count_all=px_count_all,
                    kos=kos_from_pose(pose, camera, obj),
                    information=info,
                    angle_stds=_plain_stds(stds),
                    uncertainty=settings.uncertainty,
                )
            )
        images.append(SceneImage(im_id, result.rgb, camera, world_from_cam, instances, depth_m=result.depth))
    return images


def _plain_stds(stds: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in stds.items():
        out[key] = _plain_stds(value) if isinstance(value, dict) else float(value)
        if not isinstance(value, dict) and not math.isfinite(out[key]):
            raise ValueError(f"angle_stds.{key}: expected a finite spread, found {value}")
    return out


def nominal_camera(settings: SceneSettings) -> CameraIntrinsics:
    """The centre of the intrinsics ranges (BOP's dataset-level ``camera.json``)."""
    W, H = settings.resolution
    f = 0.5 * sum(settings.ranges.focal_ratio) * W
    return CameraIntrinsics(f, f, (W - 1) / 2.0, (H - 1) / 2.0, W, H)
