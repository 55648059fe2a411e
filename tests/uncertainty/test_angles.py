"""angle_stds, pose_covariance and the label modes: pure maths, no rendering."""

import math

import numpy as np
import pytest

from kosnet.errors import KosnetError
from kosnet.geometry import kos_from_pose, retract
from kosnet.objects import load_object
from kosnet.objects.symmetry import Symmetry
from kosnet.uncertainty import (
    ANGLE_NAMES,
    CIRCULAR_STD_CAP_RAD,
    ELEVATION_STD_CAP_RAD,
    SPIKE_STD_RAD,
    PosePrior,
    UncertaintyError,
    angle_stds,
    label_stds,
    orbit_pose,
    pose_covariance,
    reference_camera,
    remove_symmetric_directions,
    spike_stds,
    symmetry_generators,
)
from tests.helpers import numerical_jacobian

MUG = load_object("mug")
CAN = load_object("can")
CAM = reference_camera()
POSE = orbit_pose(math.radians(40.0), math.radians(25.0), 0.5, roll_rad=0.2)


def random_information(rng, scale=1e4, rank=6):
    A = rng.normal(size=(rank, 6)) * np.array([1, 1, 1, 30, 30, 30])
    return scale * (A.T @ A) / rank


def angle_values(T):
    k = kos_from_pose(T, CAM, MUG)
    return np.array([k.azimuth, k.elevation, k.inplane_x, k.inplane_z])


def test_matches_independent_propagation():
    rng = np.random.default_rng(0)
    L = random_information(rng)
    prior = PosePrior(sigma_rot_rad=2.0, sigma_m=0.5)
    C = np.linalg.inv(L + np.diag([0.25] * 3 + [4.0] * 3))
    J = numerical_jacobian(angle_values, POSE, eps=1e-7, wrap_rows=(0, 2, 3))
    expected = np.sqrt(np.diag(J @ C @ J.T))
    got = angle_stds(L, POSE, CAM, MUG, prior=prior)
    np.testing.assert_allclose([got[n] for n in ANGLE_NAMES], expected, rtol=1e-5)
    np.testing.assert_allclose([got["raw"][n] for n in ANGLE_NAMES], expected, rtol=1e-5)
    np.testing.assert_allclose(pose_covariance(L, MUG, prior=prior), C, rtol=1e-9, atol=1e-15)


def test_monte_carlo_agrees_with_linearisation():
    # Sample the tangent Gaussian, push samples through the exact KOS map: the spread matches.
    rng = np.random.default_rng(1)
    L = random_information(rng, scale=1e6)
    C = pose_covariance(L, MUG)
    xs = rng.multivariate_normal(np.zeros(6), C, size=4000)
    base = angle_values(POSE)
    d = np.array([angle_values(retract(POSE, x)) - base for x in xs])
    d[:, [0, 2, 3]] = (d[:, [0, 2, 3]] + math.pi) % (2 * math.pi) - math.pi
    got = angle_stds(L, POSE, CAM, MUG)
    np.testing.assert_allclose(d.std(axis=0), [got[n] for n in ANGLE_NAMES], rtol=0.06)


def test_zero_information_gives_the_uniform_caps():
    got = angle_stds(np.zeros((6, 6)), POSE, CAM, MUG)
    for name in ("azimuth", "inplane_x", "inplane_z"):
        assert got[name] == pytest.approx(CIRCULAR_STD_CAP_RAD)
    assert got["elevation"] == pytest.approx(ELEVATION_STD_CAP_RAD)
    assert math.degrees(CIRCULAR_STD_CAP_RAD) == pytest.approx(103.92, abs=0.01)
    assert all(math.isfinite(v) for v in got["raw"].values())


def test_continuous_symmetry_projects_out_z_rotation():
    rng = np.random.default_rng(2)
    L = random_information(rng)
    Ls = remove_symmetric_directions(L, CAN.symmetry)
    np.testing.assert_array_equal(Ls[2], 0.0)
    np.testing.assert_array_equal(Ls[:, 2], 0.0)
    keep = [0, 1, 3, 4, 5]
    np.testing.assert_allclose(Ls[np.ix_(keep, keep)], L[np.ix_(keep, keep)], rtol=1e-12)
    got = angle_stds(L, POSE, CAM, CAN)
    assert got["azimuth"] == pytest.approx(CIRCULAR_STD_CAP_RAD)
    assert got["inplane_x"] > math.radians(60.0)
    assert got["raw"]["azimuth"] < math.radians(5.0)
    # Elevation does not depend on the z rotation, and the other directions keep their information
    # (their coupling to the spurious z column is dropped, so they can only get sharper).
    assert got["elevation"] <= got["raw"]["elevation"] * (1 + 1e-9)


def test_offset_axis_generator_is_in_the_null_space():
    sym = Symmetry(
        continuous_axes=({"axis": np.array([0.0, 1.0, 1.0]), "offset": np.array([0.01, 0.0, 0.02])},)
    )
    g = symmetry_generators(sym)[0]
    # Rotating about the axis by a small angle moves the offset point not at all.
    o = np.array([0.01, 0.0, 0.02])
    T = retract(np.eye(4), 1e-6 * g)
    np.testing.assert_allclose(T[:3, :3] @ o + T[:3, 3], o, atol=1e-12)
    L = remove_symmetric_directions(random_information(np.random.default_rng(3)), sym)
    assert np.linalg.norm(L @ g) < 1e-9 * np.linalg.norm(L)


def test_azimuth_is_capped_at_the_pole():
    top = orbit_pose(0.3, math.pi / 2, 0.5)
    got = angle_stds(np.eye(6) * 1e8, top, CAM, MUG)
    assert got["azimuth"] == pytest.approx(CIRCULAR_STD_CAP_RAD)
    assert got["inplane_z"] == pytest.approx(CIRCULAR_STD_CAP_RAD)
    assert got["inplane_x"] < math.radians(1.0)
    near = orbit_pose(0.3, math.pi / 2 - 1e-3, 0.5)
    assert angle_stds(np.eye(6) * 1e6, near, CAM, MUG)["azimuth"] > math.radians(20.0)


@pytest.mark.parametrize(
    ("bad", "field"),
    [
        (np.eye(5), "information"),
        (np.full((6, 6), np.nan), "information"),
        (np.triu(np.ones((6, 6))), "information"),
        (-np.eye(6), "information"),
        ("nope", "information"),
    ],
)
def test_bad_information_is_rejected(bad, field):
    with pytest.raises(UncertaintyError) as err:
        angle_stds(bad, POSE, CAM, MUG)
    assert err.value.field == field
    assert isinstance(err.value, KosnetError) and isinstance(err.value, ValueError)


def test_bad_prior_is_rejected():
    with pytest.raises(UncertaintyError, match="prior.sigma_m"):
        PosePrior(sigma_m=0.0)
    with pytest.raises(UncertaintyError, match="prior"):
        angle_stds(np.eye(6), POSE, CAM, MUG, prior=np.zeros((6, 6)))


def test_covariance_is_symmetric_positive_definite():
    C = pose_covariance(np.zeros((6, 6)), CAN)
    np.testing.assert_allclose(C, np.diag([CIRCULAR_STD_CAP_RAD**2] * 3 + [1.0] * 3))
    L = random_information(np.random.default_rng(4), scale=1e9)
    C = pose_covariance(L, CAN)
    assert np.allclose(C, C.T) and np.linalg.eigvalsh(C).min() > 0
    assert C[2, 2] == pytest.approx(CIRCULAR_STD_CAP_RAD**2)


def test_label_modes():
    spike = label_stds("spike", POSE, CAM, MUG)
    assert all(spike[n] == pytest.approx(SPIKE_STD_RAD) for n in ANGLE_NAMES)
    assert math.degrees(SPIKE_STD_RAD) == pytest.approx(3.0)
    can = spike_stds(CAN)
    assert can["azimuth"] == pytest.approx(CIRCULAR_STD_CAP_RAD) and can["raw"]["azimuth"] == SPIKE_STD_RAD
    assert can["elevation"] == pytest.approx(SPIKE_STD_RAD)
    L = random_information(np.random.default_rng(5))
    assert label_stds("fd", POSE, CAM, MUG, information=L) == angle_stds(L, POSE, CAM, MUG)
    with pytest.raises(UncertaintyError, match="mode"):
        label_stds("gaussian", POSE, CAM, MUG)
    with pytest.raises(UncertaintyError, match="information"):
        label_stds("fd", POSE, CAM, MUG)


@pytest.mark.parametrize("off_pole_rad", [0.0, 1e-5, 1e-3, 1e-2, 0.2])
def test_the_elevation_spread_near_a_pole_matches_monte_carlo(off_pole_rad):
    # At 90 deg the elevation's first-order row vanishes (it was 0 there); its true spread is the RMS
    # tilt of the viewing ray. Against the RMS elevation error of 4,000 poses drawn on the manifold.
    import gtsam

    from kosnet.uncertainty import angle_stds_from_covariance, orbit_pose, reference_camera

    mug = load_object("mug")
    camera = reference_camera()
    T = orbit_pose(0.3, math.pi / 2 - off_pole_rad, 0.5)
    # A correlated covariance: rotation sigmas 1-2.5 deg, translation 1-3 mm, tilted by a random basis.
    Q, _ = np.linalg.qr(np.random.default_rng(4).normal(size=(6, 6)))
    S = np.diag(np.radians([1.0, 1.8, 2.5]).tolist() + [0.001, 0.002, 0.003])
    C = S @ (0.7 * np.eye(6) + 0.3 * Q @ np.diag([0.2, 0.5, 1, 1.5, 2, 0.8]) @ Q.T) @ S
    std = angle_stds_from_covariance(C, T, camera, mug)["elevation"]
    el0 = kos_from_pose(T, camera, mug).elevation
    pose = gtsam.Pose3(T)
    draws = np.random.default_rng(5).multivariate_normal(np.zeros(6), C, 4000)
    drawn = [pose.compose(gtsam.Pose3.Expmap(x)).matrix() for x in draws]
    err = [kos_from_pose(P, camera, mug).elevation - el0 for P in drawn]
    rms = math.sqrt(float(np.mean(np.square(err))))
    assert std == pytest.approx(rms, rel=0.08), (math.degrees(std), math.degrees(rms))


@pytest.mark.parametrize("name", ["plate", "can"])
def test_a_symmetric_objects_elevation_spread_near_a_pole_ignores_the_prior_about_its_axis(name):
    # The prior's wide spread about the symmetry axis moves no viewing ray. Drawn together with the
    # small tilts, it spun them round and took the plate's labels from 1.3 to 18 degrees beyond 60
    # degrees of elevation; the spread must be continuous across the 30-degree switch to the exact
    # map and the same for any prior width about the axis.
    obj = load_object(name)
    camera = reference_camera()
    info = np.diag([3e3, 2e3, 1e3, 4e6, 5e6, 1e6])

    def elevation_std(el_deg, sigma_rot):
        T = orbit_pose(0.3, math.radians(el_deg), 0.5)
        prior = PosePrior(sigma_rot_rad=sigma_rot)
        return angle_stds(info, T, camera, obj, prior=prior)["elevation"]

    for el in (60.5, 70.0, 80.0, 89.0):
        assert elevation_std(el, CIRCULAR_STD_CAP_RAD) == pytest.approx(elevation_std(el, 0.5), rel=0.02)
    first_order, exact = elevation_std(59.9, CIRCULAR_STD_CAP_RAD), elevation_std(60.1, CIRCULAR_STD_CAP_RAD)
    assert exact == pytest.approx(first_order, rel=0.05)
