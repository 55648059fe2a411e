"""The KOS representation (DESIGN section 4): round trips, singular cases, outside references."""

import dataclasses
import math
import re

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from kosnet.errors import GeometryError
from kosnet.geometry import KOS_ROWS, CameraIntrinsics, KOSParams, kos_from_pose, kos_jacobian, pose_from_kos
from kosnet.geometry.kos import poses_from_kos_z, viewpoint_vector
from kosnet.objects import load_object
from tests.helpers import (
    anisotropic_camera,
    default_camera,
    look_at_pose,
    numerical_jacobian,
    random_pose_in_view,
)

MUG = load_object("mug")
CAM = default_camera()
ANISO = anisotropic_camera()  # fx != fy: a square camera hides fx / fy mix-ups
CAMERAS = pytest.mark.parametrize("camera", [CAM, ANISO], ids=["square", "anisotropic"])
TWO_PI = 2 * math.pi


def independent_kos(cam_from_obj, camera, obj):
    """A second implementation of DESIGN section 4, written from the text with other tools."""
    R, t = cam_from_obj[:3, :3], cam_from_obj[:3, 3]
    center, _ = cv2.projectPoints(np.zeros((1, 3)), cv2.Rodrigues(R)[0], t, camera.K, None)
    north, _ = cv2.projectPoints(obj.north_point[None], cv2.Rodrigues(R)[0], t, camera.K, None)
    cam_centre_obj = -R.T @ t  # the camera centre in the object frame
    v = cam_centre_obj / np.linalg.norm(cam_centre_obj)
    d = np.linalg.norm(t)
    half_angle = math.asin(obj.bounding_radius / d)
    radius = math.sqrt(camera.fx * camera.fy) * math.tan(half_angle)
    r = t / d
    axis = np.cross([0.0, 0.0, 1.0], r)
    angle = math.acos(np.clip(r[2], -1, 1))
    R_ray = Rotation.from_rotvec(axis / np.linalg.norm(axis) * angle).as_matrix() if angle > 0 else np.eye(3)
    R_v = R_ray.T @ R

    def image_direction(axis_obj):
        # Project O and O + eps * axis through the virtual camera (it looks straight at O).
        pts = np.stack([np.zeros(3), 1e-4 * axis_obj])
        uv, _ = cv2.projectPoints(pts, cv2.Rodrigues(R_v)[0], np.array([0.0, 0.0, d]), np.eye(3), None)
        delta = uv[1, 0] - uv[0, 0]
        return math.atan2(delta[1], delta[0]) % TWO_PI

    return {
        "center": center[0, 0],
        "north": north[0, 0],
        "radius": radius,
        "azimuth": math.atan2(v[1], v[0]) % TWO_PI,
        "elevation": math.asin(np.clip(v[2], -1, 1)),
        "inplane_x": image_direction(np.array([1.0, 0, 0])),
        "inplane_z": image_direction(np.array([0, 0, 1.0])),
    }


def angle_diff(a, b):
    return abs((a - b + math.pi) % TWO_PI - math.pi)


def assert_matches_independent(T, tol=1e-7, camera=CAM):
    p = kos_from_pose(T, camera, MUG)
    ref = independent_kos(T, camera, MUG)
    np.testing.assert_allclose(p.center_px, ref["center"], atol=1e-7)
    np.testing.assert_allclose(p.north_px, ref["north"], atol=1e-7)
    assert p.radius_px == pytest.approx(ref["radius"], abs=1e-9)
    assert angle_diff(p.elevation, ref["elevation"]) < tol
    if abs(math.cos(p.elevation)) > 1e-6:
        assert angle_diff(p.azimuth, ref["azimuth"]) < tol
    v = viewpoint_vector(p.azimuth, p.elevation)
    if math.sqrt(1 - v[0] ** 2) > 1e-3:
        assert angle_diff(p.inplane_x, ref["inplane_x"]) < 1e-6  # the reference uses a 1e-4 finite step
    if math.sqrt(1 - v[2] ** 2) > 1e-3:
        assert angle_diff(p.inplane_z, ref["inplane_z"]) < 1e-6
    for name in ("azimuth", "inplane_x", "inplane_z"):
        assert 0.0 <= getattr(p, name) < TWO_PI
    assert -math.pi / 2 <= p.elevation <= math.pi / 2


@CAMERAS
def test_random_poses_match_independent_implementation(camera):
    rng = np.random.default_rng(3)
    for _ in range(200):
        assert_matches_independent(random_pose_in_view(rng), camera=camera)


def test_project_matches_cv2_project_points():
    rng = np.random.default_rng(8)
    p = np.column_stack([rng.uniform(-0.5, 0.5, (50, 2)), rng.uniform(0.2, 3.0, 50)])
    for camera in (CAM, ANISO):
        uv, _ = cv2.projectPoints(p, np.zeros(3), np.zeros(3), camera.K, None)
        np.testing.assert_allclose(camera.project(p), uv[:, 0], atol=1e-9)


quat = st.tuples(*[st.floats(-1, 1, allow_nan=False) for _ in range(4)]).filter(
    lambda q: sum(x * x for x in q) > 1e-3
)


@settings(max_examples=300, deadline=None)
@given(
    q=quat,
    x=st.floats(-0.3, 0.3),
    y=st.floats(-0.3, 0.3),
    z=st.floats(0.3, 3.0),
    mode=st.sampled_from(["auto", "x", "z"]),
    camera=st.sampled_from([CAM, ANISO]),
)
def test_round_trip_property(q, x, y, z, mode, camera):
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(q).as_matrix()  # scipy: xyzw
    T[:3, 3] = [x, y, z]
    p = kos_from_pose(T, camera, MUG)
    v = viewpoint_vector(p.azimuth, p.elevation)
    conditioning = {"x": math.sqrt(1 - v[0] ** 2), "z": math.sqrt(1 - v[2] ** 2)}
    if mode != "auto" and conditioning[mode] < 1e-3:
        return  # the chosen angle is undefined here; "auto" covers this pose
    T2 = pose_from_kos(p, camera, MUG, inplane=mode)
    scale = 1.0 if mode == "auto" else max(1.0, 1e-3 / conditioning[mode])
    np.testing.assert_allclose(T2, T, atol=1e-11 * scale)


@pytest.mark.parametrize("elevation_deg", [90.0, -90.0, 90.0 - 1e-5, -90.0 + 1e-9, 89.999])
@pytest.mark.parametrize("roll", [0.0, 1.0, TWO_PI - 1e-12])
def test_poles_round_trip_through_inplane_x(elevation_deg, roll):
    el = math.radians(elevation_deg)
    v = np.array([math.cos(el) * math.cos(0.3), math.cos(el) * math.sin(0.3), math.sin(el)])
    # Turning the camera about its own centre moves the image of O but keeps the viewpoint v.
    camera_turn = np.eye(4)
    camera_turn[:3, :3] = Rotation.from_rotvec([0.05, -0.08, 0.2]).as_matrix()
    T = camera_turn @ look_at_pose(v, 0.7, roll)
    p = kos_from_pose(T, CAM, MUG)
    assert abs(p.elevation - el) < 1e-7
    np.testing.assert_allclose(pose_from_kos(p, CAM, MUG, "auto"), T, atol=1e-10)
    np.testing.assert_allclose(pose_from_kos(p, CAM, MUG, "x"), T, atol=1e-10)
    assert_matches_independent(T)


@pytest.mark.parametrize("sign", [1.0, -1.0])
@pytest.mark.parametrize("offset", [0.0, 1e-5, 1e-11])
def test_x_axis_on_ray_round_trips_through_inplane_z(sign, offset):
    v = np.array([sign, offset, 0.2 * offset])
    T = look_at_pose(v, 0.6, 0.4)
    p = kos_from_pose(T, CAM, MUG)
    np.testing.assert_allclose(pose_from_kos(p, CAM, MUG, "auto"), T, atol=1e-10)
    np.testing.assert_allclose(pose_from_kos(p, CAM, MUG, "z"), T, atol=1e-10)


@pytest.mark.parametrize("azimuth", [0.0, 1e-12, TWO_PI - 1e-12, math.pi])
def test_wrap_around(azimuth):
    v = viewpoint_vector(azimuth, 0.3)
    T = look_at_pose(v, 0.8, 0.0)
    p = kos_from_pose(T, CAM, MUG)
    assert 0.0 <= p.azimuth < TWO_PI
    assert angle_diff(p.azimuth, azimuth) < 1e-9
    np.testing.assert_allclose(pose_from_kos(p, CAM, MUG), T, atol=1e-12)


def test_center_matches_cv2_and_north_direction_is_inplane_z():
    rng = np.random.default_rng(5)
    for _ in range(50):
        T = random_pose_in_view(rng)
        p = kos_from_pose(T, CAM, MUG)
        uv, _ = cv2.projectPoints(np.zeros((1, 3)), cv2.Rodrigues(T[:3, :3])[0], T[:3, 3], CAM.K, None)
        np.testing.assert_allclose(p.center_px, uv[0, 0], atol=1e-9)
        # In the virtual camera (looking straight at O) the north point lies along inplane_z.
        from kosnet.geometry.kos import ray_rotation

        r = T[:3, 3] / np.linalg.norm(T[:3, 3])
        n_virtual = ray_rotation(r).T @ (T[:3, :3] @ MUG.north_point) + [0, 0, np.linalg.norm(T[:3, 3])]
        direction = math.atan2(n_virtual[1] / n_virtual[2], n_virtual[0] / n_virtual[2]) % TWO_PI
        if abs(math.cos(p.elevation)) > 1e-3:
            assert angle_diff(direction, p.inplane_z) < 1e-9


def test_radius_inverts_to_distance():
    T = look_at_pose(np.array([1.0, 0.2, 0.3]), 0.9)
    p = kos_from_pose(T, CAM, MUG)
    d = MUG.bounding_radius * math.sqrt(1 + (CAM.focal_px / p.radius_px) ** 2)
    assert d == pytest.approx(0.9, abs=1e-12)
    assert p.distance == pytest.approx(0.9, abs=1e-12)


def test_behind_camera_and_inside_sphere_raise():
    T = np.eye(4)
    T[2, 3] = -1.0
    with pytest.raises(GeometryError, match="behind the camera"):
        kos_from_pose(T, CAM, MUG)
    T[2, 3] = 0.0
    with pytest.raises(GeometryError, match="behind the camera"):
        kos_from_pose(T, CAM, MUG)
    T[2, 3] = 0.5 * MUG.bounding_radius
    with pytest.raises(GeometryError, match="inside the object's bounding sphere"):
        kos_from_pose(T, CAM, MUG)
    with pytest.raises(GeometryError, match="inside the object's bounding sphere"):
        kos_jacobian(T, CAM, MUG)


def _kos_vector(T, camera=CAM):
    p = kos_from_pose(T, camera, MUG)
    return np.array(
        [*p.center_px, p.radius_px, p.azimuth, p.elevation, p.inplane_x, p.inplane_z, *p.north_px]
    )


@CAMERAS
def test_jacobian_matches_central_differences(camera):
    rng = np.random.default_rng(11)
    assert len(KOS_ROWS) == 9
    poses = [random_pose_in_view(rng) for _ in range(30)]
    poses += [look_at_pose(np.array([1.0, 0.0, 0.0]), 0.5, 0.3), look_at_pose(np.array([0.2, 1.0, 0.8]), 0.5)]
    for T in poses:
        J = kos_jacobian(T, camera, MUG)
        Jn = numerical_jacobian(lambda T: _kos_vector(T, camera), T, wrap_rows=(3, 5, 6))
        p = kos_from_pose(T, camera, MUG)
        v = viewpoint_vector(p.azimuth, p.elevation)
        rows = [0, 1, 2, 4, 7, 8]
        if abs(v[2]) < 0.99:
            rows += [3, 6]
        if abs(v[0]) < 0.99:
            rows += [5]
        scale = np.maximum(1.0, np.abs(Jn[rows]))
        np.testing.assert_allclose(J[rows] / scale, Jn[rows] / scale, atol=2e-6)
    assert np.all(np.isfinite(kos_jacobian(look_at_pose(np.array([0.0, 0.0, 1.0]), 0.6), camera, MUG)))


def test_batched_poses_match_pose_from_kos():
    rng = np.random.default_rng(3)
    mug = load_object("mug")
    camera = CameraIntrinsics(160.0, 150.0, 60.0, 66.0, 128, 128)
    az = rng.uniform(0, 2 * np.pi, 50)
    el = np.concatenate([rng.uniform(-1.5, 1.5, 48), [np.pi / 2 - 1e-9, -np.pi / 2 + 1e-9]])
    center, radius, inplane_z = np.array([40.0, 90.0]), 17.0, 2.1
    R, t = poses_from_kos_z(center, radius, inplane_z, az, el, camera, mug)
    for i in range(az.size):
        params = KOSParams(
            center_px=center,
            north_px=center,
            radius_px=radius,
            distance=0.0,
            azimuth=az[i],
            elevation=el[i],
            inplane_x=0.0,
            inplane_z=inplane_z,
        )
        T = pose_from_kos(params, camera, mug, inplane="z")
        np.testing.assert_allclose(R[i], T[:3, :3], atol=1e-12)
        np.testing.assert_allclose(t, T[:3, 3], atol=1e-12)


# A general viewpoint: "auto" uses inplane_x here (|v_z| > |v_x|).
_GENERAL = kos_from_pose(look_at_pose(np.array([0.3, 0.5, 0.4]), 0.7, 0.2), CAM, MUG)
NAN, INF = math.nan, math.inf


def _bad(field, value, modes="auto x z"):
    """A pytest.param: KOS field -> value, the inplane modes that read it, the field the error names."""
    return pytest.param({field: value}, modes, f"kos.{field}", id=f"{field}={value!r}".replace(" ", ""))


@pytest.mark.parametrize(
    ("change", "modes", "field"),
    [
        _bad("azimuth", NAN),
        _bad("azimuth", -INF),
        _bad("elevation", NAN),
        _bad("elevation", INF),
        _bad("center_px", [NAN, 240.0]),
        _bad("center_px", [320.0, INF]),
        _bad("center_px", [1.0, 2.0, 3.0]),
        _bad("center_px", 320.0),
        _bad("radius_px", NAN),
        _bad("inplane_x", NAN, "auto x"),
        _bad("inplane_x", INF, "auto x"),
        _bad("inplane_z", NAN, "z"),
        _bad("inplane_z", -INF, "z"),
    ],
)
def test_pose_from_kos_rejects_non_finite_input_naming_the_field(change, modes, field):
    params = dataclasses.replace(_GENERAL, **change)
    for mode in modes.split():
        with pytest.raises(GeometryError, match=f"^{field}: expected") as info:
            pose_from_kos(params, CAM, MUG, inplane=mode)
        assert info.value.field == field, mode


@pytest.mark.parametrize(("change", "mode"), [({"inplane_z": NAN}, "auto"), ({"inplane_x": INF}, "z")])
def test_pose_from_kos_ignores_a_bad_inplane_angle_it_does_not_use(change, mode):
    T = pose_from_kos(dataclasses.replace(_GENERAL, **change), CAM, MUG, inplane=mode)
    np.testing.assert_allclose(T, pose_from_kos(_GENERAL, CAM, MUG, inplane=mode), atol=0.0)


def test_auto_mode_names_the_inplane_angle_it_chose():
    at_x_on_ray = kos_from_pose(look_at_pose(np.array([1.0, 0.1, 0.2]), 0.6, 0.4), CAM, MUG)
    with pytest.raises(GeometryError, match=r'^kos\.inplane_z: .*inplane="auto" uses it'):
        pose_from_kos(dataclasses.replace(at_x_on_ray, inplane_z=NAN), CAM, MUG, inplane="auto")


@pytest.mark.parametrize(
    ("args", "field"),
    [
        pytest.param({"azimuth": [0.1, NAN, 0.3]}, "azimuth[1]", id="azimuth[1]=nan"),
        pytest.param({"elevation": [0.1, 0.2, INF]}, "elevation[2]", id="elevation[2]=inf"),
        pytest.param({"inplane_z": NAN}, "inplane_z", id="inplane_z=nan"),
        pytest.param({"center_px": [NAN, 1.0]}, "center_px", id="center_px=nan"),
        pytest.param({"radius_px": INF}, "radius_px", id="radius_px=inf"),
        pytest.param({"elevation": [0.1, 0.2]}, "elevation", id="elevation-not-parallel"),
    ],
)
def test_batched_poses_reject_non_finite_input_naming_the_field(args, field):
    kw = {"center_px": [300.0, 200.0], "radius_px": 40.0, "inplane_z": 1.0}
    kw |= {"azimuth": [0.1, 0.2, 0.3], "elevation": [0.1, 0.2, 0.3]} | args
    kw = {k: np.asarray(v) if isinstance(v, list) else v for k, v in kw.items()}
    with pytest.raises(GeometryError, match=f"^{re.escape(field)}: expected") as info:
        poses_from_kos_z(camera=CAM, obj=MUG, **kw)
    assert info.value.field == field
