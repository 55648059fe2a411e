"""Symmetry.transforms against bop_toolkit's rule: the continuous rotations composed with the discrete set."""

import numpy as np
from scipy.spatial.transform import Rotation

from kosnet.objects.symmetry import CONTINUOUS_Z, Symmetry


def _rigid(R: np.ndarray, t=(0.0, 0.0, 0.0)) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


FLIP_X = _rigid(Rotation.from_euler("x", 180, degrees=True).as_matrix())


def _contains(transforms, T) -> bool:
    return any(np.allclose(S, T, atol=1e-9) for S in transforms)


def test_a_continuous_axis_is_composed_with_each_discrete_transform():
    sym = Symmetry(continuous_axes=CONTINUOUS_Z.continuous_axes, discrete=(FLIP_X,))
    transforms = sym.transforms(continuous_steps=36)
    assert len(transforms) == 72  # 36 rotations about z, each alone and after the flip
    np.testing.assert_array_equal(transforms[0], np.eye(4))
    rz90 = _rigid(Rotation.from_euler("z", 90, degrees=True).as_matrix())
    assert _contains(transforms, rz90 @ FLIP_X)  # the product, absent from a plain union
    assert _contains(transforms, FLIP_X)
    for i, T in enumerate(transforms):
        np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)
        assert not any(np.allclose(T, S, atol=1e-9) for S in transforms[:i]), i  # no duplicates


def test_every_transform_maps_a_symmetric_cylinder_onto_itself():
    import trimesh

    # A closed cylinder with 36 sides about z through an offset point, symmetric under the flip about
    # the x axis through that point: each transform must map its vertices onto its vertices.
    offset = np.array([0.01, -0.02, 0.03])
    mesh = trimesh.creation.cylinder(radius=0.04, height=0.1, sections=36)
    mesh.apply_translation(offset)
    flip = _rigid(FLIP_X[:3, :3], offset - FLIP_X[:3, :3] @ offset)
    sym = Symmetry(continuous_axes=({"axis": np.array([0, 0, 1.0]), "offset": offset},), discrete=(flip,))
    v = mesh.vertices
    for T in sym.transforms(continuous_steps=36):
        moved = v @ T[:3, :3].T + T[:3, 3]
        d = np.linalg.norm(moved[:, None, :] - v[None, :, :], axis=2).min(axis=1)
        assert d.max() < 1e-9


def test_without_continuous_axes_the_discrete_set_and_identity():
    sym = Symmetry(discrete=(FLIP_X,))
    transforms = sym.transforms()
    assert len(transforms) == 2
    np.testing.assert_array_equal(transforms[1], FLIP_X)
    assert len(Symmetry().transforms()) == 1
