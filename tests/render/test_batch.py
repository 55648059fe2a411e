"""The finite-difference fast path, reproducibility and the GPU caches."""

import numpy as np
import pytest
import trimesh

from kosnet.render import (
    DirectionalLight,
    PointLight,
    Renderer,
    Scene,
    SceneObject,
    procedural_background,
    random_distractor,
)
from kosnet.render.gpu import gl_state

from .reference import make_pose


def _busy_scene(camera, torus, seed=0):
    rng = np.random.default_rng(seed)
    objs = [SceneObject(torus, make_pose(rotvec=(0.9, 0.2, 0.0), t=(0.0, 0.0, 0.6)), color=(0.8, 0.4, 0.2))]
    for k in range(3):
        mesh, mat = random_distractor(rng)
        objs.append(
            SceneObject(
                mesh,
                make_pose(rotvec=rng.normal(size=3), t=(0.12 * (k - 1), 0.08, 0.5 + 0.1 * k)),
                material=mat,
            )
        )
    return Scene(
        objs,
        background=procedural_background(rng, camera.width, camera.height),
        lights=[
            DirectionalLight((-0.3, 0.5, 1.0), intensity=0.7),
            PointLight((0.2, -0.2, 0.2), intensity=0.05),
        ],
        ambient=0.2,
    )


def _perturbed(T, n=4, step=0.01):
    from kosnet.geometry.se3 import exp_se3

    out = []
    for i in range(n):
        xi = np.zeros(6)
        xi[i % 6] = step if i % 2 == 0 else -step
        out.append(T @ exp_se3(xi))
    return np.stack(out)


@pytest.mark.parametrize("ssaa", [1, 2])
def test_batch_matches_single_renders(camera, torus, ssaa):
    scene = _busy_scene(camera, torus)
    renderer = Renderer(camera)
    poses = _perturbed(scene.objects[0].cam_from_obj)
    batch = renderer.render_rgb_batch(scene, 0, poses, ssaa=ssaa)
    assert batch.shape == (len(poses), camera.height, camera.width, 3) and batch.dtype == np.float32
    assert batch.min() >= 0.0 and batch.max() <= 1.0
    for k, T in enumerate(poses):
        single = renderer.render(scene.with_pose(0, T), ssaa=ssaa).rgb
        assert np.abs(batch[k] * 255.0 - single).max() <= 0.5 + 1e-3
    # The perturbations change the images (and only near the target).
    assert np.abs(batch[0] - batch[1]).max() > 0.05


def test_batch_of_a_lone_object_and_a_distractor_target(camera, torus):
    renderer = Renderer(camera, ssaa=2)
    lone = Scene([SceneObject(torus, make_pose(t=(0, 0, 0.6)))], background=(0.3, 0.3, 0.3))
    poses = _perturbed(lone.objects[0].cam_from_obj, n=2)
    batch = renderer.render_rgb_batch(lone, 0, poses)
    for k, T in enumerate(poses):
        assert np.abs(batch[k] * 255.0 - renderer.render(lone.with_pose(0, T)).rgb).max() <= 0.5 + 1e-3
    busy = _busy_scene(camera, torus)
    poses = _perturbed(busy.objects[2].cam_from_obj, n=2)
    batch = renderer.render_rgb_batch(busy, 2, poses)
    assert np.abs(batch[1] * 255.0 - renderer.render(busy.with_pose(2, poses[1])).rgb).max() <= 0.5 + 1e-3
    assert renderer.render_rgb_batch(busy, 1, np.zeros((0, 4, 4))).shape == (
        0,
        camera.height,
        camera.width,
        3,
    )


def test_same_scene_same_bytes(camera, torus):
    a = _busy_scene(camera, torus, seed=3)
    b = _busy_scene(camera, torus, seed=3)  # rebuilt from the same seed: new arrays, new meshes
    first = Renderer(camera, ssaa=2).render(a)
    for scene in (a, b):
        again = Renderer(camera, ssaa=2).render(scene)
        assert again.rgb.tobytes() == first.rgb.tobytes()
        assert again.depth.tobytes() == first.depth.tobytes()
        assert again.instance.tobytes() == first.instance.tobytes()
    poses = _perturbed(a.objects[0].cam_from_obj, n=2)
    r = Renderer(camera)
    assert (
        r.render_rgb_batch(a, 0, poses, ssaa=2).tobytes() == r.render_rgb_batch(b, 0, poses, ssaa=2).tobytes()
    )


def test_meshes_upload_once_and_again_after_an_edit(camera):
    mesh = trimesh.creation.icosphere(subdivisions=2, radius=0.05)
    state = gl_state()
    first = state.mesh(mesh)
    scene = Scene([SceneObject(mesh, make_pose(t=(0, 0, 0.5)))])
    renderer = Renderer(camera)
    before = renderer.render(scene)
    assert state.mesh(mesh) is first
    mesh.vertices = mesh.vertices + [0.03, 0.0, 0.0]  # trimesh's hash changes with its arrays
    assert state.mesh(mesh) is not first
    after = renderer.render(Scene([SceneObject(mesh, make_pose(t=(0, 0, 0.5)))]))
    assert np.nonzero(after.instance == 0)[1].mean() > np.nonzero(before.instance == 0)[1].mean() + 5


def test_renderers_of_one_size_share_framebuffers_and_stay_correct(camera, torus):
    a, b = Renderer(camera), Renderer(camera, ssaa=2)
    assert a._targets is b._targets
    s1 = Scene([SceneObject(torus, make_pose(t=(0, 0, 0.6)))])
    s2 = Scene([], background=(1.0, 0.0, 0.0))
    r1 = a.render(s1)
    r2 = b.render(s2)
    assert np.all(r2.rgb == (255, 0, 0)) and (r1.instance == 0).sum() > 100
    a.release()
    assert np.array_equal(a.render(s1).rgb, r1.rgb)  # a released renderer takes framebuffers again
