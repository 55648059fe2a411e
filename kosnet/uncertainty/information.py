"""Finite-difference pose information from rendered images (paper III-C, DESIGN section 5).

The image model is ``I = f(T) + n``: f renders the whole scene (background, occluders and distractors
included) with the target at ``T = cam_from_obj``, intensities in [0, 1], and n is Gaussian with
standard deviation ``pixel_sigma`` per measurement. Linearising f on the right perturbation
``T Exp(xi)``, xi = [omega, v] (GTSAM order), gives the information ``Lambda = J^T J / pixel_sigma^2``
with ``J[:, i] = (f(T Exp(+delta e_i)) - f(T Exp(-delta e_i))) / (2 delta)`` over all pixels and
channels; delta is ``step_rad`` for i < 3 and ``step_m`` for i >= 3.

Model choices (see docs/uncertainty.md for the measurements behind the defaults):

- renders are supersampled (``ssaa``) so that silhouettes move smoothly with sub-pixel motion;
- the differences are box-averaged onto an analysis grid of about ``grid_px`` pixels on the longer
  side (an integer block; the information is then scaled to a grid of exactly ``grid_px`` cells),
  and each grid cell counts as one measurement: the mismatch between a rendered model and a
  real image is correlated over a fixed fraction of the image, not independent per sensor pixel, so
  the information does not grow with resolution (at 128 x 128, the reference size, this is a no-op);
- ``pixel_sigma`` stands for model mismatch (shape, material, lighting), not sensor noise; its default
  puts the built-in mug at a few degrees of azimuth spread when its handle is in view;
- by default the scene is lit by a fixed FD lighting, ambient plus a key light well off the optical
  axis (the same for every sample, so labels are comparable): a pure headlight darkens every
  silhouette and so hides camouflage.
"""

from __future__ import annotations

import logging
import math
import warnings
from typing import Any, Literal

import numpy as np

from kosnet.errors import GeometryError, field_error
from kosnet.geometry.se3 import exp_se3, validate_pose
from kosnet.uncertainty.errors import NoInformationWarning, UncertaintyError

__all__ = [
    "DEFAULT_PIXEL_SIGMA",
    "DEFAULT_STEP_RAD",
    "DEFAULT_STEP_M",
    "DEFAULT_SSAA",
    "DEFAULT_GRID_PX",
    "FD_AMBIENT",
    "FD_KEY_DIRECTION",
    "FD_KEY_INTENSITY",
    "fd_lights",
    "fd_scene",
    "grid_block",
    "perturbed_poses",
    "image_jacobian",
    "pose_information",
    "RENDERS_PER_SAMPLE",
]

_log = logging.getLogger(__name__)

DEFAULT_PIXEL_SIGMA = 1.0
"""Standard deviation of one analysis-grid measurement, in intensity units ([0, 1] images)."""

DEFAULT_STEP_RAD = 0.05
"""Rotation step delta for the three rotation directions, radians (~2.9 deg)."""

DEFAULT_STEP_M = 0.002
"""Translation step delta for the three translation directions, metres."""

DEFAULT_SSAA = 4
"""Supersampling factor of the FD renders (16 samples per pixel)."""

DEFAULT_GRID_PX = 128
"""Longer side of the analysis grid the differences are box-averaged onto (None: full resolution)."""

FD_AMBIENT = 0.35
"""Ambient energy of the default FD lighting."""

FD_KEY_DIRECTION = (0.5, 0.5, 1.0)
"""Direction of travel of the FD key light, camera frame: from the upper left, 35 deg off the axis."""

FD_KEY_INTENSITY = 0.75
"""Intensity of the FD key light (a white Lambert surface facing it reflects 0.75 + ambient)."""

RENDERS_PER_SAMPLE = 12
"""Images rendered per information matrix: T Exp(+-delta e_i) for the six tangent directions."""


def fd_lights() -> tuple[Any, ...]:
    """The default FD lights: one directional key light (see :data:`FD_KEY_DIRECTION`)."""
    from kosnet.render import DirectionalLight

    return (DirectionalLight(direction=FD_KEY_DIRECTION, intensity=FD_KEY_INTENSITY),)


def fd_scene(scene: Any) -> Any:
    """``scene`` with the default FD lighting (objects and background unchanged)."""
    from kosnet.render import Scene

    return Scene(list(scene.objects), background=scene.background, lights=fd_lights(), ambient=FD_AMBIENT)


def _positive(value: Any, name: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise field_error(UncertaintyError, name, "a finite number > 0", value) from None
    if not math.isfinite(v) or v <= 0.0:
        raise field_error(UncertaintyError, name, "a finite number > 0", value)
    return v


def perturbed_poses(cam_from_obj: np.ndarray, step_rad: float, step_m: float) -> np.ndarray:
    """The 12 poses T Exp(+-delta e_i), ordered (+e_0, -e_0, +e_1, -e_1, ..., -e_5).

    Args:
        cam_from_obj: (4, 4) base pose T, metres.
        step_rad: delta for the rotation directions (0, 1, 2), radians.
        step_m: delta for the translation directions (3, 4, 5), metres.

    Returns:
        (12, 4, 4) float64.
    """
    T = validate_pose(cam_from_obj, "cam_from_obj")
    out = np.empty((RENDERS_PER_SAMPLE, 4, 4))
    for i in range(6):
        xi = np.zeros(6)
        xi[i] = step_rad if i < 3 else step_m
        out[2 * i] = T @ exp_se3(xi)
        out[2 * i + 1] = T @ exp_se3(-xi)
    return out


def _check_target(scene: Any, target: Any) -> int:
    n = len(scene.objects)
    if isinstance(target, bool) or not isinstance(target, (int, np.integer)) or not 0 <= int(target) < n:
        raise field_error(UncertaintyError, "target", f"an object index in [0, {n})", target)
    return int(target)


def _outside_view(camera: Any, center_cam: np.ndarray, radius: float) -> bool:
    """True when the sphere lies entirely beyond one side of the view frustum (pixel edges)."""
    x, y, z = center_cam
    W, H = camera.width, camera.height
    planes = (
        (1.0, 0.0, (camera.cx + 0.5) / camera.fx),  # left edge u = -0.5
        (-1.0, 0.0, (W - 0.5 - camera.cx) / camera.fx),  # right edge u = W - 0.5
        (0.0, 1.0, (camera.cy + 0.5) / camera.fy),  # top edge v = -0.5
        (0.0, -1.0, (H - 0.5 - camera.cy) / camera.fy),  # bottom edge v = H - 0.5
    )
    for a, b, c in planes:
        n = np.array([a, b, c])
        if float(n @ center_cam) / float(np.linalg.norm(n)) < -radius:
            return True
    return z + radius <= 0.0


def _block_mean(images: np.ndarray, block: int) -> np.ndarray:
    """Box-average (N, H, W, C) images over block x block cells (the remainder rows/cols are dropped)."""
    if block == 1:
        return images
    n, h, w, c = images.shape
    hb, wb = h // block, w // block
    cut = images[:, : hb * block, : wb * block]
    return cut.reshape(n, hb, block, wb, block, c).mean(axis=(2, 4))


def _target_window(
    renderer: Any, scene: Any, center_cam: np.ndarray, radius: float, block: int
) -> tuple[int, int, int, int] | None:
    """(x0, y0, width, height) of the pixels a sphere can touch, aligned to the grid; None: render all.

    The sphere's image is bounded by its tangent planes through the camera centre: u = fx k + cx with
    k = (x z +- R sqrt(x^2 + z^2 - R^2)) / (z^2 - R^2), and likewise for v.
    """
    from kosnet.render import Renderer

    if not isinstance(renderer, Renderer):
        return None
    if scene.background_image is not None and scene.background_image.shape[:2] != (
        renderer.camera.height,
        renderer.camera.width,
    ):
        return None  # the renderer would resize it; a crop of the resized image is not ours to make
    camera = renderer.camera
    x, y, z = (float(c) for c in center_cam)
    den = z * z - radius * radius
    if den <= 1e-9:
        return None  # the sphere reaches the camera plane: its image is unbounded

    def extent(a: float, f: float, c: float) -> tuple[float, float]:
        s = radius * math.sqrt(max(a * a + den, 0.0))
        return f * (a * z - s) / den + c, f * (a * z + s) / den + c

    u0, u1 = extent(x, camera.fx, camera.cx)
    v0, v1 = extent(y, camera.fy, camera.cy)
    W, H = (camera.width // block) * block, (camera.height // block) * block
    # Pixel i covers [i - 0.5, i + 0.5]; keep one more pixel on each side.
    x0 = max(0, (math.floor(u0 + 0.5) - 1) // block * block)
    y0 = max(0, (math.floor(v0 + 0.5) - 1) // block * block)
    x1 = min(W, -(-(math.floor(u1 + 0.5) + 2) // block) * block)
    y1 = min(H, -(-(math.floor(v1 + 0.5) + 2) // block) * block)
    if x1 <= x0 or y1 <= y0 or (x1 - x0) * (y1 - y0) > 0.6 * W * H:
        return None
    return x0, y0, x1 - x0, y1 - y0


def _cropped(renderer: Any, scene: Any, window: tuple[int, int, int, int]) -> tuple[Any, Any]:
    """A renderer for the window (same pixel grid: principal point shifted) and the scene to draw."""
    from kosnet.render import Renderer, Scene

    x0, y0, w, h = window
    sub = Renderer(renderer.camera.cropped(x0, y0, w, h), ssaa=renderer.ssaa)
    image = scene.background_image
    if image is None:
        return sub, scene
    background = np.ascontiguousarray(image[y0 : y0 + h, x0 : x0 + w])
    return sub, Scene(list(scene.objects), background=background, lights=scene.lights, ambient=scene.ambient)


def grid_block(camera: Any, grid_px: int | None) -> int:
    """The integer box size that maps the camera's image onto about ``grid_px`` on its longer side."""
    if grid_px is None:
        return 1
    if isinstance(grid_px, bool) or not isinstance(grid_px, (int, np.integer)) or grid_px < 1:
        raise field_error(UncertaintyError, "grid_px", "a positive integer or None", grid_px)
    return max(1, round(max(camera.width, camera.height) / int(grid_px)))


def _grid_count_scale(camera: Any, grid_px: int | None) -> float:
    """The information sums over grid cells, and an integer block gives ``max(W, H) // block`` cells
    on the longer side, from about 2/3 to 3/2 of ``grid_px`` (96 at 192 px, 191 at 191 px): scaled by
    (grid_px / cells)^2, the information is that of a grid of exactly ``grid_px`` cells, so that it
    does not depend on the image's resolution (1 at 128 and 256 px). An image smaller than the grid
    is not scaled up: its pixels are all the detail there is (at 64 px the spreads are wider)."""
    if grid_px is None or max(camera.width, camera.height) < int(grid_px):
        return 1.0
    block = grid_block(camera, grid_px)
    cells = max(camera.width // block, camera.height // block)
    return (int(grid_px) / cells) ** 2


def image_jacobian(
    renderer: Any,
    scene: Any,
    target: int = 0,
    *,
    step_rad: float = DEFAULT_STEP_RAD,
    step_m: float = DEFAULT_STEP_M,
    ssaa: int | None = DEFAULT_SSAA,
    lighting: Literal["fd", "scene"] = "fd",
    grid_px: int | None = DEFAULT_GRID_PX,
    crop: bool = True,
) -> np.ndarray:
    """Central-difference image Jacobian of the scene w.r.t. the target's pose tangent.

    Args:
        renderer: a :class:`kosnet.render.Renderer` (its camera is the image's camera).
        scene: the :class:`kosnet.render.Scene`, all poses in the renderer's camera frame.
        target: index into ``scene.objects`` of the object that moves.
        step_rad, step_m: central-difference steps for rotation (rad) and translation (m), > 0.
        ssaa: supersampling factor of the renders (None: the renderer's own).
        lighting: ``"fd"`` renders with :func:`fd_lights` and :data:`FD_AMBIENT`; ``"scene"`` keeps the
            scene's lights.
        grid_px: longer side of the analysis grid (None: full resolution), see module notes.
        crop: render only the window that the target's bounding sphere can reach (through a
            cropped camera with the same pixel grid); pixels outside it cannot change, so the result
            is the same, for a fraction of the fill cost. Used with a :class:`kosnet.render.Renderer`
            and a flat background or one of the camera's size.

    Returns:
        (h, w, 3, 6) float32, d intensity / d xi_i on the analysis grid (h = H // block, ...), per radian
        for i < 3 and per metre for i >= 3. All zero when the target is outside the image (a
        :class:`NoInformationWarning` is issued).

    Raises:
        UncertaintyError: bad target, step or grid; GeometryError: the target is behind the camera;
        RenderError / PoseError from the renderer.
    """
    J, _ = _jacobian(renderer, scene, target, step_rad, step_m, ssaa, lighting, grid_px, crop, stacklevel=3)
    return J


def _jacobian(
    renderer: Any,
    scene: Any,
    target: Any,
    step_rad: Any,
    step_m: Any,
    ssaa: int | None,
    lighting: str,
    grid_px: int | None,
    crop: bool,
    *,
    stacklevel: int,
) -> tuple[np.ndarray, bool]:
    """:func:`image_jacobian`, and whether the target was found outside the image (and warned about)."""
    t = _check_target(scene, target)
    step_rad = _positive(step_rad, "step_rad")
    step_m = _positive(step_m, "step_m")
    if lighting not in ("fd", "scene"):
        raise field_error(UncertaintyError, "lighting", '"fd" or "scene"', lighting)
    camera = renderer.camera
    block = grid_block(camera, grid_px)
    field = f"scene.objects[{t}].cam_from_obj"
    T = validate_pose(scene.objects[t].cam_from_obj, field)
    if T[2, 3] <= 0.0:
        raise GeometryError(
            f"{field}: the target is behind the camera (t_z = {T[2, 3]:.6g} m <= 0)", field=field
        )
    h, w = camera.height // block, camera.width // block
    vertices = np.asarray(scene.objects[t].mesh.vertices, dtype=np.float64)
    radius = float(np.max(np.linalg.norm(vertices, axis=1)))
    # Rotations about O leave the bounding sphere around O in place; translations move it by step_m.
    reach = radius + 2.0 * step_m
    if _outside_view(camera, T[:3, 3], reach):
        warnings.warn(
            f"pose_information: target {t} is entirely outside the image; its information is zero",
            NoInformationWarning,
            stacklevel=stacklevel + 1,
        )
        return np.zeros((h, w, 3, 6), dtype=np.float32), True
    if lighting == "fd":
        scene = fd_scene(scene)
    poses = perturbed_poses(T, step_rad, step_m)
    window = _target_window(renderer, scene, T[:3, 3], reach, block) if crop else None
    if window is None:
        images = renderer.render_rgb_batch(scene, t, poses, ssaa=ssaa)
        images = _block_mean(images, block)
    else:
        x0, y0, ww, hh = window
        sub_renderer, sub_scene = _cropped(renderer, scene, window)
        try:
            sub = _block_mean(sub_renderer.render_rgb_batch(sub_scene, t, poses, ssaa=ssaa), block)
        finally:
            sub_renderer.release()
        # Outside the window nothing moves: the plus and minus images agree there exactly.
        images = np.zeros((len(poses), h, w, 3), dtype=np.float32)
        images[:, y0 // block : (y0 + hh) // block, x0 // block : (x0 + ww) // block] = sub
    plus, minus = images[0::2], images[1::2]
    steps = np.array([step_rad] * 3 + [step_m] * 3, dtype=np.float32)
    J = (plus - minus) / (2.0 * steps[:, None, None, None])
    return np.ascontiguousarray(np.moveaxis(J, 0, -1)), False


def pose_information(
    renderer: Any,
    scene: Any,
    target: int = 0,
    *,
    pixel_sigma: float = DEFAULT_PIXEL_SIGMA,
    step_rad: float = DEFAULT_STEP_RAD,
    step_m: float = DEFAULT_STEP_M,
    ssaa: int | None = DEFAULT_SSAA,
    lighting: Literal["fd", "scene"] = "fd",
    grid_px: int | None = DEFAULT_GRID_PX,
    crop: bool = True,
) -> np.ndarray:
    """The raw finite-difference information of the target's pose, Lambda = J^T J / pixel_sigma^2.

    Renders the whole scene 12 times (one batch) with only the target moved to T Exp(+-delta e_i),
    T = ``scene.objects[target].cam_from_obj``, and takes central differences over every pixel and
    channel of the float [0, 1] images (see :func:`image_jacobian` and the module notes).

    Args:
        renderer: a :class:`kosnet.render.Renderer`; 128 x 128 is the reference size of the defaults.
        scene: the :class:`kosnet.render.Scene`.
        target: index into ``scene.objects``.
        pixel_sigma: std of one analysis-grid measurement in intensity units, > 0 (a model-mismatch
            scale, not sensor noise; default :data:`DEFAULT_PIXEL_SIGMA`).
        step_rad: rotation step, radians, > 0 (default :data:`DEFAULT_STEP_RAD`).
        step_m: translation step, metres, > 0 (default :data:`DEFAULT_STEP_M`).
        ssaa: supersampling factor of the renders (None: the renderer's).
        lighting: ``"fd"`` (default lighting for finite differences) or ``"scene"``.
        grid_px: longer side of the analysis grid, or None for full resolution.
        crop: render only the target's window (same result, faster), see :func:`image_jacobian`.

    Returns:
        (6, 6) float64, symmetric positive semi-definite, in the [omega, v] right-perturbation tangent
        of ``cam_from_obj`` (GTSAM order): rad^-2, rad^-1 m^-1 and m^-2 blocks. Zero, with a
        :class:`NoInformationWarning`, when the target is outside the image or nothing changes.

    Raises:
        UncertaintyError: ``target`` out of range, a step or ``pixel_sigma`` not > 0;
        GeometryError: the target is behind the camera.

    Example:
        >>> from kosnet.render import Renderer, Scene, SceneObject
        >>> from kosnet.uncertainty import orbit_pose, reference_camera, pose_information
        >>> from kosnet.objects import load_object
        >>> cam = reference_camera()
        >>> scene = Scene([SceneObject(load_object("mug"), orbit_pose(0.5, 0.4, 0.5))], background=(0.5,) * 3)
        >>> pose_information(Renderer(cam), scene).shape
        (6, 6)
    """
    sigma = _positive(pixel_sigma, "pixel_sigma")
    J, outside = _jacobian(
        renderer, scene, target, step_rad, step_m, ssaa, lighting, grid_px, crop, stacklevel=2
    )
    flat = J.reshape(-1, 6).astype(np.float64)
    L = flat.T @ flat / (sigma * sigma)
    L = 0.5 * (L + L.T) * _grid_count_scale(renderer.camera, grid_px)
    if not outside and not np.any(flat):
        warnings.warn(
            f"pose_information: no pixel changes when target {target} moves (it is fully hidden or "
            "invisible); its information is zero",
            NoInformationWarning,
            stacklevel=2,
        )
    _log.debug("pose_information: target %s, diagonal %s", target, np.diag(L))
    return L
