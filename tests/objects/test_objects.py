"""Built-in objects, mesh loading, keypoints and symmetry."""

import numpy as np
import pytest
import trimesh

from kosnet.errors import ObjectError
from kosnet.objects import BUILTIN_OBJECTS, Symmetry, load_object


@pytest.mark.parametrize("name", ["mug", "plate", "can", "box"])
def test_builtins_are_kitchen_sized_and_well_formed(name):
    obj = load_object(name)
    assert name in BUILTIN_OBJECTS
    assert 0.04 < obj.bounding_radius < 0.2
    assert np.all(np.isfinite(obj.mesh.vertices))
    kp = obj.keypoints(7)
    assert kp.shape == (7, 3)
    np.testing.assert_array_equal(kp[0], 0.0)
    np.testing.assert_allclose(kp[1], obj.north_point)
    np.testing.assert_array_equal(obj.keypoints(2), kp[:2])
    assert obj.north_point[2] == pytest.approx(obj.mesh.bounds[1, 2])
    assert np.all(np.linalg.norm(kp, axis=1) <= obj.bounding_radius + 1e-12)


def test_mug_handle_points_along_plus_y_and_body_is_centred():
    mug = load_object("mug")
    assert not mug.symmetry.is_symmetric
    tip = mug.keypoints(7)[4]
    assert tip[1] > 0.07  # the handle sticks out beyond the 4 cm body
    assert mug.keypoints(7)[5][1] == pytest.approx(-0.040, abs=1e-3)
    lo, hi = mug.mesh.bounds
    assert hi[2] == pytest.approx(-lo[2])  # O is half-way up the body


def test_declared_symmetries():
    assert load_object("plate").symmetry.is_continuous_z
    assert load_object("can").symmetry.is_continuous_z
    box = load_object("box")
    assert len(box.symmetry.discrete) == 3
    pts = box.mesh.vertices
    for T in box.symmetry.discrete:
        moved = pts @ T[:3, :3].T + T[:3, 3]
        # Every transformed vertex is a vertex: the cuboid maps onto itself.
        d = np.linalg.norm(moved[:, None] - pts[None], axis=-1).min(axis=1)
        assert d.max() < 1e-12
    bop = box.symmetry.to_bop()
    back = Symmetry.from_bop(bop)
    np.testing.assert_allclose(back.discrete[0], box.symmetry.discrete[0])


def test_mesh_files_and_scale(tmp_path):
    mesh = trimesh.creation.box(extents=(100.0, 50.0, 30.0))  # millimetres
    path = tmp_path / "part.ply"
    mesh.export(path)
    with pytest.raises(ObjectError, match="scale"):
        load_object(path)  # 5 m+ radius in "metres": clearly millimetres
    obj = load_object(str(path), scale=0.001, symmetry="box")
    assert obj.name == "part"
    np.testing.assert_allclose(obj.extents, [0.1, 0.05, 0.03])
    assert len(obj.symmetry.discrete) == 3
    for ext in ("obj", "stl", "glb"):
        p = tmp_path / f"part.{ext}"
        mesh.export(p)
        assert load_object(p, scale=0.001).bounding_radius == pytest.approx(obj.bounding_radius)


def test_bad_meshes_are_rejected(tmp_path):
    with pytest.raises(ObjectError, match="unknown built-in"):
        load_object("teapot")
    with pytest.raises(ObjectError, match="does not exist"):
        load_object(tmp_path / "missing.ply")
    garbage = tmp_path / "garbage.ply"
    garbage.write_bytes(b"ply\nformat nonsense\n\x00\x01")
    with pytest.raises(ObjectError):
        load_object(garbage)
    nan_mesh = trimesh.Trimesh(np.array([[0, 0, 0], [np.nan, 0, 0], [0, 1, 0]]), [[0, 1, 2]], process=False)
    p = tmp_path / "nan.obj"
    p.write_text("v 0 0 0\nv nan 0 0\nv 0 0.1 0\nf 1 2 3\n")
    with pytest.raises(ObjectError):
        load_object(p)
    del nan_mesh
    empty = tmp_path / "empty.obj"
    empty.write_text("# nothing\n")
    with pytest.raises(ObjectError):
        load_object(empty)
    with pytest.raises(ObjectError, match="scale"):
        load_object("mug", scale=-1.0)


def test_corrupt_mesh_files_are_reported_as_corrupt_not_as_a_missing_module(tmp_path):
    good = tmp_path / "part.stl"
    trimesh.creation.box(extents=(0.1, 0.05, 0.03)).export(good)
    data = good.read_bytes()
    assert len(data) == 84 + 50 * 12  # binary STL
    truncated = tmp_path / "trunc.stl"
    truncated.write_bytes(data[: len(data) // 2])
    expected = r"not a valid STL: truncated .*12 triangles.*684 bytes.*342"
    with pytest.raises(ObjectError, match=expected) as info:
        load_object(truncated)
    assert "module" not in str(info.value)
    short = tmp_path / "short.stl"
    short.write_bytes(b"\x00" * 40)
    with pytest.raises(ObjectError, match="not a valid STL: 40 bytes is shorter than the 84-byte"):
        load_object(short)
    # a binary header that starts with "solid" sends trimesh down its text path, which needs an
    # optional encoding detector for non-UTF-8 bytes: still a corrupt file, never a missing module
    solid_trunc = tmp_path / "solid_trunc.stl"
    solid_trunc.write_bytes(b"solid binary" + data[12:342])
    with pytest.raises(ObjectError, match="not a valid STL file") as info:
        load_object(solid_trunc)
    assert "module" not in str(info.value)
    bad_text = tmp_path / "bad.obj"
    bad_text.write_bytes(b"v 0 0 0\n\xff\xfe\xfa garbage\n")
    with pytest.raises(ObjectError, match="not a valid OBJ file") as info:
        load_object(bad_text)
    assert "module" not in str(info.value)
    ascii_stl = tmp_path / "ascii.stl"
    trimesh.creation.box(extents=(0.1, 0.05, 0.03)).export(ascii_stl, file_type="stl_ascii")
    assert ascii_stl.read_bytes().startswith(b"solid")
    np.testing.assert_allclose(load_object(ascii_stl).extents, [0.1, 0.05, 0.03])
    np.testing.assert_allclose(load_object(good).extents, [0.1, 0.05, 0.03])


def test_points_are_deterministic_and_on_the_surface():
    mug = load_object("mug")
    a, b = mug.points(500, seed=1), mug.points(500, seed=1)
    np.testing.assert_array_equal(a, b)
    assert a.shape == (500, 3)
    lo, hi = mug.bbox
    assert np.all(a >= lo - 1e-12) and np.all(a <= hi + 1e-12)
    # On the surface: the distance to the nearest triangle (every pair, no rtree needed) is round-off.
    # A sample is a barycentric mix of a triangle's corners in float64, so it lies within ~1e-16 m of
    # it; 1e-12 m is far below any real offset (a 1 um jitter gives 3e-6 m here).
    tris = mug.mesh.triangles
    pairs = np.repeat(a, len(tris), axis=0)
    nearest = trimesh.triangles.closest_point(np.tile(tris, (len(a), 1, 1)), pairs)
    dist = np.linalg.norm(nearest - pairs, axis=1).reshape(len(a), len(tris)).min(axis=1)
    assert dist.max() < 1e-12
    assert not np.array_equal(a, mug.points(500, seed=2))
