"""Poses and detections for the factor tests: random ones and the KOS singularities."""

from __future__ import annotations

import math

import numpy as np

from fusion.likelihood import DetectionInput
from fusion.simulate import DEFAULT_CAMERA, look_at, random_rotation, simulate_view
from kosnet.geometry.se3 import exp_se3, inverse
from kosnet.schema import parse_views


def cam_from_obj_looking_from(viewpoint_obj, distance=0.6, roll=0.3, offset_px=(20.0, -15.0)):
    """cam_from_obj with the camera at ``distance * viewpoint`` (object frame), rolled, off-centre."""
    v = np.asarray(viewpoint_obj, dtype=np.float64)
    v = v / np.linalg.norm(v)
    obj_from_cam = look_at(
        distance * v, np.zeros(3), up=(0.3, 0.2, 1.0) if abs(v[2]) < 0.95 else (1.0, 0.2, 0.0)
    )
    obj_from_cam = obj_from_cam @ exp_se3(np.array([0.0, 0.0, roll, 0.0, 0.0, 0.0]))
    C = inverse(obj_from_cam)
    C[:2, 3] += np.asarray(offset_px) / DEFAULT_CAMERA.fx * C[2, 3]
    return C


def singular_cam_from_objs():
    """Poses at the KOS singularities: poles, the x-axis on the ray, azimuth wrap-around."""
    eps = 1e-7
    return {
        "north_pole": cam_from_obj_looking_from([eps, 0.0, 1.0]),
        "south_pole": cam_from_obj_looking_from([0.0, eps, -1.0]),
        "near_pole": cam_from_obj_looking_from([math.sin(0.02), 0.0, math.cos(0.02)]),
        "x_on_ray": cam_from_obj_looking_from([1.0, eps, eps]),
        "minus_x_on_ray": cam_from_obj_looking_from([-1.0, 0.0, 1e-5]),
        "azimuth_wrap": cam_from_obj_looking_from([1.0, -1e-9, 0.4]),
    }


def detection_inputs(obj, cam_from_objs, rng, *, world_from_camera=None, **kwargs):
    """One DetectionInput per pose (each its own camera placement in the world)."""
    out = []
    for k, C in enumerate(cam_from_objs):
        W = world_from_camera[k] if world_from_camera is not None else exp_se3(rng.normal(size=6) * 0.5)
        doc = simulate_view(W, [(obj, W @ C)], rng, **kwargs)
        view = parse_views([doc])[0]
        out.append(DetectionInput.from_schema(view, view.detections[0], f"views[{k}].detections[0]"))
    return out


def random_cam_from_obj(rng):
    C = np.eye(4)
    C[:3, :3] = random_rotation(rng)
    z = rng.uniform(0.4, 1.0)
    C[:3, 3] = [rng.uniform(-0.2, 0.2) * z, rng.uniform(-0.15, 0.15) * z, z]
    return C
