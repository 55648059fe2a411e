"""Built-in procedural objects, in metres, sized like real kitchen objects.

Each mesh is built in the KOS object frame: origin O at the centre of the main rotationally symmetric
body (its bounding-box centre), z along the body's symmetry axis.
"""

from __future__ import annotations

import math

import numpy as np
import trimesh

__all__ = ["mug_mesh", "plate_mesh", "can_mesh", "box_mesh", "BUILTIN_SPECS"]


def _revolve(profile_rz: list[tuple[float, float]], sections: int) -> trimesh.Trimesh:
    """Revolve a (radius, z) polyline about z. The polyline runs from the axis back to the axis."""
    mesh = trimesh.creation.revolve(np.asarray(profile_rz, dtype=np.float64), sections=sections)
    mesh.merge_vertices()
    mesh.fix_normals()
    return mesh


def _tube(path: np.ndarray, radius: float, sides: int = 12) -> trimesh.Trimesh:
    """A closed tube of circular cross-section swept along a polyline (capped ends)."""
    n = len(path)
    tangents = np.gradient(path, axis=0)
    tangents /= np.linalg.norm(tangents, axis=1, keepdims=True)
    ref = np.array([1.0, 0.0, 0.0])
    verts = []
    for i in range(n):
        t = tangents[i]
        a = ref - t * (ref @ t)
        if np.linalg.norm(a) < 1e-6:
            a = np.cross(t, [0.0, 0.0, 1.0])
        a /= np.linalg.norm(a)
        b = np.cross(t, a)
        for k in range(sides):
            th = 2.0 * math.pi * k / sides
            verts.append(path[i] + radius * (math.cos(th) * a + math.sin(th) * b))
    faces = []
    for i in range(n - 1):
        for k in range(sides):
            a0 = i * sides + k
            a1 = i * sides + (k + 1) % sides
            b0 = a0 + sides
            b1 = a1 + sides
            faces += [[a0, b0, a1], [a1, b0, b1]]
    start, end = len(verts), len(verts) + 1
    verts += [path[0], path[-1]]
    for k in range(sides):
        faces.append([start, (k + 1) % sides, k])
        faces.append([end, (n - 1) * sides + k, (n - 1) * sides + (k + 1) % sides])
    mesh = trimesh.Trimesh(np.asarray(verts), np.asarray(faces), process=True)
    mesh.fix_normals()
    return mesh


def mug_mesh(sections: int = 48) -> trimesh.Trimesh:
    """A 9.5 cm mug, body radius 4 cm, wall 4 mm, with a handle pointing along +y."""
    r_out, r_in, h, base = 0.040, 0.036, 0.095, 0.006
    z0, z1 = -h / 2.0, h / 2.0
    body = _revolve(
        [
            (0.0, z0),
            (r_out - 0.004, z0),
            (r_out, z0 + 0.004),
            (r_out, z1),
            (r_in, z1),
            (r_in, z0 + base),
            (0.0, z0 + base),
        ],
        sections,
    )
    # Handle: half a ring in the y-z plane, ends buried in the wall.
    ring_r, tube_r = 0.030, 0.0065
    centre_y = r_out - 0.002
    th = np.linspace(-math.pi / 2.0, math.pi / 2.0, 24)
    path = np.stack([np.zeros_like(th), centre_y + ring_r * np.cos(th), 0.8 * ring_r * np.sin(th)], axis=1)
    handle = _tube(path, tube_r)
    return trimesh.util.concatenate([body, handle])


def plate_mesh(sections: int = 64) -> trimesh.Trimesh:
    """A 22 cm dinner plate, 2 cm high, with a raised rim."""
    z0, z1 = -0.010, 0.010
    profile = [
        (0.0, z0),
        (0.060, z0),
        (0.066, z0 + 0.004),
        (0.095, z1 - 0.006),
        (0.110, z1),
        (0.108, z1 - 0.001),
        (0.093, z1 - 0.008),
        (0.064, z0 + 0.007),
        (0.0, z0 + 0.007),
    ]
    return _revolve(profile, sections)


def can_mesh(sections: int = 48) -> trimesh.Trimesh:
    """A 330 ml drink can: radius 3.3 cm, height 12.2 cm, with bevelled rims."""
    r, h = 0.033, 0.122
    z0, z1 = -h / 2.0, h / 2.0
    profile = [
        (0.0, z0),
        (r - 0.006, z0),
        (r, z0 + 0.008),
        (r, z1 - 0.010),
        (r - 0.006, z1 - 0.001),
        (r - 0.007, z1),
        (0.0, z1 - 0.003),
    ]
    return _revolve(profile, sections)


def box_mesh() -> trimesh.Trimesh:
    """An untextured 12 x 8 x 18 cm cuboid (a food box), centred at O."""
    return trimesh.creation.box(extents=(0.12, 0.08, 0.18))


BUILTIN_SPECS: dict[str, dict[str, object]] = {
    "mug": {"builder": mug_mesh, "color": (0.78, 0.12, 0.10), "symmetry": "none"},
    "plate": {"builder": plate_mesh, "color": (0.90, 0.90, 0.86), "symmetry": "continuous_z"},
    "can": {"builder": can_mesh, "color": (0.70, 0.72, 0.78), "symmetry": "continuous_z"},
    "box": {"builder": box_mesh, "color": (0.20, 0.42, 0.80), "symmetry": "box"},
}
