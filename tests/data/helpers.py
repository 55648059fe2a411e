"""Helpers of the data tests: tiny BOP datasets written without a renderer."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from kosnet.data.bop import InstanceLabel, SceneImage, projected_bbox, write_scene
from kosnet.data.bop_models import write_models
from kosnet.geometry import CameraIntrinsics, kos_from_pose
from kosnet.objects import load_object
from tests.helpers import look_at_pose


def disc_mask(camera: CameraIntrinsics, center_px: np.ndarray, radius_px: float) -> np.ndarray:
    """An (H, W) bool disc, a stand-in for a rendered silhouette."""
    ys, xs = np.mgrid[0 : camera.height, 0 : camera.width]
    return (xs - center_px[0]) ** 2 + (ys - center_px[1]) ** 2 <= radius_px**2


def fake_stds(value_deg: float = 4.0) -> dict:
    v = math.radians(value_deg)
    four = {"azimuth": v, "elevation": v, "inplane_x": v, "inplane_z": v}
    return {**four, "raw": dict(four)}


def write_fake_dataset(
    root: Path,
    objects=("mug", "plate"),
    scenes: int = 2,
    images: int = 2,
    size: tuple[int, int] = (96, 64),
    split: str = "train",
    labels: bool = True,
) -> dict:
    """A BOP dataset with one instance of each object per image, disc masks and (optionally) KOS labels.

    Returns:
        {"models": [ObjectModel], "poses": {(scene, im): [cam_from_obj]}, "cameras": {(scene, im): camera}}
    """
    W, H = size
    models = [load_object(n) for n in objects]
    write_models(root, models)
    rng = np.random.default_rng(0)
    poses, cams = {}, {}
    for s in range(scenes):
        imgs = []
        for im in range(images):
            cam = CameraIntrinsics(80.0 + 5 * im, 80.0 + 5 * im, (W - 1) / 2 + 1.5, (H - 1) / 2 - 0.5, W, H)
            rgb = rng.integers(0, 255, size=(H, W, 3), dtype=np.uint8)
            depth = np.full((H, W), 0.8, dtype=np.float32)
            insts, plist = [], []
            for j, obj in enumerate(models):
                v = rng.normal(size=3)
                T = look_at_pose(v, rng.uniform(0.6, 0.9), roll_rad=rng.uniform(0, 2 * math.pi))
                T[0, 3] += (j - 0.5) * 0.12
                kos = kos_from_pose(T, cam, obj)
                mask = disc_mask(cam, kos.center_px, kos.radius_px * 0.7)
                visib = mask & ~disc_mask(cam, kos.center_px + [kos.radius_px * 0.5, 0], kos.radius_px * 0.3)
                insts.append(
                    InstanceLabel(
                        obj_id=j + 1,
                        cam_from_obj=T,
                        mask=mask,
                        mask_visib=visib,
                        bbox_obj=projected_bbox(obj.mesh.vertices, T, cam),
                        kos=kos if labels else None,
                        information=np.eye(6) * (j + 1) if labels else None,
                        angle_stds=fake_stds() if labels else None,
                        uncertainty="fd",
                    )
                )
                plist.append(T)
            world_from_cam = np.eye(4)
            world_from_cam[:3, 3] = [0.1 * im, 0.0, -0.2 * s]
            imgs.append(SceneImage(im, rgb, cam, world_from_cam, insts, depth_m=depth))
            poses[(s, im)] = plist
            cams[(s, im)] = cam
        write_scene(root / split / f"{s:06d}", imgs)
    return {"models": models, "poses": poses, "cameras": cams}
