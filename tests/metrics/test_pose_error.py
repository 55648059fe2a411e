"""ADD, ADI, rotation and translation errors against hand-computed cases and brute force."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from kosnet.errors import KosnetError
from kosnet.geometry.se3 import exp_se3, so3_exp
from kosnet.metrics import SymmetryLike, add, adi, rotation_error, translation_error
from kosnet.objects.symmetry import Symmetry
from tests.helpers import random_rotation


def pose(R=None, t=(0.0, 0.0, 0.0)):
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    T[:3, 3] = t
    return T


def rot(axis, angle):
    return so3_exp(np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis) * angle)


def adi_brute_force(pose_est, pose_gt, points):
    est = points @ pose_est[:3, :3].T + pose_est[:3, 3]
    gt = points @ pose_gt[:3, :3].T + pose_gt[:3, 3]
    d = np.linalg.norm(gt[:, None, :] - est[None, :, :], axis=2)
    return float(np.mean(d.min(axis=1)))


POINTS = np.random.default_rng(0).normal(scale=0.05, size=(200, 3))


def test_add_of_a_pure_translation_is_its_norm():
    T0 = pose(random_rotation(np.random.default_rng(1)), (0.1, 0.2, 0.8))
    T1 = T0.copy()
    T1[:3, 3] += [0.003, -0.004, 0.012]
    assert add(T1, T0, POINTS) == pytest.approx(0.013, abs=1e-15)
    assert add(T0, T0, POINTS) == 0.0


def test_add_of_a_rotation_about_z_on_a_circle():
    # Points on a circle of radius r about z; rotating by theta moves each by the chord 2 r sin(theta / 2).
    r, theta = 0.07, math.radians(30.0)
    phi = np.linspace(0.0, 2.0 * math.pi, 12, endpoint=False)
    pts = np.stack([r * np.cos(phi), r * np.sin(phi), np.full(12, 0.01)], axis=1)
    assert add(pose(rot([0, 0, 1], theta)), pose(), pts) == pytest.approx(
        2 * r * math.sin(theta / 2), rel=1e-12
    )


def test_adi_of_a_symmetric_point_set_under_its_symmetry_is_zero():
    square = np.array([[1, 1, 0], [-1, 1, 0], [-1, -1, 0], [1, -1, 0], [0, 0, 0.5]], dtype=float) * 0.05
    T_gt = pose(random_rotation(np.random.default_rng(2)), (0.0, 0.1, 0.7))
    T_est = T_gt @ pose(rot([0, 0, 1], math.pi / 2))
    assert adi(T_est, T_gt, square) == pytest.approx(0.0, abs=1e-15)
    assert add(T_est, T_gt, square) == pytest.approx(
        4 / 5 * 0.05 * 2.0, rel=1e-12
    )  # 4 corners move by 2 * 0.05


def test_adi_hand_computed():
    pts = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    # gt points (0,0,0) and (1,0,0); est points (0.3,0,0) and (1.3,0,0): nearest 0.3 and 0.3.
    assert adi(pose(t=(0.3, 0, 0)), pose(), pts) == pytest.approx(0.3)
    # A shift of 0.6: gt (0) -> est (0.6): 0.6; gt (1) -> est (0.6): 0.4. Mean 0.5 (ADD would be 0.6).
    assert adi(pose(t=(0.6, 0, 0)), pose(), pts) == pytest.approx(0.5)
    assert add(pose(t=(0.6, 0, 0)), pose(), pts) == pytest.approx(0.6)


@pytest.mark.parametrize("seed", range(5))
def test_adi_kd_tree_agrees_with_brute_force(seed):
    rng = np.random.default_rng(seed)
    pts = rng.normal(scale=0.04, size=(150, 3))
    T_gt = pose(random_rotation(rng), rng.normal(size=3))
    T_est = T_gt @ exp_se3(rng.normal(scale=[0.2, 0.2, 0.2, 0.01, 0.01, 0.01]))
    assert adi(T_est, T_gt, pts) == pytest.approx(adi_brute_force(T_est, T_gt, pts), rel=1e-12, abs=1e-15)
    assert adi(T_est, T_gt, pts) <= add(T_est, T_gt, pts) + 1e-15


def test_bad_inputs():
    with pytest.raises(KosnetError, match=r"^points: expected an \(N, 3\) array"):
        add(np.eye(4), np.eye(4), np.zeros((0, 3)))
    with pytest.raises(KosnetError, match=r"^pose_est: expected a 4x4 matrix"):
        add(np.eye(3), np.eye(4), POINTS)
    with pytest.raises(KosnetError, match=r"^pose_gt: expected finite entries"):
        adi(np.eye(4), np.full((4, 4), np.nan), POINTS)


def test_translation_error():
    assert translation_error([0.0, 0.3, 0.4], [0.0, 0.0, 0.0]) == pytest.approx(0.5)
    assert translation_error(pose(t=(1, 2, 3)), pose(t=(1, 2, 5))) == pytest.approx(2.0)
    with pytest.raises(KosnetError):
        translation_error([0.0, 1.0], [0.0, 0.0, 0.0])


def test_rotation_error_plain_including_near_zero_and_pi():
    R = random_rotation(np.random.default_rng(3))
    assert rotation_error(R, R) == pytest.approx(0.0, abs=2e-8)
    assert rotation_error(R @ rot([1, 2, 3], 0.5), R) == pytest.approx(0.5, abs=1e-12)
    for angle in (1e-9, 1e-5, math.pi - 1e-7, math.pi - 1e-11):
        assert rotation_error(R @ rot([0.3, -1, 0.2], angle), R) == pytest.approx(angle, abs=1e-12)
    assert rotation_error(pose(rot([0, 0, 1], 1.0)), pose()) == pytest.approx(1.0)  # 4x4 accepted


BOX = Symmetry(discrete=tuple(pose(rot(ax, math.pi)) for ax in ([1, 0, 0], [0, 1, 0], [0, 0, 1])))
CAN = Symmetry(continuous_axes=({"axis": np.array([0.0, 0.0, 1.0]), "offset": np.zeros(3)},))


def test_rotation_error_discrete_symmetry():
    R = random_rotation(np.random.default_rng(4))
    for k in range(3):
        S = BOX.discrete[k][:3, :3]
        assert rotation_error(R @ S, R) == pytest.approx(math.pi, abs=1e-9)
        assert rotation_error(R @ S, R, BOX) == pytest.approx(0.0, abs=2e-8)
    # 10 deg away from a flip: the error is 10 deg, not 170.
    R_est = R @ BOX.discrete[0][:3, :3] @ rot([0, 0, 1], math.radians(10))
    assert rotation_error(R_est, R, BOX) == pytest.approx(math.radians(10), abs=1e-12)


def test_rotation_error_continuous_axis():
    R = random_rotation(np.random.default_rng(5))
    assert isinstance(CAN, SymmetryLike)
    for spin in (0.3, 2.0, -3.0):
        assert rotation_error(R @ rot([0, 0, 1], spin), R, CAN) == pytest.approx(0.0, abs=2e-8)
    # A tilt of the axis by 10 deg plus any spin: the error is the tilt.
    R_est = R @ rot([1, 0, 0], math.radians(10)) @ rot([0, 0, 1], 1.234)
    assert rotation_error(R_est, R, CAN) == pytest.approx(math.radians(10), abs=1e-12)
    # An upside-down can is pi off, unless a flip is declared as well.
    flipped = R @ rot([1, 0, 0], math.pi)
    assert rotation_error(flipped, R, CAN) == pytest.approx(math.pi, abs=1e-9)
    can_and_flip = SimpleNamespace(
        continuous_axes=CAN.continuous_axes, discrete=[pose(rot([1, 0, 0], math.pi))]
    )
    assert rotation_error(flipped, R, can_and_flip) == pytest.approx(0.0, abs=2e-8)


def test_rotation_error_duck_typed_symmetry_and_sphere():
    R = random_rotation(np.random.default_rng(6))
    tilted_axis = SimpleNamespace(
        continuous_axes=[{"axis": [0.0, 2.0, 0.0], "offset": [0.0, 0.0, 0.01]}], discrete=[]
    )
    assert rotation_error(R @ rot([0, 1, 0], 1.0), R, tilted_axis) == pytest.approx(0.0, abs=2e-8)
    sphere = SimpleNamespace(continuous_axes=[{"axis": [0, 0, 1]}, {"axis": [1, 0, 0]}], discrete=[])
    assert rotation_error(random_rotation(np.random.default_rng(7)), R, sphere) == 0.0
    none = SimpleNamespace(continuous_axes=[], discrete=[])
    assert rotation_error(R @ rot([1, 0, 0], 0.4), R, none) == pytest.approx(0.4)
    with pytest.raises(KosnetError, match="non-zero axis"):
        rotation_error(R, R, SimpleNamespace(continuous_axes=[{"axis": [0, 0, 0]}], discrete=[]))
