"""Objects: ``ObjectModel``, built-in procedural objects, mesh loading, symmetry."""

from kosnet.objects.model import BUILTIN_OBJECTS, KEYPOINT_NAMES, ObjectModel, load_object
from kosnet.objects.symmetry import CONTINUOUS_Z, NO_SYMMETRY, Symmetry, box_symmetry

__all__ = [
    "BUILTIN_OBJECTS",
    "CONTINUOUS_Z",
    "KEYPOINT_NAMES",
    "NO_SYMMETRY",
    "ObjectModel",
    "Symmetry",
    "box_symmetry",
    "load_object",
]
