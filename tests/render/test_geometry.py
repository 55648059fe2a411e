"""Where the renderer puts geometry: silhouettes, depth and instances against independent references."""

import numpy as np
import pytest
import trimesh

from kosnet.render import DirectionalLight, Material, Renderer, Scene, SceneObject

from .reference import centroid, make_pose, reference_coverage, sphere_depth

# White, unlit except a uniform ambient of 1 and no specular: every covered sample is exactly 255,
# so supersampled rgb / 255 is the pixel's coverage.
FLAT = Material(color=(1.0, 1.0, 1.0), specular=0.0)


def _flat_scene(objects):
    return Scene(objects, background=(0.0, 0.0, 0.0), lights=[], ambient=1.0)


@pytest.fixture(scope="module")
def torus_pose():
    return make_pose(rotvec=(0.8, 0.3, 0.1), t=(0.012, -0.017, 0.55))


def test_silhouette_matches_projected_triangles(camera, torus, torus_pose):
    ref = reference_coverage(torus, torus_pose, camera, supersample=8)
    res = Renderer(camera).render(_flat_scene([SceneObject(torus, torus_pose, material=FLAT)]))
    mask = res.instance == 0
    ref_mask = ref >= 0.5
    iou = (mask & ref_mask).sum() / (mask | ref_mask).sum()
    assert iou >= 0.97  # the bar
    assert iou >= 0.995  # what an exact rasteriser achieves here (a half-pixel shift gives 0.95)
    # Sub-pixel registration: a half-pixel error would move the centroid by 0.5 px.
    assert np.abs(centroid(mask) - centroid(ref_mask)).max() < 0.03


def test_supersampled_rgb_is_coverage(camera, torus, torus_pose):
    ref = reference_coverage(torus, torus_pose, camera, supersample=8)
    res = Renderer(camera, ssaa=4).render(_flat_scene([SceneObject(torus, torus_pose, material=FLAT)]))
    coverage = res.rgb[..., 0].astype(np.float64) / 255.0
    edge = (ref > 0.0) & (ref < 1.0)
    assert edge.sum() > 100
    assert np.abs(coverage - ref)[edge].mean() < 0.05
    assert np.abs(coverage - ref).max() < 0.3
    assert np.abs(centroid(coverage) - centroid(ref)).max() < 0.01
    # Channels agree, and the exact maps do not depend on ssaa.
    assert np.array_equal(res.rgb[..., 0], res.rgb[..., 1])
    plain = Renderer(camera).render(_flat_scene([SceneObject(torus, torus_pose, material=FLAT)]))
    assert np.array_equal(res.instance, plain.instance)
    assert np.array_equal(res.depth, plain.depth)


def test_sphere_on_the_optical_axis(camera, sphere):
    z0, r = 0.5, 0.1
    res = Renderer(camera).render(
        _flat_scene([SceneObject(sphere, make_pose(t=(0.0, 0.0, z0)), material=FLAT)])
    )
    mask = res.instance == 0
    np.testing.assert_allclose(centroid(mask), [camera.cx, camera.cy], atol=0.1)
    # Depth at the pixel nearest the principal point, against the ray-sphere intersection.
    u, v = round(camera.cx), round(camera.cy)
    truth = sphere_depth(camera, np.array([0.0, 0.0, z0]), r)
    assert abs(float(res.depth[v, u]) - truth[v, u]) < 1e-3
    assert abs(float(res.depth[v, u]) - (z0 - r)) < 1e-3
    # Everywhere inside the silhouette (away from grazing rays) depth is metric camera z.
    import cv2

    inner = cv2.erode(mask.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    assert np.abs(res.depth[inner] - truth[inner]).max() < 1e-3
    assert res.depth.dtype == np.float32 and np.all(res.depth[~mask] == 0.0)
    assert res.instance.dtype == np.int32 and np.all(res.instance[~mask] == -1)


def test_depth_is_linear_camera_z_on_a_tilted_plane(camera):
    # An open, two-triangle quad (no back-face culling) tilted by 40 degrees about the y axis.
    quad = trimesh.Trimesh(
        vertices=[[-0.2, -0.2, 0.0], [0.2, -0.2, 0.0], [0.2, 0.2, 0.0], [-0.2, 0.2, 0.0]],
        faces=[[0, 1, 2], [0, 2, 3]],
        process=False,
    )
    T = make_pose(rotvec=(0.0, np.radians(40.0), 0.0), t=(0.0, 0.0, 0.6))
    res = Renderer(camera).render(_flat_scene([SceneObject(quad, T)]))
    covered = res.instance == 0
    assert covered.mean() > 0.3
    # Ray-plane intersection: plane normal n = R e_z through t.
    n, p0 = T[:3, 2], T[:3, 3]
    v, u = np.mgrid[0 : camera.height, 0 : camera.width].astype(np.float64)
    d = np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, np.ones_like(u)], axis=-1)
    z = (n @ p0) / (d @ n)
    np.testing.assert_allclose(res.depth[covered], z[covered], rtol=2e-6)


def test_two_objects_ids_and_occlusion_follow_depth(camera, sphere):
    box = trimesh.creation.box((0.15, 0.15, 0.15))
    objs = [
        SceneObject(box, make_pose(rotvec=(0.3, 0.4, 0.0), t=(-0.03, 0.0, 0.7)), color=(0.2, 0.4, 0.9)),
        SceneObject(sphere, make_pose(t=(0.05, 0.02, 0.55)), color=(0.9, 0.3, 0.1)),
    ]
    renderer = Renderer(camera)
    both = renderer.render(Scene(objs))
    assert set(np.unique(both.instance).tolist()) == {-1, 0, 1}
    alone = [renderer.render(Scene([o])) for o in objs]
    overlap = (alone[0].instance == 0) & (alone[1].instance == 0)
    assert overlap.sum() > 50
    nearer = np.where(alone[1].depth < alone[0].depth, 1, 0)
    clear = overlap & (np.abs(alone[1].depth - alone[0].depth) > 1e-3)
    assert np.array_equal(both.instance[clear], nearer[clear])
    np.testing.assert_array_equal(both.depth[overlap], np.minimum(alone[0].depth, alone[1].depth)[overlap])
    # Moving the sphere behind the box reverses the order in the overlap.
    behind = Scene([objs[0], SceneObject(sphere, make_pose(t=(0.08, 0.02, 1.0)))])
    res = renderer.render(behind)
    assert 1 in res.instance and np.all(res.instance[alone[0].instance == 0] == 0)


def test_geometry_does_not_depend_on_shading_rate_or_lights(camera, torus, torus_pose):
    scene = Scene([SceneObject(torus, torus_pose)], lights=[DirectionalLight((1.0, 0.2, 0.5))])
    a = Renderer(camera, shading="pixel").render(scene)
    b = Renderer(camera, shading="vertex").render(scene)
    assert np.array_equal(a.instance, b.instance) and np.array_equal(a.depth, b.depth)
    assert np.abs(a.rgb.astype(int) - b.rgb.astype(int)).mean() < 3.0


def test_camera_inside_nothing_visible_and_object_behind(camera, sphere):
    res = Renderer(camera).render(Scene([SceneObject(sphere, make_pose(t=(0.0, 0.0, -1.0)))]))
    assert np.all(res.instance == -1) and np.all(res.depth == 0.0)
    empty = Renderer(camera).render(Scene([], background=(0.2, 0.4, 0.6)))
    assert np.all(empty.rgb == np.round(np.array([0.2, 0.4, 0.6]) * 255).astype(np.uint8))


def test_auto_shading_rate(camera, torus, torus_pose):
    r = Renderer(camera)
    assert r.shading_rate(SceneObject(torus, torus_pose)) == "vertex"  # dense and smooth, roughness 0.5
    glossy = SceneObject(torus, torus_pose, material=Material(roughness=0.2))
    assert r.shading_rate(glossy) == "pixel"  # a narrow lobe falls between vertex normals
    near = torus_pose.copy()
    near[2, 3] = 0.25
    box = SceneObject(trimesh.creation.box((0.1, 0.1, 0.1)), near)
    assert r.shading_rate(box) == "pixel"  # a face spans about 20 deg of view directions
    far = torus_pose.copy()
    far[2, 3] = 3.0
    assert r.shading_rate(SceneObject(box.mesh, far)) == "vertex"  # the same box, 3 m away
    coarse = SceneObject(trimesh.creation.icosphere(subdivisions=1, radius=0.05), torus_pose)
    assert r.shading_rate(coarse) == "pixel"  # normals turn by about 30 deg across a face
    assert Renderer(camera, shading="vertex").shading_rate(box) == "vertex"
    assert Renderer(camera, shading="pixel").shading_rate(SceneObject(torus, torus_pose)) == "pixel"


def test_more_objects_than_the_alpha_ids_take_the_two_pass_path(camera, sphere, monkeypatch):
    """Scenes past MAX_ONE_PASS_OBJECTS render through the exact two-pass path: same images."""
    import kosnet.render.renderer as renderer_module

    objects = [
        SceneObject(
            sphere, make_pose(t=(0.05 * (i - 1), 0.02 * (i % 2), 0.5 + 0.1 * i)), color=(0.2 * i, 0.5, 0.3)
        )
        for i in range(3)
    ]
    scene = Scene(objects, background=(0.9, 0.2, 0.1))  # a red background: z must not inherit it
    one = Renderer(camera).render(scene)
    monkeypatch.setattr(renderer_module, "MAX_ONE_PASS_OBJECTS", 1)
    two = Renderer(camera).render(scene)
    assert set(np.unique(one.instance)) == {-1, 0, 1, 2}
    np.testing.assert_array_equal(one.instance, two.instance)
    np.testing.assert_array_equal(one.depth, two.depth)
    assert np.all(one.depth[one.instance < 0] == 0.0)
    assert np.abs(one.rgb.astype(int) - two.rgb.astype(int)).max() <= 1


def test_three_hundred_objects_keep_their_ids(camera):
    """More objects than 8-bit alpha can number: every visible one keeps its own id."""
    tiny = trimesh.creation.box((0.004, 0.004, 0.004))
    objects = [
        SceneObject(tiny, make_pose(t=(0.012 * (i % 20 - 9.5), 0.012 * (i // 20 - 7), 0.5)))
        for i in range(300)
    ]
    res = Renderer(camera).render(Scene(objects, background=(0.5, 0.5, 0.5)))
    assert set(np.unique(res.instance)) == {-1, *range(300)}
