"""Domain randomisation of one synthetic scene (paper IV-C): arrangement, materials, lights, cameras.

Pure sampling (numpy and trimesh, no GL). The world frame has z up, with the support plane at z = 0.
A scene is one static arrangement, seen by several cameras (:func:`sample_camera`); everything here is
a deterministic function of the random generator it is given.

Randomised, with the ranges of :class:`RandomizationRanges` (documented in docs/data.md):

- foreground: ``instances_per_object`` instances of every object; with ``resting_p`` a physically
  plausible resting pose on the plane (a stable pose from ``trimesh.poses.compute_stable_poses``,
  drawn by its probability, or with ``upright_p`` the most upright one, at a random yaw), otherwise
  a free pose (uniform rotation, floating above the plane); no two bounding volumes intersect;
- foreground materials: albedo (the object's colour jittered, or a random colour), metallic,
  specular and roughness;
- distractors: count, shape, size, material/texture (``kosnet.render.random_distractor``), resting or
  floating, never intersecting a foreground object;
- the support plane: shown with ``plane_p``, with a random texture or colour;
- lights: ambient energy, 1 or 2 directional lights with random orientation (from above), colour and
  intensity, fixed in the world, so every camera of the scene sees the same lighting;
- cameras: distance, elevation, azimuth, roll, look-at jitter, focal length, aspect and principal
  point; retried until every foreground centre is well inside the image.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from kosnet.errors import KosnetError, field_error
from kosnet.geometry.camera import CameraIntrinsics
from kosnet.geometry.se3 import inverse, so3_exp
from kosnet.objects import ObjectModel

__all__ = ["RandomizationRanges", "Placed", "SceneSpec", "sample_scene", "sample_camera", "stable_poses"]

PLANE_HALF_SIZE_M = 1.5
PLANE_THICKNESS_M = 0.01


@dataclass(frozen=True)
class RandomizationRanges:
    """The ranges of every randomised quantity (uniform unless stated). Units in the names.

    Stored in the dataset's ``kosnet_render.json``; changing any of them changes the data.
    """

    instances_per_object: tuple[int, int] = (1, 2)
    distractors: tuple[int, int] = (0, 10)
    resting_p: float = 0.75
    upright_p: float = 0.4
    free_gap_m: tuple[float, float] = (0.01, 0.2)
    packing: float = 0.5
    distractor_size_m: tuple[float, float] = (0.03, 0.15)
    distractor_resting_p: float = 0.5
    plane_p: float = 0.75
    plane_texture_p: float = 0.8
    albedo_model_p: float = 0.5
    albedo_jitter: float = 0.15
    metallic_p: float = 0.2
    metallic: tuple[float, float] = (0.3, 1.0)
    specular: tuple[float, float] = (0.2, 0.8)
    roughness: tuple[float, float] = (0.15, 1.0)
    ambient: tuple[float, float] = (0.1, 0.6)
    lights: tuple[int, int] = (1, 2)
    light_elevation_deg: tuple[float, float] = (20.0, 90.0)
    light_intensity: tuple[float, float] = (0.4, 1.2)
    light_tint: float = 0.3
    camera_distance_m: tuple[float, float] = (0.35, 0.9)
    camera_elevation_deg: tuple[float, float] = (15.0, 85.0)
    camera_roll_deg: tuple[float, float] = (-20.0, 20.0)
    look_at_jitter_m: float = 0.03
    focal_ratio: tuple[float, float] = (0.9, 1.6)
    aspect_jitter: float = 0.02
    principal_jitter: float = 0.03
    camera_retries: int = 30

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            if isinstance(value, (tuple, list)):
                lo, hi = value
                if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
                    raise field_error(KosnetError, f"ranges.{name}", "a range lo <= hi", value)
            elif name.endswith("_p") and not 0.0 <= value <= 1.0:
                raise field_error(KosnetError, f"ranges.{name}", "a probability in [0, 1]", value)

    def to_json(self) -> dict[str, Any]:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}


@dataclass(frozen=True, eq=False)
class Placed:
    """One object of a scene, in the world frame.

    Attributes:
        kind: ``"foreground"``, ``"plane"`` or ``"distractor"``.
        model: an ObjectModel (foreground) or a trimesh (plane, distractors), metres.
        world_from_obj: (4, 4) metres.
        material: a ``kosnet.render.Material``.
        object_index: foreground: index into the scene's object list; else -1.
        radius_m: bounding-sphere radius around the origin.
    """

    kind: str
    model: Any
    world_from_obj: np.ndarray
    material: Any
    object_index: int = -1
    radius_m: float = 0.0


@dataclass(frozen=True, eq=False)
class SceneSpec:
    """A sampled arrangement: objects (foreground first), world-frame lights and the arrangement's extent."""

    objects: tuple[Placed, ...]
    lights_world: tuple[tuple[np.ndarray, tuple[float, float, float], float], ...]
    ambient: float
    center_m: np.ndarray
    radius_m: float
    foreground: tuple[int, ...] = field(default=())


_STABLE: dict[int, tuple[Any, np.ndarray, np.ndarray]] = {}


def stable_poses(obj: ObjectModel, min_probability: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """Resting poses of an object on the plane z = 0 (cached per object).

    Returns:
        (transforms (n, 4, 4) plane_from_obj, lowest vertex at z = 0; probabilities (n,) summing to 1).
    """
    key = id(obj)
    hit = _STABLE.get(key)
    if hit is not None and hit[0] is obj:
        return hit[1], hit[2]
    import trimesh

    T, p = trimesh.poses.compute_stable_poses(obj.mesh, sigma=0.0, n_samples=1, threshold=0.0)
    T, p = np.asarray(T, dtype=np.float64), np.asarray(p, dtype=np.float64)
    keep = p >= min_probability
    if not np.any(keep):
        keep = p >= p.max()
    T, p = T[keep], p[keep] / p[keep].sum()
    _STABLE[key] = (obj, T, p)
    return T, p


def _rand_rotation(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def _rot_z(a: float) -> np.ndarray:
    return so3_exp(np.array([0.0, 0.0, a]))


def _foreground_material(rng: np.random.Generator, obj: ObjectModel, r: RandomizationRanges) -> Any:
    from kosnet.render import Material

    if rng.random() < r.albedo_model_p:
        albedo = np.clip(np.asarray(obj.color) + rng.uniform(-r.albedo_jitter, r.albedo_jitter, 3), 0.0, 1.0)
    else:
        albedo = rng.uniform(0.0, 1.0, 3)
    metallic = float(rng.uniform(*r.metallic)) if rng.random() < r.metallic_p else 0.0
    return Material(
        color=tuple(float(c) for c in albedo),
        roughness=float(rng.uniform(*r.roughness)),
        metallic=metallic,
        specular=float(rng.uniform(*r.specular)),
    )


def _resting_pose(rng: np.random.Generator, obj: ObjectModel, r: RandomizationRanges) -> np.ndarray:
    T, p = stable_poses(obj)
    if rng.random() < r.upright_p:
        k = int(np.argmax(T[:, 2, 2]))  # object z most aligned with world up
    else:
        k = int(rng.choice(len(p), p=p))
    R = np.eye(4)
    R[:3, :3] = _rot_z(float(rng.uniform(0.0, 2.0 * math.pi)))
    return R @ T[k]


def _footprint_m(world_from_obj: np.ndarray, vertices: np.ndarray) -> float:
    """Radius of the object's xy shadow around the xy of its origin (a conservative footprint)."""
    p = vertices @ world_from_obj[:3, :3].T
    return float(np.max(np.hypot(p[:, 0], p[:, 1])))


def _disc_point(rng: np.random.Generator, radius: float) -> np.ndarray:
    r = radius * math.sqrt(float(rng.random()))
    a = float(rng.uniform(0.0, 2.0 * math.pi))
    return np.array([r * math.cos(a), r * math.sin(a)])


def sample_scene(
    rng: np.random.Generator,
    objects: tuple[ObjectModel, ...],
    ranges: RandomizationRanges,
    *,
    width: int = 128,
) -> SceneSpec:
    """Sample one arrangement of ``objects`` (with instances), distractors, the plane and the lights.

    Args:
        rng: the scene's generator.
        objects: the foreground objects (each gets ``instances_per_object`` instances).
        ranges: the randomisation ranges.
        width: image width, for the size of procedural textures.

    Returns:
        A :class:`SceneSpec`; foreground instances come first, in object order.
    """
    from kosnet.render import Material, procedural_background, random_distractor

    r = ranges
    counts = [int(rng.integers(r.instances_per_object[0], r.instances_per_object[1] + 1)) for _ in objects]
    plan = [(i, obj) for i, (obj, n) in enumerate(zip(objects, counts, strict=True)) for _ in range(n)]
    # Foreground poses first (their footprints set the arrangement's radius), then positions.
    poses, feet, spheres = [], [], []
    for _, obj in plan:
        if rng.random() < r.resting_p:
            T = _resting_pose(rng, obj, r)
        else:
            T = np.eye(4)
            T[:3, :3] = _rand_rotation(rng)
            T[2, 3] = obj.bounding_radius + float(rng.uniform(*r.free_gap_m))
        poses.append(T)
        feet.append(_footprint_m(T, np.asarray(obj.mesh.vertices)))
    radius = max(0.1, math.sqrt(sum(f * f for f in feet) / r.packing))
    placed: list[Placed] = []
    for (i, obj), T, foot in zip(plan, poses, feet, strict=True):
        for attempt in range(200):
            xy = _disc_point(rng, max(radius - foot, 0.0))
            c = np.array([xy[0], xy[1], T[2, 3]])
            # Disjoint footprints, or disjoint bounding spheres (a free object above a resting one).
            ok = all(
                math.hypot(*(xy - s[0][:2])) >= foot + s[2]
                or np.linalg.norm(c - s[0]) >= obj.bounding_radius + s[1]
                for s in spheres
            )
            if ok:
                break
            if attempt % 50 == 49:
                radius *= 1.15  # crowded: spread the arrangement
        T = T.copy()
        T[:2, 3] = xy
        spheres.append((T[:3, 3].copy(), obj.bounding_radius, foot))
        placed.append(Placed("foreground", obj, T, _foreground_material(rng, obj, r), i, obj.bounding_radius))
    n_fg = len(placed)
    # The support plane: a thin box with its top face at z = 0.
    if rng.random() < r.plane_p:
        import trimesh

        plane = trimesh.creation.box((2 * PLANE_HALF_SIZE_M, 2 * PLANE_HALF_SIZE_M, PLANE_THICKNESS_M))
        T = np.eye(4)
        T[2, 3] = -PLANE_THICKNESS_M / 2
        if rng.random() < r.plane_texture_p:
            mat = Material(
                texture=procedural_background(rng, 256, 256),
                mapping="triplanar",
                texture_scale_m=float(rng.uniform(0.1, 0.6)),
                roughness=float(rng.uniform(0.3, 1.0)),
            )
        else:
            mat = Material(
                color=tuple(float(c) for c in rng.uniform(0.1, 0.9, 3)),
                roughness=float(rng.uniform(0.3, 1.0)),
            )
        placed.append(Placed("plane", plane, T, mat, -1, math.hypot(PLANE_HALF_SIZE_M, PLANE_HALF_SIZE_M)))
    # Distractors, never intersecting a foreground object's bounding sphere.
    for _ in range(int(rng.integers(r.distractors[0], r.distractors[1] + 1))):
        mesh, mat = random_distractor(rng, size_m=r.distractor_size_m)
        rad = float(np.max(np.linalg.norm(mesh.vertices, axis=1)))
        R = _rand_rotation(rng)
        resting = rng.random() < r.distractor_resting_p
        for _attempt in range(20):
            xy = _disc_point(rng, radius * 1.4)
            if resting:
                z = -float(np.min((mesh.vertices @ R.T)[:, 2]))
            else:
                z = rad + float(rng.uniform(*r.free_gap_m))
            c = np.array([xy[0], xy[1], z])
            if all(np.linalg.norm(c - s[0]) >= rad + s[1] for s in spheres):
                T = np.eye(4)
                T[:3, :3] = R
                T[:3, 3] = c
                placed.append(Placed("distractor", mesh, T, mat, -1, rad))
                break
    lights = []
    for _ in range(int(rng.integers(r.lights[0], r.lights[1] + 1))):
        el = math.radians(float(rng.uniform(*r.light_elevation_deg)))
        az = float(rng.uniform(0.0, 2.0 * math.pi))
        travel = -np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
        color = tuple(float(c) for c in 1.0 - rng.uniform(0.0, r.light_tint, 3))
        lights.append((travel, color, float(rng.uniform(*r.light_intensity))))
    ambient = float(rng.uniform(*r.ambient))
    fg = [p.world_from_obj[:3, 3] for p in placed[:n_fg]]
    center = np.mean(fg, axis=0) if fg else np.zeros(3)
    extent = max(
        [np.linalg.norm(p.world_from_obj[:3, 3] - center) + p.radius_m for p in placed[:n_fg]] or [0.1]
    )
    return SceneSpec(tuple(placed), tuple(lights), ambient, center, float(extent), tuple(range(n_fg)))


def _look_at(position: np.ndarray, target: np.ndarray, roll: float) -> np.ndarray:
    z = target - position
    z /= np.linalg.norm(z)
    x = np.cross(z, np.array([0.0, 0.0, 1.0]))
    if np.linalg.norm(x) < 1e-9:
        x = np.array([1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], axis=1) @ so3_exp(np.array([0.0, 0.0, roll]))
    T[:3, 3] = position
    return T


def sample_camera(
    rng: np.random.Generator, spec: SceneSpec, ranges: RandomizationRanges, width: int, height: int
) -> tuple[CameraIntrinsics, np.ndarray]:
    """Sample intrinsics and a camera pose that looks at the arrangement.

    The camera is retried (up to ``camera_retries`` times, moving 10% further back every 5 failures)
    until every foreground centre projects inside the image with a margin of a quarter of its bounding
    circle and the camera is outside every object's bounding sphere; if none succeeds, the camera looks
    straight down from high above the arrangement.

    Returns:
        (camera, world_from_camera (4, 4), metres; OpenCV axes).
    """
    r = ranges
    f = float(rng.uniform(*r.focal_ratio)) * width
    aspect = 1.0 + float(rng.uniform(-r.aspect_jitter, r.aspect_jitter))
    cx = (width - 1) / 2.0 + float(rng.uniform(-r.principal_jitter, r.principal_jitter)) * width
    cy = (height - 1) / 2.0 + float(rng.uniform(-r.principal_jitter, r.principal_jitter)) * height
    camera = CameraIntrinsics(f, f * aspect, cx, cy, width, height)
    half_fov = math.atan(min(width / camera.fx, height / camera.fy) / 2.0)
    fit = spec.radius_m / math.tan(0.9 * half_fov)
    # Frame most of the arrangement, not all of it: _camera_ok still keeps every foreground centre in view.
    lo = max(r.camera_distance_m[0], 0.6 * fit)
    hi = max(r.camera_distance_m[1], lo * 1.2)
    fg = [spec.objects[i] for i in spec.foreground]
    world_from_cam = np.eye(4)
    for attempt in range(max(1, r.camera_retries)):
        d = float(rng.uniform(lo, hi)) * (1.1 ** (attempt // 5))
        el = math.radians(float(rng.uniform(*r.camera_elevation_deg)))
        az = float(rng.uniform(0.0, 2.0 * math.pi))
        target = spec.center_m + rng.uniform(-r.look_at_jitter_m, r.look_at_jitter_m, 3)
        pos = target + d * np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
        world_from_cam = _look_at(pos, target, math.radians(float(rng.uniform(*r.camera_roll_deg))))
        if _camera_ok(camera, world_from_cam, spec, fg):
            return camera, world_from_cam
    # A crowded scene defeated every random camera: look straight down from high above the arrangement,
    # which keeps every foreground object in front of the camera and outside it.
    reach = fit + max((p.radius_m for p in fg), default=1.0)
    for k in range(1, 8):
        up = spec.center_m + np.array([1e-3, 0.0, 2.0**k * reach])
        world_from_cam = _look_at(up, spec.center_m, 0.0)
        if _camera_ok(camera, world_from_cam, spec, fg):
            break
    return camera, world_from_cam


def _camera_ok(
    camera: CameraIntrinsics, world_from_cam: np.ndarray, spec: SceneSpec, fg: list[Placed]
) -> bool:
    pos = world_from_cam[:3, 3]
    for p in spec.objects:
        if p.kind != "plane" and np.linalg.norm(pos - p.world_from_obj[:3, 3]) <= 1.05 * p.radius_m + 0.02:
            return False
    cam_from_world = inverse(world_from_cam)
    for p in fg:
        c = cam_from_world[:3, :3] @ p.world_from_obj[:3, 3] + cam_from_world[:3, 3]
        if c[2] <= 1.2 * p.radius_m:
            return False
        uv = camera.project(c[None])[0]
        d = float(np.linalg.norm(c))
        margin = 0.25 * camera.focal_px * p.radius_m / math.sqrt(max(d * d - p.radius_m**2, 1e-12))
        if not (
            margin <= uv[0] <= camera.width - 1 - margin and margin <= uv[1] <= camera.height - 1 - margin
        ):
            return False
    return True
