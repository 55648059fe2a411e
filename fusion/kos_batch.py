"""The KOS map (DESIGN section 4) and its Jacobian, vectorised over many poses and cameras.

:func:`kosnet.geometry.kos_from_pose` and :func:`kosnet.geometry.kos_jacobian` work on one pose; fusion
evaluates hundreds of hypotheses against every view at once, so this module computes the same
quantities for arrays ``cam_from_obj`` of shape ``(..., 4, 4)`` with camera parameters broadcast
against the leading axes. Jacobian columns are the right-perturbation tangent ``[omega, v]`` of
``cam_from_obj`` (GTSAM); tests pin every row against ``kos_jacobian`` and central differences.

Besides the KOS quantities it returns the two "definedness" magnitudes that fusion uses to
down-weight angles near their singularities: ``rho_az = hypot(v_x, v_y)`` (azimuth is undefined at
the poles, rho_az = 0) and ``rho_ip = |xy part of R_v e_x|`` (in-plane-x is undefined when the
object's x-axis is on the viewing ray, rho_ip = 0), with their gradients.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kosnet.geometry.kos import inplane_z_from_north  # re-exported: fusion code imports it from here

__all__ = ["KOSBatch", "kos_batch", "poses_from_kos_batch", "inplane_z_from_north", "TWO_PI"]

TWO_PI = 2.0 * np.pi
_EPS = 1e-12


@dataclass(frozen=True)
class KOSBatch:
    """KOS quantities of a batch of poses; leading shape ``S`` of the input poses.

    Attributes:
        valid: (S) bool: in front of the camera, outside the bounding sphere, north point in front.
        center: (S, 2) px. north: (S, 2) px. radius: (S) px.
        azimuth, elevation, inplane_x: (S) radians (azimuth and in-plane in [0, 2 pi)).
        rho_az, rho_ip: (S) in [0, 1], the definedness of azimuth and in-plane-x.
        J_center, J_north: (S, 2, 6). J_radius, J_azimuth, J_elevation, J_inplane_x, J_rho_az,
            J_rho_ip: (S, 6). None when Jacobians were not requested.
    """

    valid: np.ndarray
    center: np.ndarray
    north: np.ndarray
    radius: np.ndarray
    azimuth: np.ndarray
    elevation: np.ndarray
    inplane_x: np.ndarray
    rho_az: np.ndarray
    rho_ip: np.ndarray
    J_center: np.ndarray | None = None
    J_north: np.ndarray | None = None
    J_radius: np.ndarray | None = None
    J_azimuth: np.ndarray | None = None
    J_elevation: np.ndarray | None = None
    J_inplane_x: np.ndarray | None = None
    J_rho_az: np.ndarray | None = None
    J_rho_ip: np.ndarray | None = None


def _rows_proj(p: np.ndarray, A: np.ndarray, fx: np.ndarray, fy: np.ndarray) -> np.ndarray:
    """d(pixel) = P(p) A for camera-frame points p (S, 3) and derivative blocks A (S, 3, k) -> (S, 2, k)."""
    iz = 1.0 / p[..., 2]
    u = (fx * iz)[..., None] * (A[..., 0, :] - (p[..., 0] * iz)[..., None] * A[..., 2, :])
    v = (fy * iz)[..., None] * (A[..., 1, :] - (p[..., 1] * iz)[..., None] * A[..., 2, :])
    return np.stack([u, v], axis=-2)


def kos_batch(
    cam_from_obj: np.ndarray,
    fx: np.ndarray,
    fy: np.ndarray,
    cx: np.ndarray,
    cy: np.ndarray,
    bounding_radius: float,
    north_point: np.ndarray,
    *,
    jacobians: bool = False,
) -> KOSBatch:
    """KOS quantities (and optionally Jacobians) of poses ``cam_from_obj`` (S, 4, 4).

    Args:
        cam_from_obj: (S..., 4, 4) rigid transforms, metres.
        fx, fy, cx, cy: intrinsics (px), arrays broadcastable to S.
        bounding_radius: R_s, metres. north_point: (3,) N in the object frame, metres.
        jacobians: also return the Jacobians w.r.t. the right-perturbation tangent.

    Returns:
        A :class:`KOSBatch`. Entries where ``valid`` is False hold finite placeholder values.
    """
    T = np.asarray(cam_from_obj, dtype=np.float64)
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    R_s = float(bounding_radius)
    N = np.asarray(north_point, dtype=np.float64).reshape(3)

    n_cam = R @ N + t
    d = np.sqrt(np.sum(t * t, axis=-1))
    valid = (t[..., 2] > 1e-9) & (d > R_s * (1.0 + 1e-9)) & (n_cam[..., 2] > 1e-9)
    if not np.all(valid):
        # Placeholders keep the arithmetic finite where the pose is invalid; callers mask with `valid`.
        t = np.where(valid[..., None], t, np.array([0.0, 0.0, 2.0 * R_s + 1.0]))
        n_cam = np.where(valid[..., None], n_cam, t)
        d = np.sqrt(np.sum(t * t, axis=-1))
    tz, nz = t[..., 2], n_cam[..., 2]
    center = np.stack([fx * t[..., 0] / tz + cx, fy * t[..., 1] / tz + cy], axis=-1)
    north = np.stack([fx * n_cam[..., 0] / nz + cx, fy * n_cam[..., 1] / nz + cy], axis=-1)
    f = np.sqrt(fx * fy)
    dd2 = d * d - R_s * R_s
    radius = f * R_s / np.sqrt(dd2)

    r = t / d[..., None]
    v = -np.sum(r[..., :, None] * R, axis=-2)  # -R^T r
    vx, vy, vz = v[..., 0], v[..., 1], v[..., 2]
    rho2 = vx * vx + vy * vy
    rho_az = np.sqrt(rho2)
    azimuth = np.arctan2(vy, vx) % TWO_PI
    elevation = np.arctan2(vz, rho_az)

    rx, ry, rz = r[..., 0], r[..., 1], r[..., 2]
    s = 1.0 / (1.0 + rz)
    q = R[..., :, 0]
    q0, q1, q2 = q[..., 0], q[..., 1], q[..., 2]
    rq = rx * q0 + ry * q1
    # e1, e2: the virtual camera's x and y axes (columns of ray_rotation(r)).
    alpha = q0 - rx * s * rq - rx * q2
    beta = q1 - ry * s * rq - ry * q2
    rhox2 = alpha * alpha + beta * beta
    rho_ip = np.sqrt(rhox2)
    inplane_x = np.arctan2(beta, alpha) % TWO_PI

    if not jacobians:
        return KOSBatch(valid, center, north, radius, azimuth, elevation, inplane_x, rho_az, rho_ip)

    shape = t.shape[:-1]
    # Centre: dt = R dv (translation block only).
    J_center = np.zeros(shape + (2, 6))
    J_center[..., 3:6] = _rows_proj(t, R, fx, fy)
    # North point: dn = R [A | I] xi with A = -[N]x.
    B = np.concatenate([-_skew(N), np.eye(3)], axis=1)
    J_north = _rows_proj(n_cam, R @ B, fx, fy)
    # Radius: d(|t|) = r^T R dv = -v^T dv.
    drho_dd = -f * R_s * d / dd2**1.5
    J_radius = np.zeros(shape + (6,))
    J_radius[..., 3:6] = -drho_dd[..., None] * v
    # Viewpoint: dv = [v]x domega - (I - v v^T) / d dv_t; closed forms for azimuth and elevation.
    id_ = 1.0 / d
    irho2 = 1.0 / np.maximum(rho2, _EPS)
    irho = np.sqrt(irho2)
    zero = np.zeros_like(vx)
    J_azimuth = np.stack(
        [vx * vz * irho2, vy * vz * irho2, -rho2 * irho2, vy * id_ * irho2, -vx * id_ * irho2, zero], axis=-1
    )
    J_elevation = np.stack(
        [-vy * irho, vx * irho, zero, vz * vx * id_ * irho, vz * vy * id_ * irho, -rho2 * id_ * irho], axis=-1
    )
    J_rho_az = -vz[..., None] * J_elevation
    # In-plane x: atan2(e2 . q, e1 . q). d alpha = (q^T de1/dr) dr + e1^T dq, dr = (R + r v^T) / d dv_t,
    # dq = [0, -R[:, 2], R[:, 1]] domega.
    s2 = s * s
    qde1 = np.stack([-2.0 * rx * s * q0 - ry * s * q1 - q2, -rx * s * q1, s2 * rx * rq], axis=-1)
    qde2 = np.stack([-ry * s * q0, -rx * s * q0 - 2.0 * ry * s * q1 - q2, s2 * ry * rq], axis=-1)
    e1 = np.stack([1.0 - rx * rx * s, -rx * ry * s, -rx], axis=-1)
    e2 = np.stack([-rx * ry * s, 1.0 - ry * ry * s, -ry], axis=-1)
    c1, c2 = R[..., :, 1], R[..., :, 2]

    def d_of(e: np.ndarray, qde: np.ndarray) -> np.ndarray:
        dw = np.stack([zero, -np.sum(e * c2, axis=-1), np.sum(e * c1, axis=-1)], axis=-1)
        dvt = (np.sum(qde[..., :, None] * R, axis=-2) + np.sum(qde * r, axis=-1)[..., None] * v) * id_[
            ..., None
        ]
        return np.concatenate([dw, dvt], axis=-1)

    d_alpha = d_of(e1, qde1)
    d_beta = d_of(e2, qde2)
    irhox2 = 1.0 / np.maximum(rhox2, _EPS)
    J_inplane_x = (alpha[..., None] * d_beta - beta[..., None] * d_alpha) * irhox2[..., None]
    J_rho_ip = (alpha[..., None] * d_alpha + beta[..., None] * d_beta) * np.sqrt(irhox2)[..., None]
    return KOSBatch(
        valid,
        center,
        north,
        radius,
        azimuth,
        elevation,
        inplane_x,
        rho_az,
        rho_ip,
        J_center,
        J_north,
        J_radius,
        J_azimuth,
        J_elevation,
        J_inplane_x,
        J_rho_az,
        J_rho_ip,
    )


def _skew(w: np.ndarray) -> np.ndarray:
    x, y, z = w
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def _skew_batch(w: np.ndarray) -> np.ndarray:
    out = np.zeros(w.shape[:-1] + (3, 3))
    out[..., 0, 1] = -w[..., 2]
    out[..., 0, 2] = w[..., 1]
    out[..., 1, 0] = w[..., 2]
    out[..., 1, 2] = -w[..., 0]
    out[..., 2, 0] = -w[..., 1]
    out[..., 2, 1] = w[..., 0]
    return out


def poses_from_kos_batch(
    center_px: np.ndarray,
    radius_px: np.ndarray,
    azimuth: np.ndarray,
    elevation: np.ndarray,
    inplane: np.ndarray,
    use_z: np.ndarray,
    fx: np.ndarray,
    fy: np.ndarray,
    cx: np.ndarray,
    cy: np.ndarray,
    bounding_radius: float,
) -> np.ndarray:
    """Vectorised :func:`kosnet.geometry.pose_from_kos`: (K,) KOS parameters -> (K, 4, 4) ``cam_from_obj``.

    Args:
        center_px: (K, 2). radius_px, azimuth, elevation, inplane: (K,) (px, radians).
        use_z: (K,) bool: ``inplane`` is in-plane-z (True) or in-plane-x (False).
        fx, fy, cx, cy: (K,) or scalars. bounding_radius: R_s, metres.
    """
    c = np.asarray(center_px, dtype=np.float64).reshape(-1, 2)
    K = c.shape[0]
    fx, fy, cx, cy = (np.broadcast_to(np.asarray(a, dtype=np.float64), (K,)) for a in (fx, fy, cx, cy))
    ray = np.stack([(c[:, 0] - cx) / fx, (c[:, 1] - cy) / fy, np.ones(K)], axis=-1)
    r = ray / np.linalg.norm(ray, axis=-1, keepdims=True)
    f = np.sqrt(fx * fy)
    d = bounding_radius * np.sqrt(1.0 + (f / np.asarray(radius_px, dtype=np.float64)) ** 2)
    az = np.asarray(azimuth, dtype=np.float64)
    el = np.asarray(elevation, dtype=np.float64)
    ce = np.cos(el)
    v = np.stack([ce * np.cos(az), ce * np.sin(az), np.sin(el)], axis=-1)
    helper = np.where((np.abs(v[:, 0]) < 0.9)[:, None], np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
    row0 = np.cross(helper, v)
    row0 /= np.linalg.norm(row0, axis=-1, keepdims=True)
    row2 = -v
    row1 = np.cross(row2, row0)
    R0 = np.stack([row0, row1, row2], axis=-2)
    col = np.where(np.asarray(use_z, dtype=bool)[:, None], R0[:, :, 2], R0[:, :, 0])
    phi = np.asarray(inplane, dtype=np.float64) - np.arctan2(col[:, 1], col[:, 0])
    cphi, sphi = np.cos(phi), np.sin(phi)
    Rz = np.zeros((K, 3, 3))
    Rz[:, 0, 0], Rz[:, 0, 1], Rz[:, 1, 0], Rz[:, 1, 1], Rz[:, 2, 2] = cphi, -sphi, sphi, cphi, 1.0
    rx, ry, rz = r[:, 0], r[:, 1], r[:, 2]
    s = 1.0 / (1.0 + rz)
    R_ray = np.stack(
        [
            np.stack([1.0 - rx * rx * s, -rx * ry * s, rx], axis=-1),
            np.stack([-rx * ry * s, 1.0 - ry * ry * s, ry], axis=-1),
            np.stack([-rx, -ry, rz], axis=-1),
        ],
        axis=-2,
    )
    T = np.zeros((K, 4, 4))
    T[:, :3, :3] = R_ray @ Rz @ R0
    T[:, :3, 3] = d[:, None] * r
    T[:, 3, 3] = 1.0
    return T
