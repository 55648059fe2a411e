"""The rasteriser: :class:`Renderer` turns a :class:`~kosnet.render.scene.Scene` into images.

Outputs of :meth:`Renderer.render` (row 0 at the top, OpenCV pixel convention):

- ``rgb``: (H, W, 3) uint8, optionally supersampled (``ssaa``) for coverage-accurate edges;
- ``depth``: (H, W) float32, camera-frame z in metres at each pixel centre, 0 where empty;
- ``instance``: (H, W) int32, the index into ``scene.objects`` visible at each pixel centre, -1 empty.

``depth`` and ``instance`` always come from a pass at the output resolution with no anti-aliasing,
so they are exact point samples at pixel centres whatever ``ssaa`` is. The colour, depth and instance
of one pass are drawn together into two render targets (MRT: colour, and (z, index) pairs) and read
back into preallocated arrays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from kosnet.errors import RenderError, field_error
from kosnet.geometry.camera import CameraIntrinsics
from kosnet.render.gpu import GLState, MeshBuffers, gl_state
from kosnet.render.projection import depth_range, projection_matrix
from kosnet.render.scene import PointLight, Scene, SceneObject, _validate_pose
from kosnet.render.shaders import SHADE_PIXEL, SHADE_VERTEX, TEX_NONE, TEX_TRIPLANAR, TEX_UV

__all__ = ["Renderer", "RenderResult"]

# 4 x 4 = 16 samples per pixel at most: a 640 x 480 float target at 4x is already 78 MB.
_MAX_SSAA = 4


@dataclass(frozen=True, eq=False)
class RenderResult:
    """One rendered view.

    Attributes:
        rgb: (H, W, 3) uint8 RGB.
        depth: (H, W) float32 camera z in metres (OpenCV frame), 0 where no object is visible.
        instance: (H, W) int32 index into ``scene.objects``, -1 where no object is visible.
        near, far: the depth-test planes used, metres (diagnostic).
    """

    rgb: np.ndarray
    depth: np.ndarray
    instance: np.ndarray
    near: float
    far: float

    def mask(self, index: int) -> np.ndarray:
        """(H, W) bool: where object ``index`` is visible."""
        return self.instance == index


class _Targets:
    """Framebuffers of one renderer (lazily created; one set per supersampling factor)."""

    def __init__(self, ctx: Any, width: int, height: int) -> None:
        self.ctx = ctx
        self.size = (width, height)
        self._cache: dict[Any, Any] = {}

    def _get(self, key: Any, make: Any) -> Any:
        item = self._cache.get(key)
        if item is None:
            item = make()
            self._cache[key] = item
        return item

    def _tex(self, key: str, scale: int, components: int, dtype: str) -> Any:
        w, h = self.size
        return self._get(
            (key, scale), lambda: self.ctx.texture((w * scale, h * scale), components, dtype=dtype)
        )

    def _depth(self, key: str, scale: int) -> Any:
        w, h = self.size
        return self._get(("depth", key, scale), lambda: self.ctx.depth_renderbuffer((w * scale, h * scale)))

    def rgb8(self) -> Any:
        return self._tex("rgb8", 1, 4, "f1")

    def depth_id(self) -> Any:
        return self._tex("depth_id", 1, 2, "f4")

    def depth_f(self) -> Any:
        return self._tex("depth_f", 1, 1, "f4")

    def full(self) -> Any:
        """Native: [rgb8 with the instance id in alpha, camera z] + depth buffer (the one-pass path)."""
        return self._get(
            "full",
            lambda: self.ctx.framebuffer([self.rgb8(), self.depth_f()], self._depth("n", 1)),
        )

    def geometry(self) -> Any:
        """Native: [(depth, id)] + depth buffer (the exact pass beside a supersampled colour pass)."""
        return self._get("geom", lambda: self.ctx.framebuffer([self.depth_id()], self._depth("n", 1)))

    def rgb8_only(self) -> Any:
        """Native: [rgb8] + depth (clearing it to a flat background; the downsampling target)."""
        return self._get("rgb8_only", lambda: self.ctx.framebuffer([self.rgb8()], self._depth("n", 1)))

    def color_f(self, scale: int, key: str = "work") -> Any:
        """[RGBA float32] + depth at ``scale`` times the output size (shading without quantisation)."""
        return self._get(
            ("color_f", key, scale),
            lambda: self.ctx.framebuffer([self._tex(f"cf_{key}", scale, 4, "f4")], self._depth(key, scale)),
        )

    def output_f(self) -> Any:
        """Native [RGBA float32], the downsampling target of the float path."""
        return self._get("out_f", lambda: self.ctx.framebuffer([self._tex("out_f", 1, 4, "f4")]))

    def buffer(self, key: str, shape: tuple[int, ...], dtype: Any) -> np.ndarray:
        return self._get(("np", key, shape), lambda: np.empty(shape, dtype=dtype))


def _check_ssaa(value: Any, name: str = "ssaa") -> int:
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, np.integer))
        or not 1 <= int(value) <= _MAX_SSAA
    ):
        raise field_error(RenderError, name, f"an integer supersampling factor in [1, {_MAX_SSAA}]", value)
    return int(value)


_SHADING_MODES = ("auto", "pixel", "vertex")
# "auto" shades per vertex when the shading inputs barely change across a triangle: the normal turns by
# at most this much (95th percentile over faces), the view direction by at most this much (a triangle's
# angular size from the camera), and the specular lobe is this wide (GGX roughness): glossier lobes fall
# between vertex normals. Gouraud is then within a few levels of per-pixel shading (docs/rendering.md).
AUTO_VERTEX_SHADING_MAX_NORMAL_SPREAD_RAD = math.radians(10.0)
AUTO_VERTEX_SHADING_MAX_TRIANGLE_RAD = math.radians(10.0)
AUTO_VERTEX_SHADING_MIN_ROUGHNESS = 0.5


class Renderer:
    """OpenGL (moderngl, EGL) renderer for one camera.

    All renderers of a process share one GL context and its mesh/texture caches; each owns its
    framebuffers, so renderers of different sizes coexist.

    Args:
        camera: intrinsics; the output is ``camera.height`` x ``camera.width``.
        ssaa: default supersampling factor of ``rgb`` (1 = off; 2 or 4 = 4 or 16 samples per pixel,
            box-filtered). ``depth`` and ``instance`` are never anti-aliased.
        shading: ``"pixel"`` evaluates the lighting per pixel; ``"vertex"`` per vertex (Gouraud;
            textures still per pixel); ``"auto"`` (default) picks per object: per vertex when its
            triangles cover at most 4 px^2 on average in the output image and its roughness is at
            least 0.5 (there per-pixel shading changes pixels by a few levels at most, but costs a
            shader run per tiny triangle on a software rasteriser), per pixel otherwise.

    Raises:
        RenderError: no EGL context can be made, or bad arguments.

    Example:
        >>> import numpy as np, trimesh
        >>> from kosnet.geometry.camera import CameraIntrinsics
        >>> from kosnet.render import Renderer, Scene, SceneObject
        >>> cam = CameraIntrinsics(100.0, 100.0, 31.5, 23.5, 64, 48)
        >>> pose = np.eye(4); pose[2, 3] = 0.5
        >>> res = Renderer(cam).render(Scene([SceneObject(trimesh.creation.box((0.1,) * 3), pose)]))
        >>> res.rgb.shape, res.depth.dtype, int(res.instance.max())
        ((48, 64, 3), dtype('float32'), 0)
    """

    def __init__(self, camera: CameraIntrinsics, *, ssaa: int = 1, shading: str = "auto") -> None:
        if not isinstance(camera, CameraIntrinsics):
            raise field_error(
                RenderError, "camera", "a kosnet.geometry.CameraIntrinsics", type(camera).__name__
            )
        if shading not in _SHADING_MODES:
            raise field_error(RenderError, "shading", f"one of {_SHADING_MODES}", shading)
        self._camera = camera
        self._ssaa = _check_ssaa(ssaa)
        self._shading = shading
        self._state: GLState = gl_state()
        self._targets: _Targets | None = None
        self._acquire()

    @property
    def camera(self) -> CameraIntrinsics:
        """The intrinsics this renderer draws with."""
        return self._camera

    @property
    def ssaa(self) -> int:
        """The default supersampling factor of ``rgb``."""
        return self._ssaa

    @property
    def shading(self) -> str:
        """The shading rate: ``"auto"``, ``"pixel"`` or ``"vertex"``."""
        return self._shading

    def shading_rate(self, obj: SceneObject) -> str:
        """``"pixel"`` or ``"vertex"``: how this renderer shades ``obj`` at its pose (see ``shading``)."""
        buf = self._state.mesh(obj.mesh)
        rate = self._shading_rate(buf, obj.cam_from_obj, obj.material.roughness)
        return "vertex" if rate == SHADE_VERTEX else "pixel"

    def release(self) -> None:
        """Drop this renderer's framebuffers.

        Framebuffers are pooled per image size (a few sizes, least recently used first out) and
        shared by renderers of that size; they are freed when neither the pool nor a renderer holds
        them. The context and the mesh and texture caches stay; a later render takes them again.
        """
        self._targets = None

    def _acquire(self) -> _Targets:
        if self._targets is None:
            size = (self._camera.width, self._camera.height)
            self._targets = self._state.pooled(("targets", size), lambda: _Targets(self._state.ctx, *size))
        return self._targets

    # ------------------------------------------------------------------------------------ public
    def render(self, scene: Scene, *, ssaa: int | None = None) -> RenderResult:
        """Render ``scene``: rgb (uint8), depth (float32 metres) and instance (int32) maps.

        Args:
            scene: the :class:`Scene` (poses in this camera's frame).
            ssaa: supersampling factor of ``rgb`` for this call (default: the renderer's).

        Returns:
            :class:`RenderResult` with (H, W, 3) ``rgb``, (H, W) ``depth`` and (H, W) ``instance``.
        """
        self._check_scene(scene)
        s = self._ssaa if ssaa is None else _check_ssaa(ssaa)
        tg = self._acquire()
        draws = [self._item(i, o) for i, o in enumerate(scene.objects)]
        near, far = depth_range(_spheres(draws))
        lights = _LightUniforms(scene)
        W, H = self._camera.width, self._camera.height
        rgba = tg.buffer("rgba8", (H, W, 4), np.uint8)
        if s == 1 and len(draws) <= MAX_ONE_PASS_OBJECTS:
            # One pass into [colour + id in alpha, z]: one clear sets the colour target to the
            # background with alpha 0 (empty); it also leaves background values in z, which the
            # decode zeroes where alpha is 0. (A colour-masked second clear cost llvmpipe more than
            # the whole draw at 640 x 480.)
            fbo = tg.full()
            if scene.background_image is None:
                fbo.clear(*scene.background, 0.0, depth=1.0)
            else:
                self._fill_background(fbo, scene, 1)
            fbo.use()
            self._draw(scene, draws, self._camera_proj(1, near, far), lights)
            depth = tg.buffer("depth_f", (H, W), np.float32)
            fbo.read_into(rgba, components=4, attachment=0)
            fbo.read_into(depth, components=1, attachment=1, dtype="f4")
            return RenderResult(*_decode_one_pass(rgba, depth), near=near, far=far)
        # Supersampled colour (or more objects than alpha can number): an exact depth/instance pass,
        # then the colour at s times the size, box-filtered down.
        geom = tg.geometry()
        geom.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        geom.use()
        self._draw(scene, draws, self._camera_proj(1, near, far), None)
        hi = tg.color_f(s)
        self._fill_background(hi, scene, s)
        hi.use()
        self._draw(scene, draws, self._camera_proj(s, near, far), lights)
        rgb_fbo = tg.rgb8_only()
        self._downsample(hi.color_attachments[0], rgb_fbo, s)
        depth_id = tg.buffer("depth_id", (H, W, 2), np.float32)
        rgb_fbo.read_into(rgba, components=4, attachment=0)
        geom.read_into(depth_id, components=2, attachment=0, dtype="f4")
        return RenderResult(*_decode(rgba, depth_id), near=near, far=far)

    def render_rgb_batch(
        self, scene: Scene, target: int, poses: np.ndarray, *, ssaa: int | None = None
    ) -> np.ndarray:
        """Render ``scene`` once per pose of object ``target``, colour only, as floats.

        The fast path for finite differences: the background and the other objects are drawn once
        and copied, the target is drawn per pose, and only colour is read back, unquantised. The
        shading rate of the target (``shading="auto"``) is chosen once, at its scene pose, so that
        every image of the batch is rendered the same way.

        Args:
            scene: the scene; ``scene.objects[target].cam_from_obj`` only sets the shading rate.
            target: index of the object that moves.
            poses: (N, 4, 4) ``cam_from_obj`` of the target, metres.
            ssaa: supersampling factor (default: the renderer's); use 2 or 4 for coverage-accurate
                edges, so that images change smoothly with sub-pixel motion.

        Returns:
            (N, H, W, 3) float32 RGB in [0, 1]; image k equals ``render(scene with the target at
            poses[k], ssaa=ssaa).rgb / 255`` up to 8-bit rounding.

        Raises:
            RenderError: bad ``target`` or ``ssaa``; PoseError naming ``poses[i]``.
        """
        self._check_scene(scene)
        s = self._ssaa if ssaa is None else _check_ssaa(ssaa)
        n_obj = len(scene.objects)
        if isinstance(target, bool) or not isinstance(target, (int, np.integer)) or not 0 <= target < n_obj:
            raise field_error(RenderError, "target", f"an object index in [0, {n_obj})", target)
        target = int(target)
        poses = np.asarray(poses, dtype=np.float64)
        if poses.ndim != 3 or poses.shape[1:] != (4, 4):
            raise field_error(
                RenderError, "poses", "an (N, 4, 4) array of cam_from_obj", f"shape {poses.shape}"
            )
        checked = [_validate_pose(p, f"poses[{i}]") for i, p in enumerate(poses)]
        tg = self._acquire()
        W, H = self._camera.width, self._camera.height
        out = np.empty((len(checked), H, W, 3), dtype=np.float32)
        if not checked:
            return out
        others = [self._item(i, o) for i, o in enumerate(scene.objects) if i != target]
        # The shading rate is chosen at the scene pose, so that all poses are drawn alike.
        moved = [self._item(target, scene.objects[target], pose) for pose in checked]
        near, far = depth_range(_spheres(others + moved))
        proj = self._camera_proj(s, near, far)
        lights = _LightUniforms(scene)
        work = tg.color_f(s, "work")
        static = tg.color_f(s, "static") if others else None
        if static is not None:
            # Background and the other objects once; each pose starts from a copy of them.
            self._fill_background(static, scene, s)
            static.use()
            self._draw(scene, others, proj, lights)
        staging = tg.buffer("rgba_f", (H, W, 4), np.float32)
        read_fbo = work if s == 1 else tg.output_f()
        ctx = self._state.ctx
        for k, item in enumerate(moved):
            if static is not None:
                ctx.copy_framebuffer(work, static)
            else:
                self._fill_background(work, scene, s)
            work.use()
            self._draw(scene, [item], proj, lights)
            if s > 1:
                self._downsample(work.color_attachments[0], read_fbo, s)
            read_fbo.read_into(staging, components=4, attachment=0, dtype="f4")
            out[k] = staging[:, :, :3]
        return out

    # ----------------------------------------------------------------------------------- drawing
    def _check_scene(self, scene: Any) -> None:
        if not isinstance(scene, Scene):
            raise field_error(RenderError, "scene", "a kosnet.render.Scene", type(scene).__name__)

    def _item(self, index: int, obj: SceneObject, pose: np.ndarray | None = None) -> _DrawItem:
        """What to draw for ``obj``: its buffers, ``pose`` (default its own) and its shading rate."""
        buf = self._state.mesh(obj.mesh)
        rate = self._shading_rate(buf, obj.cam_from_obj, obj.material.roughness)
        return _DrawItem(index, buf, obj.cam_from_obj if pose is None else pose, rate)

    def _shading_rate(self, buf: MeshBuffers, pose: np.ndarray, roughness: float) -> int:
        if self._shading != "auto":
            return SHADE_VERTEX if self._shading == "vertex" else SHADE_PIXEL
        if roughness < AUTO_VERTEX_SHADING_MIN_ROUGHNESS:
            return SHADE_PIXEL
        if buf.normal_spread_rad > AUTO_VERTEX_SHADING_MAX_NORMAL_SPREAD_RAD:
            return SHADE_PIXEL  # a coarse curved mesh: highlights would be cut into facets
        z = float(pose[2, :3] @ buf.center + pose[2, 3])
        if z <= buf.radius:
            return SHADE_PIXEL  # the camera is close to or inside the object: no estimate
        # A triangle's angular size: the object's solid angle shared by its visible triangles.
        half_angle = math.asin(buf.radius / z)
        visible_triangles = max(1.0, buf.triangles / (2.0 if buf.closed else 1.0))
        triangle_rad = math.sqrt(2.0 * math.pi * half_angle * half_angle / visible_triangles)
        return SHADE_VERTEX if triangle_rad <= AUTO_VERTEX_SHADING_MAX_TRIANGLE_RAD else SHADE_PIXEL

    def _camera_proj(self, scale: int, near: float, far: float) -> _Projection:
        """The projection of the ``scale`` x supersampled image, as GLSL (column-major) bytes.

        Its y row is negated, so that image row v lands on window row y_w = v: framebuffer memory is
        then top-down and readbacks need no row flip. (That mirror turns the winding of front faces
        clockwise; :meth:`_draw` sets ``front_face`` accordingly.)
        """
        cam = _scaled(self._camera, scale)
        proj = projection_matrix(cam, near, far)
        proj[1] = -proj[1]
        # Window (x_w, y_w), y_w = row: u = x_w - 0.5, v = y_w - 0.5, then x / z = (u - cx) / fx.
        unproject = (
            1.0 / cam.fx,
            (-0.5 - cam.cx) / cam.fx,
            1.0 / cam.fy,
            (-0.5 - cam.cy) / cam.fy,
        )
        return _Projection(proj.T.astype(np.float32).tobytes(), unproject)

    def _fill_background(self, fbo: Any, scene: Scene, scale: int) -> None:
        """Clear ``fbo`` (depth to far, depth/instance to 0) and fill its colour with the background.

        A flat colour is a clear (single-target framebuffers only); an image is a full-screen pass.
        """
        st = self._state
        image = scene.background_image
        if image is None:
            fbo.clear(*scene.background, 1.0, depth=1.0)
            return
        fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        fbo.use()
        gl = _gl()
        st.ctx.disable(gl.DEPTH_TEST | gl.CULL_FACE)
        prog = st.prog_background
        st.texture(image, mipmaps=False, size=self._camera.size).use(location=0)
        prog["u_scale"].value = scale
        st.vao_background.render(vertices=3)

    def _draw(
        self, scene: Scene, items: list[_DrawItem], projection: _Projection, lights: _LightUniforms | None
    ) -> None:
        """Draw ``items`` into the bound framebuffer; ``lights`` None draws depth/instance only."""
        proj, unproject = projection.matrix, projection.unproject
        st = self._state
        gl = _gl()
        ctx = st.ctx
        ctx.enable(gl.DEPTH_TEST)
        ctx.front_face = "cw"  # the y-mirrored projection (see _camera_proj)
        culling = None
        for item in items:
            buf = item.buf
            if buf.closed != culling:
                # Closed, outward-wound meshes: skip back faces (half the work, same image).
                (ctx.enable if buf.closed else ctx.disable)(gl.CULL_FACE)
                culling = buf.closed
            pose_bytes = item.pose.T.astype(np.float32).tobytes()
            if lights is None:
                prog = st.prog_geom
                prog["u_proj"].write(proj)
                prog["u_cam_from_obj"].write(pose_bytes)
                prog["u_instance"].value = float(item.index + 1)
                st.vertex_array(buf, prog).render()
                continue
            obj = scene.objects[item.index]
            tex = obj.albedo_texture
            mat = obj.material
            mode = TEX_NONE if tex is None else (TEX_UV if mat.mapping == "uv" else TEX_TRIPLANAR)
            prog = st.shade_program(item.rate, mode, lights.n_dir, lights.n_point)
            u = prog.extra
            u["u_proj"].write(proj)
            if "u_unproject" in u:
                u["u_unproject"].value = unproject
            u["u_cam_from_obj"].write(pose_bytes)
            u["u_instance"].value = float(item.index + 1)
            # The compiler drops uniforms a variant does not use (no lights: no roughness).
            for name, value in (
                ("u_albedo", obj.albedo),
                ("u_roughness", mat.roughness),
                ("u_metallic", mat.metallic),
                ("u_specular", mat.specular),
                ("u_two_sided", not buf.closed),
            ):
                uniform = u.get(name)
                if uniform is not None:
                    uniform.value = value
            lights.write(u)
            if tex is not None:
                st.texture(tex).use(location=0)
                if mode == TEX_TRIPLANAR:
                    u["u_tex_scale"].value = 1.0 / mat.texture_scale_m
                    if "u_obj_from_cam" in u:
                        u["u_obj_from_cam"].write(np.linalg.inv(item.pose).T.astype(np.float32).tobytes())
            st.vertex_array(buf, prog).render()
        ctx.disable(gl.CULL_FACE)
        ctx.front_face = "ccw"  # the context is shared: leave GL's default

    def _downsample(self, src_tex: Any, dst_fbo: Any, scale: int) -> None:
        st = self._state
        dst_fbo.use()
        gl = _gl()
        st.ctx.disable(gl.DEPTH_TEST | gl.CULL_FACE)
        src_tex.use(location=0)
        st.prog_downsample["u_scale"].value = scale
        st.vao_downsample.render(vertices=3)


@dataclass(frozen=True)
class _Projection:
    matrix: bytes  # projection_matrix, float32, column-major
    unproject: tuple[float, float, float, float]  # gl_FragCoord -> (x / z, y / z), see the shader


@dataclass(frozen=True)
class _DrawItem:
    index: int  # into scene.objects
    buf: MeshBuffers
    pose: np.ndarray  # cam_from_obj
    rate: int  # SHADE_PIXEL or SHADE_VERTEX


MAX_ONE_PASS_OBJECTS = 254
"""Objects the one-pass path numbers in the 8-bit alpha channel (0 is empty); more take two passes."""


_INSTANCE_LUT = np.arange(-1, 255, dtype=np.int32).reshape(1, 256)
"""Stored uint8 id (index + 1, 0 where empty) -> int32 instance (-1 where empty), for ``cv2.LUT``."""


def _decode(rgba: np.ndarray, depth_id: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Top-down GL readbacks [RGBA], [(z, index + 1)] -> new (rgb uint8, depth float32, instance int32)."""
    import cv2

    rgb = cv2.cvtColor(rgba, cv2.COLOR_RGBA2RGB)  # cv2 drops alpha several times faster than numpy
    depth, ids = cv2.split(depth_id)
    instance = ids.astype(np.int32)
    instance -= 1
    return rgb, depth, instance


def _decode_one_pass(rgba: np.ndarray, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Top-down [RGB + (index + 1) in alpha] and z readbacks -> new rgb, depth, instance.

    OpenCV does each step in one pass into a new array (about 4x faster than numpy's astype and
    boolean-mask assignment at 400 x 400): the id through a lookup table, z copied where the id is
    set (zero elsewhere, where the clear left the background colour).
    """
    import cv2

    rgb = cv2.cvtColor(rgba, cv2.COLOR_RGBA2RGB)
    ids = cv2.extractChannel(rgba, 3)
    instance = cv2.LUT(ids, _INSTANCE_LUT)
    z = cv2.copyTo(depth, ids)
    return rgb, z, instance


def _gl() -> Any:
    import moderngl

    return moderngl


class _LightUniforms:
    """A scene's ambient and lights as uniform bytes, split by kind (the shader is specialised)."""

    def __init__(self, scene: Scene) -> None:
        dirs = [lt for lt in scene.lights if not isinstance(lt, PointLight)]
        points = [lt for lt in scene.lights if isinstance(lt, PointLight)]
        self.n_dir, self.n_point = len(dirs), len(points)
        self.ambient = tuple(scene.ambient)

        def rgb(lts: list[Any]) -> bytes:
            return np.array([np.asarray(lt.color) * lt.intensity for lt in lts], dtype=np.float32).tobytes()

        # The shader wants the unit vector towards a directional light: minus its direction of travel.
        self.dir_l = np.array([[-c for c in lt.direction] for lt in dirs], dtype=np.float32).tobytes()
        self.dir_rgb = rgb(dirs)
        self.point_pos = np.array([lt.position for lt in points], dtype=np.float32).tobytes()
        self.point_rgb = rgb(points)

    def write(self, uniforms: dict[str, Any]) -> None:
        """Set the uniforms a program uses (the compiler drops unused ones)."""
        for name, data in (
            ("u_dir_l", self.dir_l),
            ("u_dir_rgb", self.dir_rgb),
            ("u_point_pos", self.point_pos),
            ("u_point_rgb", self.point_rgb),
        ):
            uniform = uniforms.get(name)
            if uniform is not None and data:
                uniform.write(data)
        if "u_ambient" in uniforms:
            uniforms["u_ambient"].value = self.ambient


def _scaled(camera: CameraIntrinsics, scale: int) -> CameraIntrinsics:
    """The intrinsics of the ``scale`` x supersampled image (pixel (u + 0.5) s - 0.5)."""
    return camera if scale == 1 else camera.scaled(float(scale))


def _spheres(items: list[_DrawItem]) -> np.ndarray:
    """(N, 4) bounding spheres (x, y, z, r) in the camera frame."""
    rows = [(*(it.pose[:3, :3] @ it.buf.center + it.pose[:3, 3]), it.buf.radius) for it in items]
    return np.asarray(rows, dtype=np.float64).reshape(-1, 4)
