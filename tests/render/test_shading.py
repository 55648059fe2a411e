"""Colour: lights, materials, textures and backgrounds."""

import cv2
import numpy as np
import pytest
import trimesh

from kosnet.geometry.camera import CameraIntrinsics
from kosnet.render import (
    DirectionalLight,
    Material,
    PointLight,
    Renderer,
    Scene,
    SceneObject,
    procedural_background,
)

from .reference import make_pose

SHADING = ("pixel", "vertex")


def _halves(res, index=0):
    """Mean brightness of the object's left and right halves (split at its mask centroid)."""
    mask = res.instance == index
    xs = np.nonzero(mask)[1]
    mid = xs.mean()
    lum = res.rgb.astype(np.float64).mean(axis=2)
    cols = np.arange(mask.shape[1])[None, :]
    return lum[mask & (cols < mid)].mean(), lum[mask & (cols > mid)].mean()


@pytest.mark.parametrize("shading", SHADING)
def test_a_light_from_the_side_brightens_that_side(camera, sphere, shading):
    r = Renderer(camera, shading=shading)
    obj = SceneObject(sphere, make_pose(t=(0.0, 0.0, 0.5)), color=(0.8, 0.8, 0.8))
    # Travelling towards -x: the light comes from the right of the image (camera x is right).
    from_right = r.render(Scene([obj], lights=[DirectionalLight((-1.0, 0.0, 0.3))], ambient=0.05))
    left, right = _halves(from_right)
    assert right > left + 40
    from_left = r.render(Scene([obj], lights=[DirectionalLight((1.0, 0.0, 0.3))], ambient=0.05))
    left, right = _halves(from_left)
    assert left > right + 40
    # A point light on the right, beside the sphere.
    point = r.render(Scene([obj], lights=[PointLight((0.3, 0.0, 0.45), intensity=0.1)], ambient=0.05))
    left, right = _halves(point)
    assert right > left + 20


def test_ambient_only_gives_the_albedo(camera, sphere):
    albedo = (0.6, 0.3, 0.1)
    res = Renderer(camera).render(
        Scene(
            [SceneObject(sphere, make_pose(), color=albedo, material=Material(specular=0.0))],
            lights=[],
            ambient=1.0,
        )
    )
    on = res.rgb[res.instance == 0].astype(int)
    expected = np.round(np.array(albedo) * 255).astype(int)
    assert np.abs(on - expected).max() <= 1
    # Ambient energy scales it; light colour tints it.
    half = Renderer(camera).render(
        Scene(
            [SceneObject(sphere, make_pose(), color=albedo, material=Material(specular=0.0))],
            lights=[],
            ambient=0.5,
        )
    )
    assert np.abs(half.rgb[half.instance == 0].astype(int) - expected / 2).max() <= 1
    red = Renderer(camera).render(
        Scene(
            [SceneObject(sphere, make_pose(), color=(1.0, 1.0, 1.0))],
            lights=[DirectionalLight((0.0, 0.0, 1.0), color=(1.0, 0.0, 0.0))],
            ambient=0.0,
        )
    )
    on = red.rgb[red.instance == 0].astype(int)
    assert on[:, 0].max() > 200 and on[:, 1].max() < 30  # dielectric specular F0 = 0.04 only


@pytest.mark.parametrize("shading", SHADING)
def test_roughness_and_metallic_shape_the_highlight(camera, sphere, shading):
    r = Renderer(camera, shading=shading)
    head = [DirectionalLight((0.0, 0.0, 1.0), intensity=0.1)]  # dim, so that no channel saturates

    def peak(**material):
        res = r.render(
            Scene([SceneObject(sphere, make_pose(), material=Material(**material))], lights=head, ambient=0.1)
        )
        px = res.rgb[res.instance == 0].astype(float)
        return px[np.argmax(px.sum(axis=1))]

    red = (0.8, 0.1, 0.1)
    shiny = peak(color=red, roughness=0.2, specular=1.0)
    rough = peak(color=red, roughness=0.9, specular=1.0)
    assert shiny.sum() > rough.sum() + 60
    dielectric = peak(color=red, roughness=0.4, specular=1.0)
    metal = peak(color=red, roughness=0.4, metallic=1.0)
    assert dielectric.max() < 255 and metal.max() < 255
    # A dielectric's highlight is white (green lifted), a metal's has the albedo's colour.
    assert dielectric[1] / dielectric[0] > 1.5 * metal[1] / metal[0]


def test_uv_texture_orientation(camera):
    # A quad facing the camera with OBJ-style UVs: v = 1 at the top edge of the image (y = -0.1).
    quad = trimesh.Trimesh(
        vertices=[[-0.1, -0.1, 0.0], [0.1, -0.1, 0.0], [0.1, 0.1, 0.0], [-0.1, 0.1, 0.0]],
        faces=[[0, 2, 1], [0, 3, 2]],
        process=False,
    )
    quad.visual = trimesh.visual.TextureVisuals(uv=[[0, 1], [1, 1], [1, 0], [0, 0]])
    tex = np.zeros((64, 64, 3), np.uint8)
    tex[:32, :32] = (255, 0, 0)  # top left red
    tex[:32, 32:] = (0, 255, 0)  # top right green
    tex[32:] = (0, 0, 255)  # bottom blue
    mat = Material(texture=tex, mapping="uv", specular=0.0)
    res = Renderer(camera).render(
        Scene([SceneObject(quad, make_pose(t=(0, 0, 0.5)), material=mat)], lights=[], ambient=1.0)
    )
    ys, xs = np.nonzero(res.instance == 0)
    cy, cx = int(ys.mean()), int(xs.mean())
    h = (ys.max() - ys.min()) // 4
    assert tuple(res.rgb[cy - h, cx - h]) == (255, 0, 0)
    assert tuple(res.rgb[cy - h, cx + h]) == (0, 255, 0)
    assert tuple(res.rgb[cy + h, cx]) == (0, 0, 255)


@pytest.mark.parametrize("shading", SHADING)
def test_triplanar_texture_shows(camera, shading):
    box = trimesh.creation.box((0.12, 0.12, 0.12))
    # A 4 x 4 checkerboard, one repeat per face: squares of about 8 px on screen.
    yy, xx = np.mgrid[0:64, 0:64]
    tex = (
        np.where((((yy // 16) + (xx // 16)) % 2 == 0)[..., None], 230, 40).astype(np.uint8).repeat(3, axis=2)
    )
    T = make_pose(rotvec=(0.5, 0.6, 0.0), t=(0, 0, 0.5))
    r = Renderer(camera, shading=shading)
    light = [DirectionalLight((0.2, 0.3, 1.0))]
    mean_color = tuple(float(c) for c in tex.reshape(-1, 3).mean(axis=0) / 255.0)
    flat = r.render(Scene([SceneObject(box, T, color=mean_color)], lights=light))
    textured = r.render(
        Scene([SceneObject(box, T, material=Material(texture=tex, texture_scale_m=0.12))], lights=light)
    )
    on = textured.instance == 0
    assert np.array_equal(on, flat.instance == 0)
    diff = np.abs(textured.rgb.astype(float) - flat.rgb.astype(float)).mean(axis=2)[on]
    assert diff.mean() > 30.0  # squares, not a flat colour
    # The texture averages out to about the flat colour.
    assert abs(textured.rgb[on].mean() - flat.rgb[on].mean()) < 15.0


def test_background_image_exact_and_resized(camera):
    rng = np.random.default_rng(5)
    img = procedural_background(rng, camera.width, camera.height)
    for ssaa in (1, 2):
        res = Renderer(camera, ssaa=ssaa).render(Scene([], background=img))
        assert np.array_equal(res.rgb, img)
    big = procedural_background(rng, 300, 200)
    res = Renderer(camera).render(Scene([], background=big))
    expected = cv2.resize(big, (camera.width, camera.height), interpolation=cv2.INTER_AREA)
    assert np.array_equal(res.rgb, expected)
    assert np.all(res.instance == -1) and np.all(res.depth == 0)


def test_background_survives_around_objects_with_ssaa(camera, sphere):
    img = procedural_background(np.random.default_rng(2), camera.width, camera.height)
    res = Renderer(camera, ssaa=2).render(
        Scene([SceneObject(sphere, make_pose(t=(0.0, 0.0, 0.8)))], background=img)
    )
    far = cv2.dilate((res.instance >= 0).astype(np.uint8), np.ones((3, 3), np.uint8)) == 0
    assert np.array_equal(res.rgb[far], img[far])


def test_other_camera_sizes_share_the_context(sphere):
    from kosnet.render import get_context

    a = Renderer(CameraIntrinsics(80.0, 80.0, 31.5, 23.5, 64, 48))
    b = Renderer(CameraIntrinsics(120.0, 120.0, 47.5, 47.5, 96, 96))
    scene = Scene([SceneObject(sphere, make_pose(t=(0, 0, 0.6)))])
    ra, rb = a.render(scene), b.render(scene)
    assert ra.rgb.shape == (48, 64, 3) and rb.rgb.shape == (96, 96, 3)
    assert get_context() is get_context()
    # Results are copies: a later render does not change an earlier result.
    before = ra.rgb.copy()
    a.render(Scene([], background=(1.0, 1.0, 1.0)))
    assert np.array_equal(ra.rgb, before)


def test_object_models_render_in_their_colour(camera):
    from kosnet.objects import load_object

    mug = load_object("mug")
    T = make_pose(rotvec=(2.0, 0.0, 0.0), t=(0.0, 0.0, 0.45))
    obj = SceneObject(mug, T, material=Material(specular=0.0))
    res = Renderer(camera).render(Scene([obj], lights=[], ambient=1.0))
    on = res.rgb[res.instance == 0].astype(int)
    assert len(on) > 200
    assert np.abs(on - np.round(np.array(mug.color) * 255)).max() <= 1


@pytest.mark.parametrize(("size", "light"), [((640, 480), "sun"), ((400, 400), "point")])
def test_auto_vertex_shading_matches_per_pixel_where_it_is_chosen(torus, size, light):
    """Where "auto" picks Gouraud (dense smooth rough mesh), it is within a few levels of per-pixel GGX."""
    W, H = size
    f = 1.1 * max(W, H)
    cam = CameraIntrinsics(f, f, (W - 1) / 2, (H - 1) / 2, W, H)
    lights = (
        [DirectionalLight(direction=(-0.3, 0.5, 1.0), color=(1.0, 0.95, 0.9), intensity=1.2)]
        if light == "sun"
        else [PointLight(position=(0.2, -0.2, 0.1), color=(1.0, 1.0, 1.0), intensity=0.15)]
    )
    obj = SceneObject(
        torus,
        make_pose((0.9, 0.3, 0.2), (0.0, 0.0, 0.45)),
        color=(0.8, 0.4, 0.2),
        material=Material(roughness=0.5),
    )
    scene = Scene([obj], background=(0.2, 0.3, 0.4), lights=lights)
    auto = Renderer(cam)
    assert auto.shading_rate(obj) == "vertex"
    a, b = auto.render(scene), Renderer(cam, shading="pixel").render(scene)
    mask = a.instance >= 0
    diff = a.rgb[mask].astype(np.float64) - b.rgb[mask].astype(np.float64)
    psnr = 10 * np.log10(255.0**2 / max(float((diff**2).mean()), 1e-12))
    assert 40 < a.rgb[mask].mean() < 215  # lit, not black or saturated
    assert psnr >= 45.0 and np.abs(diff).max() <= 16, (psnr, np.abs(diff).max())
