"""Bad input is rejected with an error naming the field; a missing EGL gives a clear RenderError."""

import subprocess
import sys

import numpy as np
import pytest
import trimesh

from kosnet.errors import PoseError, RenderError
from kosnet.render import DirectionalLight, Material, PointLight, Renderer, Scene, SceneObject
from kosnet.render import context as render_context

from .reference import make_pose

BOX = trimesh.creation.box((0.1, 0.1, 0.1))


@pytest.mark.parametrize(
    "background, found",
    [
        (np.zeros((8, 8, 4), np.uint8), "shape"),
        (np.zeros((8, 8), np.uint8), "shape"),
        (np.zeros((8, 8, 3), np.float32), "dtype"),
        ((0.5, 1.5, 0.0), "1.5"),
        ((0.5, -0.1, 0.0), "-0.1"),
        ((0.5, 0.5), "0.5"),
        ("red", "red"),
        ((np.nan, 0.0, 0.0), "nan"),
    ],
)
def test_bad_background(background, found):
    with pytest.raises(RenderError, match="scene.background") as err:
        Scene([], background=background)
    assert err.value.field == "scene.background"
    assert found in str(err.value)


@pytest.mark.parametrize("color", [(1.2, 0.0, 0.0), (-0.1, 0.5, 0.5), (0.5, 0.5), (np.inf, 0.0, 0.0)])
def test_color_outside_unit_range(color):
    with pytest.raises(RenderError) as err:
        SceneObject(BOX, make_pose(), color=color)
    assert err.value.field == "scene_object.color"
    with pytest.raises(RenderError, match="material.color"):
        Material(color=color)
    with pytest.raises(RenderError, match="light.color"):
        DirectionalLight(color=color)


@pytest.mark.parametrize(
    "T",
    [
        np.diag([2.0, 2.0, 2.0, 1.0]),  # scaled
        np.diag([1.0, 1.0, -1.0, 1.0]),  # mirrored
        np.eye(3),  # wrong shape
        np.full((4, 4), np.nan),  # not finite
        np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.5], [0, 0, 1, 1.0]]),  # last row
        np.array([[1, 0.1, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.5], [0, 0, 0, 1.0]]),  # sheared
    ],
)
def test_non_rigid_poses(T, camera):
    with pytest.raises(PoseError, match="cam_from_obj"):
        SceneObject(BOX, T)
    scene = Scene([SceneObject(BOX, make_pose())])
    poses = np.stack([make_pose(), make_pose()])
    if T.shape == (4, 4):
        poses[1] = T
        with pytest.raises(PoseError, match=r"poses\[1\]"):
            Renderer(camera).render_rgb_batch(scene, 0, poses)


def test_other_bad_input(camera):
    with pytest.raises(RenderError, match="scene_object.model"):
        SceneObject("mug.obj", make_pose())
    with pytest.raises(RenderError, match="scene_object.model"):
        SceneObject(trimesh.Trimesh(), make_pose())
    with pytest.raises(RenderError, match="scene_object.texture"):
        SceneObject(BOX, make_pose(), texture=np.zeros((4, 4, 3), np.float64))
    with pytest.raises(RenderError, match="material.roughness"):
        Material(roughness=1.5)
    with pytest.raises(RenderError, match="material.metallic"):
        Material(metallic=-0.1)
    with pytest.raises(RenderError, match="material.mapping"):
        Material(mapping="spherical")
    with pytest.raises(RenderError, match="material.mapping"):  # a primitive has no UVs
        SceneObject(BOX, make_pose(), material=Material(texture=np.zeros((4, 4, 3), np.uint8), mapping="uv"))
    with pytest.raises(RenderError, match="light.direction"):
        DirectionalLight(direction=(0.0, 0.0, 0.0))
    with pytest.raises(RenderError, match="light.intensity"):
        PointLight(intensity=-1.0)
    with pytest.raises(RenderError, match="scene.lights"):
        Scene([], lights=[DirectionalLight()] * 9)
    with pytest.raises(RenderError, match=r"scene.lights\[0\]"):
        Scene([], lights=["sun"])
    with pytest.raises(RenderError, match="scene.ambient"):
        Scene([], ambient=-0.5)
    with pytest.raises(RenderError, match=r"scene.objects\[0\]"):
        Scene([BOX])
    with pytest.raises(RenderError, match="camera"):
        Renderer("640x480")
    with pytest.raises(RenderError, match="ssaa"):
        Renderer(camera, ssaa=0)
    with pytest.raises(RenderError, match="shading"):
        Renderer(camera, shading="flat")
    scene = Scene([SceneObject(BOX, make_pose())])
    with pytest.raises(RenderError, match="ssaa"):
        Renderer(camera).render(scene, ssaa=2.5)
    with pytest.raises(RenderError, match="scene"):
        Renderer(camera).render([SceneObject(BOX, make_pose())])
    with pytest.raises(RenderError, match="target"):
        Renderer(camera).render_rgb_batch(scene, 1, make_pose()[None])
    with pytest.raises(RenderError, match="poses"):
        Renderer(camera).render_rgb_batch(scene, 0, make_pose())


def test_egl_failure_is_a_clear_render_error(monkeypatch, camera):
    def no_egl():
        raise Exception("eglInitialize failed: EGL_NOT_INITIALIZED")

    # A fresh process state: no context yet, none failed; the factory fails like a machine without EGL.
    monkeypatch.setattr(render_context, "_CONTEXT", None)
    monkeypatch.setattr(render_context, "_CONTEXT_ERROR", None)
    monkeypatch.setattr(render_context, "_create_standalone_context", no_egl)
    with pytest.raises(RenderError, match="egl") as err:
        Renderer(camera)
    assert err.value.field == "render.context"
    assert "EGL_NOT_INITIALIZED" in str(err.value)
    with pytest.raises(RenderError, match="egl"):  # remembered: later calls fail fast the same way
        render_context.get_context()


def test_importing_the_package_creates_no_context_and_loads_no_moderngl():
    code = "import kosnet.render, sys; print('moderngl' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_vertices_are_rejected_and_cannot_hide_other_objects(camera, bad):
    broken = trimesh.Trimesh([[0.0, 0.0, 0.0], [bad, 0.0, 0.0], [0.0, 0.1, 0.0]], [[0, 1, 2]], process=False)
    with pytest.raises(RenderError, match="scene_object.model") as err:
        SceneObject(broken, make_pose(t=(0.0, 0.0, 0.5)))
    assert err.value.field == "scene_object.model" and "finite" in str(err.value)

    class Model:  # anything with a .mesh is checked the same way
        mesh = broken

    with pytest.raises(RenderError, match="scene_object.model"):
        SceneObject(Model(), make_pose(t=(0.0, 0.0, 0.5)))
    # A good object 3 m away renders (the depth range is not the (0.01, 1) fallback).
    far_box = SceneObject(trimesh.creation.box((0.3, 0.3, 0.3)), make_pose(t=(0.0, 0.0, 3.0)))
    res = Renderer(camera).render(Scene([far_box]))
    assert (res.instance == 0).sum() > 50 and res.far > 3.15
