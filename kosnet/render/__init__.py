"""Rendering: moderngl on EGL, geometry exactly consistent with ``cv2.projectPoints``.

Importing this package does not create a GL context; the first :class:`Renderer` does (one per
process, shared). See ``docs/rendering.md``.
"""

from kosnet.render.backgrounds import ImageFolderBackgrounds, fit_image, procedural_background
from kosnet.render.context import context_info, get_context
from kosnet.render.distractors import random_distractor, random_lights, random_material, random_texture
from kosnet.render.projection import depth_range, projection_matrix
from kosnet.render.renderer import Renderer, RenderResult
from kosnet.render.scene import DirectionalLight, Material, PointLight, Scene, SceneObject, default_lights

__all__ = [
    "Renderer",
    "RenderResult",
    "Scene",
    "SceneObject",
    "Material",
    "DirectionalLight",
    "PointLight",
    "default_lights",
    "procedural_background",
    "fit_image",
    "ImageFolderBackgrounds",
    "random_distractor",
    "random_material",
    "random_texture",
    "random_lights",
    "projection_matrix",
    "depth_range",
    "get_context",
    "context_info",
]
