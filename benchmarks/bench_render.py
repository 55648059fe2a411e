"""Renderer throughput against a bare moderngl draw-and-read loop of the same mesh, in the same run.

``python -m benchmarks.bench_render [--quick] [--json]`` prints one row per resolution: images/s of
``Renderer.render`` (rgb + depth + instance read back), images/s of the bare loop (one RGBA8 target,
a two-line shader, back faces culled, ``read_into`` a preallocated array), and their ratio. Single
calls of the loops are timed in turn (render, per-pixel render, bare, render, ...) and the medians
kept, so that load from other processes hits all of them alike.
It also times ``Renderer.render_rgb_batch`` (12 poses of one object, float RGB), the finite-difference
path, at ssaa 1, 2 and 4.

Targets (issue 3): ratio >= 0.6 and >= 300 images/s at 128x128 for a 10k-triangle mesh.
"""

from __future__ import annotations

import argparse
import functools
import json
import statistics
import time
from collections.abc import Callable
from typing import Any

import numpy as np

RESOLUTIONS = ((128, 128), (400, 400), (640, 480))
BATCH_POSES = 12

_BARE_VS = """
#version 330
uniform mat4 u_mvp;
in vec3 in_pos;
in vec3 in_nrm;
out vec3 v_nrm;
void main() { v_nrm = in_nrm; gl_Position = u_mvp * vec4(in_pos, 1.0); }
"""
_BARE_FS = """
#version 330
in vec3 v_nrm;
out vec4 f_color;
void main() { f_color = vec4(vec3(0.2 + 0.8 * abs(normalize(v_nrm).z)), 1.0); }
"""


def benchmark_mesh() -> Any:
    """A torus of exactly 10,000 triangles, outer radius 0.13 m."""
    import trimesh

    return trimesh.creation.torus(0.1, 0.03, major_sections=100, minor_sections=50)


def _pose() -> np.ndarray:
    T = np.eye(4)
    c, s = np.cos(0.9), np.sin(0.9)
    T[:3, :3] = [[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]
    T[:3, 3] = [0.01, -0.01, 0.45]
    return T


def _rate(step: Callable[[], None], seconds: float) -> float:
    step()
    n, t0 = 0, time.perf_counter()
    while True:
        step()
        n += 1
        dt = time.perf_counter() - t0
        if dt >= seconds:
            return n / dt


def _interleaved(loops: dict[str, Callable[[], None]], seconds: float) -> dict[str, float]:
    """Images/s of each loop from the median of single calls made in turn (a, b, c, a, b, c, ...).

    Load from other processes drifts over seconds; calls microseconds apart see the same load, so
    the ratio of two medians is far steadier than that of two back-to-back timed runs.
    """
    for step in loops.values():
        step()
    times: dict[str, list[float]] = {k: [] for k in loops}
    t_end = time.perf_counter() + seconds
    while time.perf_counter() < t_end or min(len(v) for v in times.values()) < 20:
        for key, step in loops.items():
            t0 = time.perf_counter()
            step()
            times[key].append(time.perf_counter() - t0)
    return {k: 1.0 / statistics.median(v) for k, v in times.items()}


def _bare_loop(ctx: Any, mesh: Any, camera: Any, pose: np.ndarray) -> Callable[[], None]:
    import moderngl

    from kosnet.render.projection import projection_matrix

    W, H = camera.width, camera.height
    prog = ctx.program(vertex_shader=_BARE_VS, fragment_shader=_BARE_FS)
    verts = np.hstack([mesh.vertices, mesh.vertex_normals]).astype("f4")
    vbo = ctx.buffer(verts.tobytes())
    ibo = ctx.buffer(mesh.faces.astype("i4").tobytes())
    vao = ctx.vertex_array(prog, [(vbo, "3f 3f", "in_pos", "in_nrm")], ibo)
    fbo = ctx.framebuffer([ctx.renderbuffer((W, H), 4)], ctx.depth_renderbuffer((W, H)))
    mvp = projection_matrix(camera, 0.3, 0.6) @ pose
    prog["u_mvp"].write(mvp.T.astype("f4").tobytes())
    out = np.empty((H, W, 4), np.uint8)

    def step() -> None:
        fbo.use()
        fbo.clear(0.0, 0.0, 0.0, 1.0, depth=1.0)
        ctx.enable(moderngl.DEPTH_TEST | moderngl.CULL_FACE)
        vao.render()
        fbo.read_into(out, components=4)
        ctx.disable(moderngl.CULL_FACE)

    return step


def _row(name: str, W: int, H: int, mesh: Any, gl_renderer: str, **fields: Any) -> dict:
    return {
        "name": name,
        "width": W,
        "height": H,
        "triangles": int(len(mesh.faces)),
        **fields,
        "gl_renderer": gl_renderer,
    }


def run(quick: bool = False) -> list[dict]:
    """Time the renderer and the bare loop at each resolution.

    Args:
        quick: shorter timings (about 15 s in all instead of about 60 s).

    Returns:
        one dict per measurement, each with ``name``, ``width``, ``height``, ``triangles``,
        ``images_per_s`` and ``gl_renderer``:

        - ``"render"``: ``Renderer(camera).render`` (default ``shading="auto"``; ``shading`` says
          which rate it chose), with ``bare_images_per_s`` and ``ratio`` (render / bare), and
          ``pixel_shading_images_per_s`` (the renderer forced to per-pixel shading);
        - ``"render_rgb_batch"`` (128 x 128 only): ``render_rgb_batch`` of ``poses`` = 12 poses, with
          ``ssaa``; images/s counts each pose.
    """
    from kosnet.geometry.camera import CameraIntrinsics
    from kosnet.render import Renderer, Scene, SceneObject, context_info, get_context

    seconds, rounds = (0.4, 3) if quick else (1.0, 5)
    mesh = benchmark_mesh()
    pose = _pose()
    gl_renderer = context_info()["GL_RENDERER"]
    scene = Scene([SceneObject(mesh, pose, color=(0.8, 0.4, 0.2))], background=(0.2, 0.3, 0.4))
    rows: list[dict] = []
    for W, H in RESOLUTIONS:
        f = 1.1 * max(W, H)
        camera = CameraIntrinsics(f, f, (W - 1) / 2, (H - 1) / 2, W, H)
        auto, pixel = Renderer(camera), Renderer(camera, shading="pixel")
        chosen = auto.shading_rate(scene.objects[0])
        loops = {
            "auto": lambda r=auto: r.render(scene),
            "pixel": lambda r=pixel: r.render(scene),
            "bare": _bare_loop(get_context(), mesh, camera, pose),
        }
        # Single calls in turn, median of each: load from other processes hits all loops alike.
        med = _interleaved(loops, seconds * rounds * len(loops))
        ratio = med["auto"] / med["bare"]
        rows.append(
            _row(
                "render",
                W,
                H,
                mesh,
                gl_renderer,
                shading=chosen,
                images_per_s=round(med["auto"], 1),
                bare_images_per_s=round(med["bare"], 1),
                ratio=round(ratio, 3),
                pixel_shading_images_per_s=round(med["pixel"], 1),
            )
        )
        if (W, H) == RESOLUTIONS[0]:
            poses = np.stack([pose] * BATCH_POSES)
            for ssaa in (1, 2, 4):
                step = functools.partial(auto.render_rgb_batch, scene, 0, poses, ssaa=ssaa)
                rate = _rate(step, seconds * 2)
                rows.append(
                    _row(
                        "render_rgb_batch",
                        W,
                        H,
                        mesh,
                        gl_renderer,
                        ssaa=ssaa,
                        poses=BATCH_POSES,
                        images_per_s=round(rate * BATCH_POSES, 1),
                    )
                )
    return rows


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="shorter timings")
    parser.add_argument("--json", action="store_true", help="print the rows as JSON")
    args = parser.parse_args(argv)
    rows = run(quick=args.quick)
    if args.json:
        print(json.dumps(rows, indent=2))
        return
    print(f"GL renderer: {rows[0]['gl_renderer']}; mesh: {rows[0]['triangles']} triangles")
    for r in rows:
        size = f"{r['width']}x{r['height']}"
        if r["name"] == "render":
            print(
                f"render            {size:>8}  {r['images_per_s']:7.1f} img/s ({r['shading']} shading)   "
                f"bare loop {r['bare_images_per_s']:7.1f} img/s   ratio {r['ratio']:.2f}   "
                f"[per-pixel shading {r['pixel_shading_images_per_s']:.1f} img/s]"
            )
        else:
            batch = f"ssaa={r['ssaa']}, {r['poses']} poses"
            print(f"render_rgb_batch  {size:>8}  {r['images_per_s']:7.1f} img/s   {batch}")


if __name__ == "__main__":
    main()
