"""GTSAM fusion of KOSNet detections: multi-view fusion and tracking (DESIGN sections 1, 6, 9).

Torch-, moderngl- and rerun-free: it depends on ``kosnet.geometry``, ``kosnet.objects`` and
``kosnet.schema`` only (``fusion.rerun_viz`` is the one module that imports rerun, on use).
"""

from fusion.likelihood import Calibration
from fusion.multiview import FusionConfig, fuse
from fusion.tracking import Tracker, TrackerConfig

__all__ = ["Calibration", "FusionConfig", "Tracker", "TrackerConfig", "fuse"]
