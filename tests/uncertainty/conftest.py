"""Shared set-up of the finite-difference tests: one renderer, the reference poses and scenes."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh

from kosnet.objects import load_object
from kosnet.uncertainty import orbit_pose, reference_camera

CAMERA = reference_camera()  # 128 x 128, f = 153.6 px: the reference size of the defaults
MUG = load_object("mug")
CAN = load_object("can")
GREY = (0.45, 0.5, 0.55)
CONTRAST = (0.1, 0.5, 0.8)

# The mug half a metre away, seen from 20 deg above: handle beside the body (pointing right and a
# little away from the camera), and the same mug turned so that the handle is behind its body.
MUG_VISIBLE = orbit_pose(math.radians(30.0), math.radians(20.0), 0.5)
MUG_HIDDEN = orbit_pose(math.radians(270.0), math.radians(20.0), 0.5)


@pytest.fixture(scope="session")
def renderer():
    from kosnet.render import Renderer

    return Renderer(CAMERA)


def scene(*objects, background=GREY, **kwargs):
    """A Scene of (model, cam_from_obj[, color]) tuples."""
    from kosnet.render import Scene, SceneObject

    return Scene(
        [SceneObject(o[0], o[1], color=o[2] if len(o) > 2 else None) for o in objects],
        background=background,
        **kwargs,
    )


def handle_occluder(cam_from_mug: np.ndarray, depth_m: float = 0.33, margin_px: float = 1.5):
    """A thin box between the camera and the mug's handle, covering the handle's image and little else.

    Returns:
        (trimesh box, cam_from_box).
    """
    v = MUG.mesh.vertices
    handle = v[v[:, 1] > 0.041]  # the handle's vertices (the body's radius is 4 cm)
    uv = CAMERA.project((cam_from_mug[:3, :3] @ handle.T).T + cam_from_mug[:3, 3])
    lo, hi = uv.min(axis=0) - margin_px, uv.max(axis=0) + margin_px

    def back(u, w):
        return np.array(
            [(u - CAMERA.cx) / CAMERA.fx * depth_m, (w - CAMERA.cy) / CAMERA.fy * depth_m, depth_m]
        )

    p0, p1 = back(*lo), back(*hi)
    box = trimesh.creation.box(extents=(p1[0] - p0[0], p1[1] - p0[1], 0.01))
    pose = np.eye(4)
    pose[:3, 3] = (p0 + p1) / 2.0
    return box, pose
