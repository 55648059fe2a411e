"""GPU resources shared by every renderer of the process: programs and cached mesh/texture uploads.

The state lives in the context's ``extra`` slot, so it follows the one process-wide context. Meshes
are cached by identity and checked with trimesh's content hash (cheap: trimesh caches it until the
arrays change), so a mesh that is edited in place is uploaded again. Images are the read-only copies
made by :mod:`kosnet.render.scene`, so identity is enough. Both caches are LRU with a byte budget.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from kosnet.render import shaders

__all__ = ["GLState", "MeshBuffers", "gl_state"]

# Splitting vertices at creases sharper than this keeps boxes and cylinder caps flat-shaded.
_CREASE_ANGLE_RAD = math.radians(30.0)
_MESH_BUDGET_BYTES = 256 << 20
_TEXTURE_BUDGET_BYTES = 128 << 20
_POOL_ITEMS = 8


@dataclass
class MeshBuffers:
    """One mesh on the GPU: interleaved (position, normal, uv) float32 vertices and int32 indices."""

    vbo: Any
    ibo: Any
    center: np.ndarray  # (3,) bounding-sphere centre, object frame, metres
    radius: float  # bounding-sphere radius, metres
    closed: bool  # a consistently wound, outward-facing closed surface: back faces can be culled
    triangles: int
    nbytes: int
    content_hash: int
    normal_spread_rad: float  # 95th percentile over faces of the largest angle between its vertex normals
    mesh: Any  # kept alive so that id() is not reused while cached
    vaos: dict = field(default_factory=dict)  # program key -> vertex array

    def release(self) -> None:
        for vao in self.vaos.values():
            vao.release()
        self.vbo.release()
        self.ibo.release()


def normal_spread(verts: np.ndarray, faces: np.ndarray) -> float:
    """How much the shading normal turns across a triangle: the 95th percentile, over faces, of the
    largest angle (radians) between two of its vertex normals (``verts`` as from :func:`mesh_arrays`)."""
    if len(faces) == 0:
        return 0.0
    n = verts[:, 3:6].astype(np.float64)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    cos = [np.einsum("ij,ij->i", n[faces[:, a]], n[faces[:, b]]) for a, b in ((0, 1), (1, 2), (0, 2))]
    return float(np.percentile(np.arccos(np.clip(np.min(cos, axis=0), -1.0, 1.0)), 95))


def mesh_arrays(mesh: Any) -> tuple[np.ndarray, np.ndarray]:
    """(V, 8) float32 vertices [x y z nx ny nz u v] and (F, 3) int32 faces ready for upload."""
    import trimesh

    uv = getattr(getattr(mesh, "visual", None), "uv", None)
    if uv is not None and len(uv) == len(mesh.vertices):
        # Textured meshes come with their vertices split at UV seams; keep them as they are.
        src, uv = mesh, np.asarray(uv, dtype=np.float64)
    else:
        src = trimesh.graph.smooth_shade(mesh, angle=_CREASE_ANGLE_RAD)
        uv = np.zeros((len(src.vertices), 2))
    verts = np.hstack([src.vertices, src.vertex_normals, uv]).astype(np.float32)
    faces = np.ascontiguousarray(src.faces, dtype=np.int32)
    return np.ascontiguousarray(verts), faces


class _LRU:
    def __init__(self, budget_bytes: int) -> None:
        self.items: OrderedDict[Any, Any] = OrderedDict()
        self.sizes: dict[Any, int] = {}
        self.total = 0
        self.budget = budget_bytes

    def get(self, key: Any) -> Any:
        item = self.items.get(key)
        if item is not None:
            self.items.move_to_end(key)
        return item

    def put(self, key: Any, item: Any, nbytes: int) -> None:
        self.pop(key)
        self.items[key] = item
        self.sizes[key] = nbytes
        self.total += nbytes
        while self.total > self.budget and len(self.items) > 1:
            self.pop(next(iter(self.items)))

    def pop(self, key: Any) -> None:
        item = self.items.pop(key, None)
        if item is not None:
            self.total -= self.sizes.pop(key)
            _release(item)


def _release(item: Any) -> None:
    if isinstance(item, MeshBuffers):
        item.release()
    else:
        item[1].release()


class GLState:
    """Programs and caches of one context."""

    def __init__(self, ctx: Any) -> None:
        self.ctx = ctx
        self._programs: dict[Any, Any] = {}
        self.prog_geom = ctx.program(vertex_shader=shaders.GEOMETRY_VS, fragment_shader=shaders.GEOMETRY_FS)
        self.prog_background = ctx.program(
            vertex_shader=shaders.FULLSCREEN_VS, fragment_shader=shaders.BACKGROUND_FS
        )
        self.prog_downsample = ctx.program(
            vertex_shader=shaders.FULLSCREEN_VS, fragment_shader=shaders.DOWNSAMPLE_FS
        )
        self.vao_background = ctx.vertex_array(self.prog_background, [])
        self.vao_downsample = ctx.vertex_array(self.prog_downsample, [])
        self.prog_background["u_image"].value = 0
        self.prog_downsample["u_src"].value = 0
        self._meshes = _LRU(_MESH_BUDGET_BYTES)
        self._textures = _LRU(_TEXTURE_BUDGET_BYTES)
        self._pool: OrderedDict[Any, Any] = OrderedDict()

    # ------------------------------------------------------------------------------------ pooling
    def pooled(self, key: Any, factory: Any, max_items: int = _POOL_ITEMS) -> Any:
        """A shared object (framebuffer sets of one size), made by ``factory()`` on first use.

        Renderers of the same size share their framebuffers: renders run one at a time on the one
        context, and results are copied out before the next render. LRU, at most ``max_items``.
        """
        item = self._pool.get(key)
        if item is None:
            item = factory()
            self._pool[key] = item
            while len(self._pool) > max_items:
                self._pool.popitem(last=False)  # released when the last renderer using it goes
        else:
            self._pool.move_to_end(key)
        return item

    # ------------------------------------------------------------------------------------ programs
    def shade_program(self, shading: int, tex_mode: int, n_dir: int, n_point: int) -> Any:
        """The object program specialised for shading rate, texture mode and light counts.

        Compiled once per process; its active uniforms are in ``program.extra`` (name -> uniform).
        """
        key = ("shade", shading, tex_mode, n_dir, n_point)
        prog = self._programs.get(key)
        if prog is None:
            prog = self.ctx.program(
                vertex_shader=shaders.object_vertex_shader(shading, tex_mode, n_dir, n_point),
                fragment_shader=shaders.object_fragment_shader(shading, tex_mode, n_dir, n_point),
            )
            if tex_mode != shaders.TEX_NONE:
                prog["u_tex"].value = 0
            prog.extra = {name: prog[name] for name in prog}
            self._programs[key] = prog
        return prog

    def vertex_array(self, buf: MeshBuffers, prog: Any) -> Any:
        """The vertex array binding ``buf`` to ``prog`` (created on first use)."""
        key = id(prog)
        vao = buf.vaos.get(key)
        if vao is None:
            # Interleaved [pos 3f, normal 3f, uv 2f]; attributes a variant does not use are skipped.
            fmt, names = [], []
            for name, size in (("in_pos", 3), ("in_nrm", 3), ("in_uv", 2)):
                if name in prog:
                    fmt.append(f"{size}f")
                    names.append(name)
                else:
                    fmt.append(f"{4 * size}x")
            layout = [(buf.vbo, " ".join(fmt), *names)]
            vao = self.ctx.vertex_array(prog, layout, buf.ibo)
            buf.vaos[key] = vao
        return vao

    # ------------------------------------------------------------------------------------ meshes
    def mesh(self, mesh: Any) -> MeshBuffers:
        """The GPU buffers of a trimesh, uploading it on first use or after it changed."""
        key = id(mesh)
        content_hash = hash(mesh)
        buf = self._meshes.get(key)
        if buf is not None and buf.mesh is mesh and buf.content_hash == content_hash:
            return buf
        verts, faces = mesh_arrays(mesh)
        vbo = self.ctx.buffer(verts.tobytes())
        ibo = self.ctx.buffer(faces.tobytes())
        v = np.asarray(mesh.vertices, dtype=np.float64)
        center = 0.5 * (v.min(axis=0) + v.max(axis=0))
        radius = float(np.sqrt(((v - center) ** 2).sum(axis=1).max()))
        closed = bool(mesh.is_volume)
        nbytes = verts.nbytes + faces.nbytes
        buf = MeshBuffers(
            vbo,
            ibo,
            center,
            radius,
            closed,
            len(faces),
            nbytes,
            content_hash,
            normal_spread(verts, faces),
            mesh,
        )
        self._meshes.put(key, buf, nbytes)
        return buf

    # ---------------------------------------------------------------------------------- textures
    def texture(self, image: np.ndarray, *, mipmaps: bool = True, size: tuple[int, int] | None = None) -> Any:
        """A texture of a read-only HxWx3 uint8 image (cached by identity; the image is kept alive).

        Args:
            image: HxWx3 uint8, row 0 at the top (uploaded as texture row 0).
            mipmaps: trilinear, repeating sampling for surface textures; False gives a nearest-sampled
                texture for ``texelFetch`` (backgrounds).
            size: (width, height) to resize to first (area interpolation when shrinking).
        """
        key = (id(image), mipmaps, size)
        hit = self._textures.get(key)
        if hit is not None and hit[0] is image:
            return hit[1]
        import moderngl

        data = image
        if size is not None and (image.shape[1], image.shape[0]) != tuple(size):
            import cv2

            shrink = size[0] < image.shape[1] or size[1] < image.shape[0]
            data = cv2.resize(
                image, tuple(size), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR
            )
        h, w = data.shape[:2]
        tex = self.ctx.texture((w, h), 3, data=np.ascontiguousarray(data).tobytes(), alignment=1)
        if mipmaps:
            tex.build_mipmaps()
            tex.filter = (moderngl.LINEAR_MIPMAP_LINEAR, moderngl.LINEAR)
            tex.anisotropy = 4.0
        else:
            tex.filter = (moderngl.NEAREST, moderngl.NEAREST)
            tex.repeat_x = tex.repeat_y = False
        self._textures.put(key, (image, tex), data.nbytes * (4 if mipmaps else 3) // 3)
        return tex

    def clear_caches(self) -> None:
        """Release every cached mesh and texture and forget pooled framebuffers."""
        for lru in (self._meshes, self._textures):
            for key in list(lru.items):
                lru.pop(key)
        self._pool.clear()


def gl_state() -> GLState:
    """The :class:`GLState` of the process's context (created with it)."""
    from kosnet.render.context import get_context

    ctx = get_context()
    extra = ctx.extra if isinstance(ctx.extra, dict) else None
    if extra is None:
        extra = {}
        ctx.extra = extra
    state = extra.get("kosnet.render")
    if state is None:
        state = GLState(ctx)
        extra["kosnet.render"] = state
    return state
