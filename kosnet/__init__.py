"""KOSNet: probabilistic 6D object pose estimation (keypoints, orientation and scale belief maps).

Importing ``kosnet`` is cheap: it loads no torch, moderngl or rerun. Sub-packages are imported on
use: ``kosnet.geometry``, ``kosnet.objects``, ``kosnet.schema``, ``kosnet.render``, ``kosnet.uncertainty``,
``kosnet.data``, ``kosnet.model``, ``kosnet.train``, ``kosnet.decode``, ``kosnet.metrics``.
"""

from kosnet.errors import KosnetError

__version__ = "0.1.0"
__all__ = ["KosnetError", "__version__"]
