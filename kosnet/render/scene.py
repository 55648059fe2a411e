"""What to draw: objects with poses and materials, lights, and a background (no GL here).

Frames and units: poses are 4x4 ``cam_from_obj`` (OpenCV camera frame, metres); light directions and
positions are in the camera frame; colours are linear RGB floats in [0, 1]; images are HxWx3 uint8 RGB
with row 0 at the top. Arrays handed to these classes are copied once into read-only arrays (unless
they already are read-only and own their memory), so that GPU caches keyed by identity stay valid.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from kosnet.errors import RenderError, field_error
from kosnet.geometry.se3 import validate_pose

__all__ = [
    "Material",
    "DirectionalLight",
    "PointLight",
    "SceneObject",
    "Scene",
    "DEFAULT_COLOR",
    "MAX_LIGHTS",
]

DEFAULT_COLOR = (0.7, 0.7, 0.7)
MAX_LIGHTS = 8
_TEXTURE_MAPPINGS = ("triplanar", "uv")


# --------------------------------------------------------------------------------------------- checks
def _color(value: Any, name: str) -> tuple[float, float, float]:
    try:
        c = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise field_error(RenderError, name, "an (r, g, b) colour with floats in [0, 1]", value) from None
    if c.shape != (3,) or not np.all(np.isfinite(c)) or np.any(c < 0.0) or np.any(c > 1.0):
        raise field_error(RenderError, name, "an (r, g, b) colour with floats in [0, 1]", value)
    return (float(c[0]), float(c[1]), float(c[2]))


def _unit_float(value: Any, name: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise field_error(RenderError, name, "a float in [0, 1]", value) from None
    if not (0.0 <= v <= 1.0):
        raise field_error(RenderError, name, "a float in [0, 1]", value)
    return v


def _nonneg_float(value: Any, name: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise field_error(RenderError, name, "a finite float >= 0", value) from None
    if not math.isfinite(v) or v < 0.0:
        raise field_error(RenderError, name, "a finite float >= 0", value)
    return v


def _vec3(value: Any, name: str, *, nonzero: bool) -> tuple[float, float, float]:
    try:
        v = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise field_error(RenderError, name, "3 finite floats", value) from None
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise field_error(RenderError, name, "3 finite floats", value)
    if nonzero and float(np.linalg.norm(v)) < 1e-12:
        raise field_error(RenderError, name, "a non-zero vector", value)
    return (float(v[0]), float(v[1]), float(v[2]))


def _image(value: Any, name: str) -> np.ndarray:
    """A read-only, C-contiguous HxWx3 uint8 array (copied unless it already is one)."""
    if not isinstance(value, np.ndarray):
        raise field_error(RenderError, name, "an HxWx3 uint8 image", type(value).__name__)
    if value.dtype != np.uint8:
        raise field_error(RenderError, name, "an HxWx3 uint8 image", f"dtype {value.dtype}")
    if value.ndim != 3 or value.shape[2] != 3 or value.shape[0] < 1 or value.shape[1] < 1:
        raise field_error(RenderError, name, "an HxWx3 uint8 image", f"shape {value.shape}")
    if value.flags.writeable or not value.flags.owndata or not value.flags.c_contiguous:
        value = np.array(value, dtype=np.uint8, order="C", copy=True)
        value.setflags(write=False)
    return value


def _validate_pose(value: Any, name: str) -> np.ndarray:
    """The project's rigid-pose check, as a C-contiguous float64 4x4 (raises PoseError naming ``name``)."""
    return np.ascontiguousarray(validate_pose(value, name), dtype=np.float64)


def _mesh_of(model: Any, name: str) -> Any:
    import trimesh

    mesh = model if isinstance(model, trimesh.Trimesh) else getattr(model, "mesh", None)
    if not isinstance(mesh, trimesh.Trimesh):
        raise field_error(
            RenderError, name, "a trimesh.Trimesh or an object with .mesh", type(model).__name__
        )
    if len(mesh.faces) == 0 or len(mesh.vertices) == 0:
        raise field_error(RenderError, name, "a mesh with at least one triangle", "an empty mesh")
    # One NaN vertex would make the bounding sphere NaN, and with it the depth range of the whole scene.
    vertices = np.asarray(mesh.vertices)
    finite = np.isfinite(vertices).all(axis=1)
    if not finite.all():
        bad = int(np.flatnonzero(~finite)[0])
        raise field_error(
            RenderError,
            name,
            "a mesh with finite vertex coordinates",
            f"{int((~finite).sum())} vertex(es) with NaN or inf, the first {bad}: {vertices[bad].tolist()}",
        )
    return mesh


# ------------------------------------------------------------------------------------------ materials
@dataclass(frozen=True, eq=False)
class Material:
    """Surface appearance: Lambert diffuse plus a GGX (Cook-Torrance) specular lobe.

    Args:
        color: albedo (r, g, b) in [0, 1]; None: the object's colour (see :class:`SceneObject`).
        texture: optional albedo texture, HxWx3 uint8 RGB (row 0 at the top), multiplied by ``color``.
        mapping: ``"triplanar"`` (object-frame projection, needs no UVs) or ``"uv"`` (the mesh's
            ``visual.uv``, OBJ convention: v = 0 at the image's bottom row).
        texture_scale_m: triplanar only, the object-frame size in metres of one texture repeat.
        roughness: GGX roughness in [0, 1] (alpha = roughness^2).
        metallic: in [0, 1]; metals have no diffuse term and a coloured specular.
        specular: dielectric reflectance in [0, 1]; F0 = 0.08 * specular (0.5 gives F0 = 0.04).
    """

    color: tuple[float, float, float] | None = None
    texture: np.ndarray | None = None
    mapping: str = "triplanar"
    texture_scale_m: float = 0.1
    roughness: float = 0.5
    metallic: float = 0.0
    specular: float = 0.5

    def __post_init__(self) -> None:
        if self.color is not None:
            object.__setattr__(self, "color", _color(self.color, "material.color"))
        if self.texture is not None:
            object.__setattr__(self, "texture", _image(self.texture, "material.texture"))
        if self.mapping not in _TEXTURE_MAPPINGS:
            raise field_error(RenderError, "material.mapping", f"one of {_TEXTURE_MAPPINGS}", self.mapping)
        scale = _nonneg_float(self.texture_scale_m, "material.texture_scale_m")
        if scale <= 0.0:
            raise field_error(RenderError, "material.texture_scale_m", "a float > 0", self.texture_scale_m)
        object.__setattr__(self, "texture_scale_m", scale)
        for name in ("roughness", "metallic", "specular"):
            object.__setattr__(self, name, _unit_float(getattr(self, name), f"material.{name}"))


# ---------------------------------------------------------------------------------------------- lights
@dataclass(frozen=True)
class DirectionalLight:
    """A light at infinity.

    Args:
        direction: the direction the light travels, camera frame (normalised here); (0, 0, 1) shines
            along the optical axis, like a head lamp; (1, 0, 0) comes from the left of the image.
        color: (r, g, b) in [0, 1].
        intensity: >= 0; a white Lambert surface facing the light reflects ``intensity`` (times colour).
    """

    direction: tuple[float, float, float] = (0.0, 0.0, 1.0)
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    intensity: float = 1.0

    def __post_init__(self) -> None:
        d = np.asarray(_vec3(self.direction, "light.direction", nonzero=True))
        d = d / np.linalg.norm(d)
        object.__setattr__(self, "direction", (float(d[0]), float(d[1]), float(d[2])))
        object.__setattr__(self, "color", _color(self.color, "light.color"))
        object.__setattr__(self, "intensity", _nonneg_float(self.intensity, "light.intensity"))


@dataclass(frozen=True)
class PointLight:
    """A point light with inverse-square falloff.

    Args:
        position: camera frame, metres.
        color: (r, g, b) in [0, 1].
        intensity: >= 0, the reflected level of a white Lambert surface facing the light at 1 m.
    """

    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    intensity: float = 1.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "position", _vec3(self.position, "light.position", nonzero=False))
        object.__setattr__(self, "color", _color(self.color, "light.color"))
        object.__setattr__(self, "intensity", _nonneg_float(self.intensity, "light.intensity"))


Light = DirectionalLight | PointLight


def default_lights() -> tuple[Light, ...]:
    """One white key light from above and behind the camera."""
    return (DirectionalLight(direction=(-0.3, 0.6, 1.0), intensity=0.8),)


# --------------------------------------------------------------------------------------------- objects
@dataclass(frozen=True, eq=False)
class SceneObject:
    """One rigid object to draw.

    Args:
        model: an ``ObjectModel`` (anything with a ``.mesh`` trimesh in metres, object frame, and
            optionally ``.color``) or a ``trimesh.Trimesh``.
        cam_from_obj: 4x4 rigid transform, p_cam = cam_from_obj @ p_obj (metres).
        color: albedo (r, g, b) in [0, 1]. None: the material's colour, else ``model.color``, else
            (0.7, 0.7, 0.7); white when there is a texture and no colour anywhere.
        material: :class:`Material`; None: the default material.
        texture: albedo texture HxWx3 uint8, overriding ``material.texture``.

    Raises:
        RenderError: bad model, colour or texture; PoseError: ``cam_from_obj`` not a finite rigid transform.
    """

    model: Any
    cam_from_obj: np.ndarray
    color: tuple[float, float, float] | None = None
    material: Material | None = None
    texture: np.ndarray | None = None

    def __post_init__(self) -> None:
        mesh = _mesh_of(self.model, "scene_object.model")
        T = _validate_pose(self.cam_from_obj, "scene_object.cam_from_obj")
        T.setflags(write=False)
        object.__setattr__(self, "cam_from_obj", T)
        material = self.material if self.material is not None else Material()
        if not isinstance(material, Material):
            raise field_error(RenderError, "scene_object.material", "a kosnet.render.Material", material)
        object.__setattr__(self, "material", material)
        if self.color is not None:
            object.__setattr__(self, "color", _color(self.color, "scene_object.color"))
        if self.texture is not None:
            object.__setattr__(self, "texture", _image(self.texture, "scene_object.texture"))
        texture = self.texture if self.texture is not None else material.texture
        if texture is not None and material.mapping == "uv":
            uv = getattr(getattr(mesh, "visual", None), "uv", None)
            if uv is None or len(uv) != len(mesh.vertices):
                raise field_error(
                    RenderError, "scene_object.material.mapping", "a mesh with visual.uv for 'uv'", "no UVs"
                )
        if self.color is not None:
            albedo = self.color
        elif material.color is not None:
            albedo = material.color
        elif texture is not None:
            albedo = (1.0, 1.0, 1.0)
        elif getattr(self.model, "color", None) is not None:
            albedo = _color(self.model.color, "scene_object.model.color")
        else:
            albedo = DEFAULT_COLOR
        object.__setattr__(self, "_mesh", mesh)
        object.__setattr__(self, "_texture", texture)
        object.__setattr__(self, "_albedo", albedo)

    @property
    def mesh(self) -> Any:
        """The trimesh that is drawn."""
        return self._mesh  # type: ignore[attr-defined]

    @property
    def albedo_texture(self) -> np.ndarray | None:
        """The texture that is drawn: ``texture``, else ``material.texture`` (or None)."""
        return self._texture  # type: ignore[attr-defined]

    @property
    def albedo(self) -> tuple[float, float, float]:
        """The albedo colour that is drawn (times the texture where there is one): ``color``, else the
        material's, else white under a texture, else ``model.color``, else (0.7, 0.7, 0.7)."""
        return self._albedo  # type: ignore[attr-defined]


# ----------------------------------------------------------------------------------------------- scene
@dataclass(frozen=True, eq=False)
class Scene:
    """Objects, lights and a background, all in one camera's frame.

    Args:
        objects: the :class:`SceneObject` list; ``RenderResult.instance`` indexes it.
        background: a flat (r, g, b) colour in [0, 1], or an HxWx3 uint8 RGB image (resized to the
            camera's size with area interpolation when its size differs).
        lights: directional and point lights (at most 8), camera frame. None: :func:`default_lights`.
        ambient: ambient energy, a float or an (r, g, b) triple, each >= 0 (albedo times ambient).

    Raises:
        RenderError naming the field (``scene.background``, ``scene.lights[2]``, ``scene.ambient``);
        objects check themselves when built (``scene_object.color``, ``scene_object.cam_from_obj``).
    """

    objects: Sequence[SceneObject] = ()
    background: Any = (0.0, 0.0, 0.0)
    lights: Sequence[Light] | None = None
    ambient: Any = 0.3
    _background_image: np.ndarray | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        objs = tuple(self.objects)
        for i, obj in enumerate(objs):
            # A SceneObject validated itself when it was built (its errors name "scene_object.*").
            if not isinstance(obj, SceneObject):
                raise field_error(RenderError, f"scene.objects[{i}]", "a SceneObject", type(obj).__name__)
        object.__setattr__(self, "objects", objs)
        bg = self.background
        if isinstance(bg, np.ndarray) and bg.ndim != 1:
            object.__setattr__(self, "_background_image", _image(bg, "scene.background"))
            object.__setattr__(self, "background", self._background_image)
        else:
            object.__setattr__(self, "background", _color(bg, "scene.background"))
        lights = default_lights() if self.lights is None else tuple(self.lights)
        if len(lights) > MAX_LIGHTS:
            raise field_error(RenderError, "scene.lights", f"at most {MAX_LIGHTS} lights", len(lights))
        for i, light in enumerate(lights):
            if not isinstance(light, (DirectionalLight, PointLight)):
                raise field_error(
                    RenderError,
                    f"scene.lights[{i}]",
                    "a DirectionalLight or PointLight",
                    type(light).__name__,
                )
        object.__setattr__(self, "lights", lights)
        amb = self.ambient
        if np.ndim(amb) == 0:
            a = _nonneg_float(amb, "scene.ambient")
            amb3 = (a, a, a)
        else:
            amb3 = _vec3(amb, "scene.ambient", nonzero=False)
            if min(amb3) < 0.0:
                raise field_error(RenderError, "scene.ambient", "values >= 0", amb)
        object.__setattr__(self, "ambient", amb3)

    @property
    def background_image(self) -> np.ndarray | None:
        """The background image (read-only HxWx3 uint8), or None for a flat colour."""
        return self._background_image

    def with_pose(self, index: int, cam_from_obj: np.ndarray) -> Scene:
        """A copy with object ``index`` moved to ``cam_from_obj`` (everything else shared)."""
        objs = list(self.objects)
        o = objs[index]
        objs[index] = SceneObject(
            o.model, cam_from_obj, color=o.color, material=o.material, texture=o.texture
        )
        return Scene(objs, background=self.background, lights=self.lights, ambient=self.ambient)
