"""Random distractor objects, materials and lights for domain randomisation."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from kosnet.render.backgrounds import procedural_background
from kosnet.render.scene import DirectionalLight, Material, PointLight

__all__ = ["random_distractor", "random_material", "random_texture", "random_lights", "DISTRACTOR_KINDS"]

DISTRACTOR_KINDS = ("box", "sphere", "cylinder", "capsule", "torus", "cone")


def random_texture(rng: np.random.Generator, size: int = 128) -> np.ndarray:
    """A square procedural texture, (size, size, 3) uint8 (see :func:`procedural_background`)."""
    return procedural_background(rng, size, size)


def random_material(rng: np.random.Generator, *, texture_probability: float = 0.6) -> Material:
    """A random material: a colour or a procedural texture, roughness, metallic and specular terms.

    Args:
        rng: the random generator.
        texture_probability: chance of a triplanar procedural texture instead of a flat colour.
    """
    textured = rng.uniform() < texture_probability
    metallic = float(rng.uniform(0.5, 1.0)) if rng.uniform() < 0.2 else 0.0
    return Material(
        color=None if textured else tuple(float(c) for c in rng.uniform(0.0, 1.0, size=3)),
        texture=random_texture(rng, 128) if textured else None,
        mapping="triplanar",
        texture_scale_m=float(rng.uniform(0.02, 0.2)),
        roughness=float(rng.uniform(0.1, 1.0)),
        metallic=metallic,
        specular=float(rng.uniform(0.2, 0.8)),
    )


def random_distractor(
    rng: np.random.Generator, *, size_m: tuple[float, float] = (0.03, 0.15)
) -> tuple[Any, Material]:
    """A random primitive mesh (box, sphere, cylinder, capsule, torus or cone) and a random material.

    Args:
        rng: the random generator (the same state gives the same mesh and material).
        size_m: range of the primitive's largest extent, metres.

    Returns:
        (mesh, material): a ``trimesh.Trimesh`` centred on its origin (metres) and a :class:`Material`.
    """
    import trimesh

    kind = DISTRACTOR_KINDS[int(rng.integers(0, len(DISTRACTOR_KINDS)))]
    size = float(rng.uniform(*size_m))
    aspect = rng.uniform(0.3, 1.0, size=3)
    if kind == "box":
        mesh = trimesh.creation.box(extents=size * aspect / aspect.max())
    elif kind == "sphere":
        mesh = trimesh.creation.icosphere(subdivisions=3, radius=size / 2)
        mesh.apply_scale(aspect / aspect.max())  # ellipsoids too
    elif kind == "cylinder":
        # Diameter and height in the ratio aspect[0] : aspect[1], the larger of the two equal to size.
        m = max(aspect[0], aspect[1])
        mesh = trimesh.creation.cylinder(
            radius=size / 2 * aspect[0] / m, height=size * aspect[1] / m, sections=32
        )
    elif kind == "capsule":
        r = size / 2 * min(aspect[0], 0.5)
        mesh = trimesh.creation.capsule(height=max(size - 2 * r, 1e-3), radius=r, count=[24, 12])
        mesh.apply_translation(-mesh.bounds.mean(axis=0))
    elif kind == "torus":
        ratio = float(rng.uniform(0.15, 0.45))  # tube radius / ring radius
        major = size / 2 / (1.0 + ratio)  # outer diameter = size
        mesh = trimesh.creation.torus(major, major * ratio, major_sections=40, minor_sections=16)
    else:
        m = max(aspect[0], aspect[1])  # as the cylinder: the larger of diameter and height is size
        mesh = trimesh.creation.cone(
            radius=size / 2 * aspect[0] / m, height=size * aspect[1] / m, sections=32
        )
        mesh.apply_translation(-mesh.bounds.mean(axis=0))
    return mesh, random_material(rng)


def random_lights(
    rng: np.random.Generator, *, max_lights: int = 3
) -> tuple[tuple[DirectionalLight | PointLight, ...], float]:
    """Random lights from the camera's side of the scene, and an ambient energy.

    Returns:
        (lights, ambient): 1 to ``max_lights`` directional or point lights (camera frame), nearly
        white, and ambient in [0.05, 0.5].
    """
    lights: list[DirectionalLight | PointLight] = []
    for _ in range(int(rng.integers(1, max_lights + 1))):
        color = tuple(float(c) for c in np.clip(1.0 - rng.uniform(0.0, 0.3, size=3), 0.0, 1.0))
        # Directions within 75 degrees of the optical axis, so that visible faces get light.
        theta = math.radians(rng.uniform(0.0, 75.0))
        phi = rng.uniform(0.0, 2.0 * math.pi)
        d = (math.sin(theta) * math.cos(phi), math.sin(theta) * math.sin(phi), math.cos(theta))
        if rng.uniform() < 0.7:
            lights.append(DirectionalLight(direction=d, color=color, intensity=float(rng.uniform(0.3, 1.0))))
        else:
            dist = float(rng.uniform(0.3, 2.0))
            pos = (-d[0] * dist, -d[1] * dist, -d[2] * dist + 0.5)
            lights.append(
                PointLight(position=pos, color=color, intensity=float(rng.uniform(0.2, 1.0)) * dist**2)
            )
    return tuple(lights), float(rng.uniform(0.05, 0.5))
