"""Procedural backgrounds, user image folders, and random distractors, materials and lights."""

import cv2
import numpy as np
import pytest

from kosnet.errors import DataError, RenderError
from kosnet.render import (
    DirectionalLight,
    ImageFolderBackgrounds,
    Material,
    PointLight,
    Renderer,
    Scene,
    SceneObject,
    fit_image,
    procedural_background,
    random_distractor,
    random_lights,
    random_material,
)
from kosnet.render.backgrounds import BACKGROUND_KINDS
from kosnet.render.distractors import DISTRACTOR_KINDS

from .reference import make_pose


@pytest.mark.parametrize("kind", BACKGROUND_KINDS + (None,))
def test_procedural_background(kind):
    img = procedural_background(np.random.default_rng(1), 96, 64, kind=kind)
    assert img.shape == (64, 96, 3) and img.dtype == np.uint8
    assert img.std() > 3.0  # not a flat colour
    again = procedural_background(np.random.default_rng(1), 96, 64, kind=kind)
    assert np.array_equal(img, again)
    other = procedural_background(np.random.default_rng(2), 96, 64, kind=kind)
    assert not np.array_equal(img, other)


def test_procedural_background_bad_input():
    with pytest.raises(RenderError, match="kind"):
        procedural_background(np.random.default_rng(0), 8, 8, kind="photos")
    with pytest.raises(RenderError, match="width"):
        procedural_background(np.random.default_rng(0), 0, 8)


def test_fit_image_covers_and_crops():
    img = np.zeros((100, 200, 3), np.uint8)
    img[:, 90:110] = 255  # a vertical bar in the middle
    out = fit_image(img, 64, 64)
    assert out.shape == (64, 64, 3)
    # Aspect kept: scaled by 0.64 to cover 64 rows, then the centre cropped; the bar stays thin.
    bar = np.nonzero(out[32, :, 0] > 128)[0]
    assert 10 <= len(bar) <= 16 and abs(bar.mean() - 31.5) < 2
    rng_a, rng_b = np.random.default_rng(4), np.random.default_rng(4)
    assert np.array_equal(fit_image(img, 64, 64, rng=rng_a), fit_image(img, 64, 64, rng=rng_b))
    with pytest.raises(RenderError, match="image"):
        fit_image(np.zeros((4, 4), np.uint8), 8, 8)


def test_image_folder_backgrounds(tmp_path, camera):
    rng = np.random.default_rng(0)
    (tmp_path / "sub").mkdir()
    for i, name in enumerate(["a.png", "sub/b.jpg", "c.png"]):
        img = procedural_background(rng, 80 + 10 * i, 60, kind="gradient")
        assert cv2.imwrite(str(tmp_path / name), img[:, :, ::-1])
    cv2.imwrite(str(tmp_path / "grey.png"), np.full((30, 40), 128, np.uint8))
    (tmp_path / "notes.txt").write_text("not an image")
    folder = ImageFolderBackgrounds(tmp_path)
    assert len(folder) == 4
    assert np.array_equal(folder.load(0)[:, :, 0], cv2.imread(str(tmp_path / "a.png"))[:, :, 2])  # RGB order
    assert [p.name for p in folder.paths] == ["a.png", "c.png", "grey.png", "b.jpg"]  # sorted by path
    assert folder.load(2).shape == (30, 40, 3)  # grey converted to RGB
    a = folder.sample(np.random.default_rng(7), camera.width, camera.height)
    b = folder.sample(np.random.default_rng(7), camera.width, camera.height)
    assert a.shape == (camera.height, camera.width, 3) and np.array_equal(a, b)
    res = Renderer(camera).render(Scene([], background=a))
    assert np.array_equal(res.rgb, a)
    with pytest.raises(DataError, match="backgrounds.folder"):
        ImageFolderBackgrounds(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match="backgrounds.folder"):
        ImageFolderBackgrounds(tmp_path / "empty")


def test_random_distractors_are_reproducible_closed_and_sized(camera):
    objects = []
    for seed in range(12):
        mesh, material = random_distractor(np.random.default_rng(seed), size_m=(0.04, 0.1))
        again, material2 = random_distractor(np.random.default_rng(seed), size_m=(0.04, 0.1))
        assert np.array_equal(mesh.vertices, again.vertices) and np.array_equal(mesh.faces, again.faces)
        assert material.roughness == material2.roughness
        assert isinstance(material, Material)
        assert mesh.is_volume  # closed and outward-wound (back faces may be culled)
        extent = mesh.extents.max()
        assert 0.04 - 1e-9 <= extent <= 0.1 + 1e-9  # size_m is the range of the largest extent
        assert np.abs(mesh.bounds.mean(axis=0)).max() < 0.25 * extent  # centred on its origin
        objects.append(
            SceneObject(
                mesh, make_pose(t=(0.1 * (seed % 4 - 1.5), 0.1 * (seed // 4 - 1), 0.6)), material=material
            )
        )
    textured = sum(o.albedo_texture is not None for o in objects)
    assert 0 < textured < len(objects)
    res = Renderer(camera).render(Scene(objects, background=(0.5, 0.5, 0.5)))
    assert len(np.unique(res.instance)) >= 10


def test_every_distractor_kind_has_its_largest_extent_within_size_m():
    size_m = (0.04, 0.1)
    extents: dict[str, list[float]] = {kind: [] for kind in DISTRACTOR_KINDS}
    for seed in range(300):
        # The kind is random_distractor's first draw from the generator (see kosnet.render.distractors).
        kind = DISTRACTOR_KINDS[int(np.random.default_rng(seed).integers(0, len(DISTRACTOR_KINDS)))]
        mesh, _ = random_distractor(np.random.default_rng(seed), size_m=size_m)
        extents[kind].append(float(mesh.extents.max()))
    for kind, values in extents.items():
        assert len(values) >= 20, kind  # every kind is drawn often enough to see its range
        assert size_m[0] - 1e-9 <= min(values) and max(values) <= size_m[1] + 1e-9, (kind, min(values))
        assert max(values) - min(values) > 0.5 * (size_m[1] - size_m[0]), kind  # the range is used
    # A range of one size leaves no room: every kind's largest extent is that size.
    for seed in range(60):
        mesh, _ = random_distractor(np.random.default_rng(seed), size_m=(0.05, 0.05))
        assert mesh.extents.max() == pytest.approx(0.05, abs=1e-9), seed


def test_random_materials_and_lights():
    rng = np.random.default_rng(0)
    for _ in range(20):
        m = random_material(rng)
        assert 0.0 <= m.roughness <= 1.0 and 0.0 <= m.metallic <= 1.0
        lights, ambient = random_lights(rng, max_lights=3)
        assert 1 <= len(lights) <= 3 and 0.0 < ambient <= 0.5
        assert all(isinstance(lt, (DirectionalLight, PointLight)) for lt in lights)
        Scene([], lights=lights, ambient=ambient)
