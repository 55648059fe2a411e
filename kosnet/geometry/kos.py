"""The KOS pose representation (paper III-A, DESIGN section 4) and its Jacobian.

A pose ``cam_from_obj`` = [R | t] of an object with bounding-sphere radius R_s and north point
N = (0, 0, h) is written as: the projected centre c, the bounding-circle radius ``radius_px``, the
viewpoint angles ``azimuth`` / ``elevation`` of the unit vector v = -R^T t/|t| (object frame, from O
towards the camera) and an in-plane angle measured in the ray-aligned virtual camera.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np

from kosnet.errors import GeometryError, KosnetError, field_error
from kosnet.geometry.camera import CameraIntrinsics
from kosnet.geometry.se3 import validate_pose

__all__ = [
    "KOSParams",
    "KOS_ROWS",
    "ObjectLike",
    "kos_from_pose",
    "pose_from_kos",
    "kos_jacobian",
    "ray_rotation",
    "viewpoint_vector",
    "inplane_z_from_north",
    "poses_from_kos_z",
]

TWO_PI = 2.0 * math.pi
KOS_ROWS = (
    "center_u",
    "center_v",
    "radius_px",
    "azimuth",
    "elevation",
    "inplane_x",
    "inplane_z",
    "north_u",
    "north_v",
)
"""Row order of :func:`kos_jacobian` (DESIGN section 5)."""


class ObjectLike(Protocol):
    """What the KOS map needs of an object: its bounding-sphere radius and north point (metres)."""

    @property
    def bounding_radius(self) -> float: ...

    @property
    def north_point(self) -> np.ndarray: ...


@dataclass(frozen=True)
class KOSParams:
    """A pose in the KOS representation.

    Attributes:
        center_px: (2,) projection of the object origin O, pixels (OpenCV convention).
        north_px: (2,) projection of the north point N, pixels.
        radius_px: radius of the projected bounding circle, pixels.
        distance: |t|, metres from the camera centre to O.
        azimuth: atan2(v_y, v_x) in [0, 2 pi), radians.
        elevation: atan2(v_z, hypot(v_x, v_y)) in [-pi/2, pi/2], radians.
        inplane_x: angle of R_v e_x in the virtual image, [0, 2 pi); meaningless when the object's
            x-axis lies on the viewing ray.
        inplane_z: angle of R_v e_z in the virtual image, [0, 2 pi); meaningless at elevation +-90 deg.
    """

    center_px: np.ndarray
    north_px: np.ndarray
    radius_px: float
    distance: float
    azimuth: float
    elevation: float
    inplane_x: float
    inplane_z: float

    def to_json(self) -> dict[str, object]:
        """Plain-JSON form (lists and floats), as stored in ``scene_kos.json``."""
        return {
            "center_px": [float(x) for x in self.center_px],
            "north_px": [float(x) for x in self.north_px],
            "radius_px": float(self.radius_px),
            "distance": float(self.distance),
            "azimuth": float(self.azimuth),
            "elevation": float(self.elevation),
            "inplane_x": float(self.inplane_x),
            "inplane_z": float(self.inplane_z),
        }

    @classmethod
    def from_json(cls, doc: dict[str, object]) -> KOSParams:
        """Inverse of :meth:`to_json`."""
        return cls(
            center_px=np.asarray(doc["center_px"], dtype=np.float64),
            north_px=np.asarray(doc["north_px"], dtype=np.float64),
            radius_px=float(doc["radius_px"]),  # type: ignore[arg-type]
            distance=float(doc["distance"]),  # type: ignore[arg-type]
            azimuth=float(doc["azimuth"]),  # type: ignore[arg-type]
            elevation=float(doc["elevation"]),  # type: ignore[arg-type]
            inplane_x=float(doc["inplane_x"]),  # type: ignore[arg-type]
            inplane_z=float(doc["inplane_z"]),  # type: ignore[arg-type]
        )


def _wrap_2pi(angle: float) -> float:
    a = math.fmod(angle, TWO_PI)
    if a < 0.0:
        a += TWO_PI
    # fmod can return exactly 2 pi after the addition for tiny negative inputs.
    return 0.0 if a >= TWO_PI else a


def ray_rotation(r: np.ndarray) -> np.ndarray:
    """R_ray: the minimal rotation taking the optical axis (0, 0, 1) onto the unit ray ``r`` (r_z > 0).

    Its columns are the virtual camera's x, y and z axes in the real camera frame.
    """
    rx, ry, rz = (float(c) for c in r)
    s = 1.0 / (1.0 + rz)
    return np.array(
        [
            [1.0 - rx * rx * s, -rx * ry * s, rx],
            [-rx * ry * s, 1.0 - ry * ry * s, ry],
            [-rx, -ry, rz],
        ]
    )


def _check_object(obj: ObjectLike) -> tuple[float, np.ndarray]:
    R_s = float(obj.bounding_radius)
    north = np.asarray(obj.north_point, dtype=np.float64).reshape(3)
    if not math.isfinite(R_s) or R_s <= 0.0:
        raise field_error(KosnetError, "object.bounding_radius", "a positive radius in metres", R_s)
    return R_s, north


def _ray_and_distance(t: np.ndarray, R_s: float, field: str) -> tuple[np.ndarray, float]:
    if t[2] <= 0.0:
        raise GeometryError(
            f"{field}: the object is behind the camera (t_z = {t[2]:.6g} m <= 0)", field=field
        )
    d = float(np.linalg.norm(t))
    if d <= R_s:
        raise GeometryError(
            f"{field}: the camera is inside the object's bounding sphere "
            f"(distance {d:.6g} m <= radius {R_s:.6g} m)",
            field=field,
        )
    return t / d, d


def viewpoint_vector(azimuth: float, elevation: float) -> np.ndarray:
    """Unit vector v (object frame, from O towards the camera) from azimuth and elevation."""
    ce = math.cos(elevation)
    return np.array([ce * math.cos(azimuth), ce * math.sin(azimuth), math.sin(elevation)])


def kos_from_pose(cam_from_obj: np.ndarray, camera: CameraIntrinsics, obj: ObjectLike) -> KOSParams:
    """Map a pose to the KOS representation (DESIGN section 4).

    Args:
        cam_from_obj: (4, 4) rigid transform, metres.
        camera: pinhole intrinsics.
        obj: anything with ``bounding_radius`` (m) and ``north_point`` ((3,), m).

    Raises:
        PoseError: the matrix is not rigid. GeometryError: behind the camera, or inside the sphere.
    """
    T = validate_pose(cam_from_obj, "cam_from_obj")
    R_s, north = _check_object(obj)
    R, t = T[:3, :3], T[:3, 3]
    r, d = _ray_and_distance(t, R_s, "cam_from_obj")
    f = camera.focal_px
    center = camera.project(t[None])[0]
    north_cam = R @ north + t
    if north_cam[2] <= 0.0:
        raise GeometryError("cam_from_obj: the north point is behind the camera", field="cam_from_obj")
    north_px = camera.project(north_cam[None])[0]
    radius_px = f * R_s / math.sqrt(d * d - R_s * R_s)
    v = -R.T @ r
    azimuth = _wrap_2pi(math.atan2(v[1], v[0]))
    elevation = math.atan2(v[2], math.hypot(v[0], v[1]))
    R_v = ray_rotation(r).T @ R
    inplane_x = _wrap_2pi(math.atan2(R_v[1, 0], R_v[0, 0]))
    inplane_z = _wrap_2pi(math.atan2(R_v[1, 2], R_v[0, 2]))
    return KOSParams(center, north_px, radius_px, d, azimuth, elevation, inplane_x, inplane_z)


def _any_rotation_to_minus_z(v: np.ndarray) -> np.ndarray:
    """Rotations R0 with R0 @ v = (0, 0, -1) for unit vectors v (..., 3) -> (..., 3, 3): the third row
    is -v, the rest any right-handed completion."""
    helper = np.where((np.abs(v[..., :1]) < 0.9), [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    row0 = np.cross(helper, v)
    row0 /= np.linalg.norm(row0, axis=-1, keepdims=True)
    row2 = -v
    row1 = np.cross(row2, row0)
    return np.stack([row0, row1, row2], axis=-2)


def _translation_from_center(
    center_px: np.ndarray, radius_px: float, camera: CameraIntrinsics, R_s: float, prefix: str = ""
) -> tuple[np.ndarray, np.ndarray]:
    """(unit ray r through the centre pixel, translation d r) from the centre and the circle's radius.

    Errors name ``prefix + "center_px"`` / ``prefix + "radius_px"``.
    """
    field = f"{prefix}center_px"
    try:
        u, w = (float(c) for c in center_px)
    except (TypeError, ValueError):
        raise field_error(GeometryError, field, "2 finite pixel coordinates", center_px) from None
    if not (math.isfinite(u) and math.isfinite(w)):
        raise field_error(GeometryError, field, "2 finite pixel coordinates", [u, w])
    radius = float(radius_px)
    if not math.isfinite(radius) or radius <= 0.0:
        raise field_error(GeometryError, f"{prefix}radius_px", "a positive finite radius", radius)
    ray = np.array([(u - camera.cx) / camera.fx, (w - camera.cy) / camera.fy, 1.0])
    r = ray / np.linalg.norm(ray)
    return r, R_s * math.sqrt(1.0 + (camera.focal_px / radius) ** 2) * r


def pose_from_kos(
    params: KOSParams,
    camera: CameraIntrinsics,
    obj: ObjectLike,
    inplane: Literal["auto", "x", "z"] = "auto",
) -> np.ndarray:
    """Invert :func:`kos_from_pose`: (c, radius_px, azimuth, elevation, one in-plane angle) -> pose.

    Args:
        params: KOS parameters; ``north_px`` and ``distance`` are not used (the distance follows from
            the radius).
        camera: pinhole intrinsics.
        obj: anything with ``bounding_radius`` and ``north_point``.
        inplane: which in-plane angle to use; ``"auto"`` takes the better conditioned one (the object
            axis, x or z, furthest from the viewing ray).

    Returns:
        (4, 4) ``cam_from_obj``.

    Raises:
        GeometryError: naming the field (``kos.center_px``, ``kos.radius_px``, ``kos.azimuth``,
            ``kos.elevation``, or the in-plane angle used): a centre that is not 2 finite numbers, a
            radius that is not finite and positive, a non-finite angle. The unused in-plane angle is
            not read.
    """
    if inplane not in ("auto", "x", "z"):
        raise field_error(KosnetError, "inplane", '"auto", "x" or "z"', inplane)
    R_s, _ = _check_object(obj)
    r, t = _translation_from_center(params.center_px, params.radius_px, camera, R_s, "kos.")
    # A NaN would give a NaN pose and an infinity a bare "math domain error"; math.isfinite on the
    # scalars keeps this hot path cheap. Only the in-plane angle actually used is checked.
    if not math.isfinite(params.azimuth):
        raise field_error(GeometryError, "kos.azimuth", "a finite angle in radians", params.azimuth)
    if not math.isfinite(params.elevation):
        raise field_error(GeometryError, "kos.elevation", "a finite angle in radians", params.elevation)
    v = viewpoint_vector(params.azimuth, params.elevation)
    R0 = _any_rotation_to_minus_z(v)
    chosen = inplane
    if inplane == "auto":
        # |xy part| of R_v e_x is sqrt(1 - v_x^2) and of R_v e_z is sqrt(1 - v_z^2).
        chosen = "z" if abs(v[2]) <= abs(v[0]) else "x"
    angle = params.inplane_x if chosen == "x" else params.inplane_z
    if not math.isfinite(angle):
        why = ' (inplane="auto" uses it at this viewpoint)' if inplane == "auto" else ""
        raise field_error(GeometryError, f"kos.inplane_{chosen}", f"a finite angle in radians{why}", angle)
    axis = R0[:, 0] if chosen == "x" else R0[:, 2]
    phi = angle - math.atan2(axis[1], axis[0])
    c, s = math.cos(phi), math.sin(phi)
    Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    T = np.eye(4)
    T[:3, :3] = ray_rotation(r) @ Rz @ R0
    T[:3, 3] = t
    return T


def _angle_jacobian(alpha: float, beta: float, d_alpha: np.ndarray, d_beta: np.ndarray) -> np.ndarray:
    """d atan2(beta, alpha) from the derivatives of beta and alpha (denominator floored for poles)."""
    den = max(alpha * alpha + beta * beta, 1e-12)
    return (alpha * d_beta - beta * d_alpha) / den


def kos_jacobian(cam_from_obj: np.ndarray, camera: CameraIntrinsics, obj: ObjectLike) -> np.ndarray:
    """Analytic Jacobian of the KOS map with respect to the pose tangent.

    Rows follow :data:`KOS_ROWS`: [center u, center v, radius_px, azimuth, elevation, inplane_x,
    inplane_z, north u, north v]; columns are xi = [omega, v] of the right perturbation
    cam_from_obj * Exp(xi) (GTSAM convention). Angle rows are in radians per unit tangent; at their
    singularities (azimuth at the poles, an in-plane angle whose axis is on the ray) the denominator is
    floored, so the row is large but finite.

    Returns:
        (9, 6) float64.
    """
    T = validate_pose(cam_from_obj, "cam_from_obj")
    R_s, north = _check_object(obj)
    R, t = T[:3, :3], T[:3, 3]
    r, d = _ray_and_distance(t, R_s, "cam_from_obj")
    fx, fy = camera.fx, camera.fy
    J = np.zeros((9, 6))

    def proj_jac(p: np.ndarray) -> np.ndarray:
        x, y, z = p
        return np.array([[fx / z, 0.0, -fx * x / (z * z)], [0.0, fy / z, -fy * y / (z * z)]])

    # dt = R dv (translation part); dR = R [w]x.
    J[0:2, 3:6] = proj_jac(t) @ R

    f = camera.focal_px
    drho_dd = -f * R_s * d / (d * d - R_s * R_s) ** 1.5
    J[2, 3:6] = drho_dd * (r @ R)

    # Viewpoint v = -R^T r: dv = [v]x w - R^T P R dv_t, P = (I - r r^T) / d.
    v = -R.T @ r
    P = (np.eye(3) - np.outer(r, r)) / d
    dv = np.zeros((3, 6))
    vx, vy, vz = v
    dv[:, 0:3] = np.array([[0.0, -vz, vy], [vz, 0.0, -vx], [-vy, vx, 0.0]])
    dv[:, 3:6] = -R.T @ P @ R
    rho2 = vx * vx + vy * vy
    J[3] = (vx * dv[1] - vy * dv[0]) / max(rho2, 1e-12)
    rho = math.sqrt(rho2)
    J[4] = (rho * dv[2] - vz * (vx * dv[0] + vy * dv[1]) / max(rho, 1e-12)) / max(rho2 + vz * vz, 1e-12)

    # In-plane angles: atan2(e2(r) . q, e1(r) . q) with q = R e_axis and e1, e2 the virtual camera's
    # x and y axes (columns of ray_rotation(r)).
    rx, ry, rz = r
    s = 1.0 / (1.0 + rz)
    e1 = np.array([1.0 - rx * rx * s, -rx * ry * s, -rx])
    e2 = np.array([-rx * ry * s, 1.0 - ry * ry * s, -ry])
    # de/dr: columns are d/drx, d/dry, d/drz.
    de1 = np.array(
        [[-2 * rx * s, 0.0, rx * rx * s * s], [-ry * s, -rx * s, rx * ry * s * s], [-1.0, 0.0, 0.0]]
    )
    de2 = np.array(
        [[-ry * s, -rx * s, rx * ry * s * s], [0.0, -2 * ry * s, ry * ry * s * s], [0.0, -1.0, 0.0]]
    )
    dr = np.zeros((3, 6))
    dr[:, 3:6] = P @ R
    for row, axis in ((5, 0), (6, 2)):
        e_axis = np.zeros(3)
        e_axis[axis] = 1.0
        q = R[:, axis]
        dq = np.zeros((3, 6))
        dq[:, 0:3] = -R @ np.array(
            [[0.0, -e_axis[2], e_axis[1]], [e_axis[2], 0.0, -e_axis[0]], [-e_axis[1], e_axis[0], 0.0]]
        )
        alpha, beta = float(e1 @ q), float(e2 @ q)
        d_alpha = q @ de1 @ dr + e1 @ dq
        d_beta = q @ de2 @ dr + e2 @ dq
        J[row] = _angle_jacobian(alpha, beta, d_alpha, d_beta)

    n_cam = R @ north + t
    dn = np.zeros((3, 6))
    nx, ny, nz = north
    dn[:, 0:3] = -R @ np.array([[0.0, -nz, ny], [nz, 0.0, -nx], [-ny, nx, 0.0]])
    dn[:, 3:6] = R
    J[7:9] = proj_jac(n_cam) @ dn
    return J


def inplane_z_from_north(center_px: np.ndarray, north_px: np.ndarray, camera: CameraIntrinsics) -> float:
    """The in-plane-z angle read from the centre and north pixels (exact for noise-free points).

    The image direction from the centre to the north point, seen in the ray-aligned virtual camera,
    is exactly ``inplane_z`` (DESIGN section 4).
    """

    def ray(p: np.ndarray) -> np.ndarray:
        v = np.array([(p[0] - camera.cx) / camera.fx, (p[1] - camera.cy) / camera.fy, 1.0])
        return v / np.linalg.norm(v)

    r = ray(np.asarray(center_px, dtype=np.float64))
    n = ray_rotation(r).T @ ray(np.asarray(north_px, dtype=np.float64))
    return float(math.atan2(n[1], n[0]) % TWO_PI)


def poses_from_kos_z(
    center_px: np.ndarray,
    radius_px: float,
    inplane_z: float,
    azimuth: np.ndarray,
    elevation: np.ndarray,
    camera: CameraIntrinsics,
    obj: ObjectLike,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`pose_from_kos` with ``inplane="z"`` for many (azimuth, elevation) pairs at once.

    Args:
        center_px, radius_px, inplane_z: the shared KOS parameters.
        azimuth, elevation: (N,) angles, radians.

    Returns:
        ``(R, t)``: (N, 3, 3) rotations ``cam_from_obj[:3, :3]`` and the shared (3,) translation.

    Raises:
        GeometryError: a centre that is not 2 finite numbers, a radius that is not finite and positive,
            a non-finite angle (naming it, e.g. ``azimuth[3]``), or elevations not parallel to azimuths.
    """
    R_s, _ = _check_object(obj)
    r, t = _translation_from_center(center_px, radius_px, camera, R_s)
    if not math.isfinite(inplane_z):
        raise field_error(GeometryError, "inplane_z", "a finite angle in radians", inplane_z)
    az = np.asarray(azimuth, dtype=np.float64).reshape(-1)
    el = np.asarray(elevation, dtype=np.float64).reshape(-1)
    if el.size != az.size:
        raise field_error(GeometryError, "elevation", f"{az.size} angles, one per azimuth", el.size)
    for name, a in (("azimuth", az), ("elevation", el)):
        finite = np.isfinite(a)
        if not finite.all():
            i = int(np.argmin(finite))
            raise field_error(GeometryError, f"{name}[{i}]", "a finite angle in radians", float(a[i]))
    ce = np.cos(el)
    R0 = _any_rotation_to_minus_z(np.stack([ce * np.cos(az), ce * np.sin(az), np.sin(el)], axis=1))
    phi = float(inplane_z) - np.arctan2(R0[:, 1, 2], R0[:, 0, 2])
    c, s = np.cos(phi), np.sin(phi)
    Rz = np.zeros((az.size, 3, 3))
    Rz[:, 0, 0], Rz[:, 0, 1], Rz[:, 1, 0], Rz[:, 1, 1], Rz[:, 2, 2] = c, -s, s, c, 1.0
    return ray_rotation(r) @ Rz @ R0, t
