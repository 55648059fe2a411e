"""Belief maps -> detections with distributions -> poses (KOSNet), and cuboid keypoints + PnP (DOPE)."""

from kosnet.decode.kos import (
    DecodeConfig,
    decode_kosnet,
    gaussian_pose,
    histogram_mean_std,
    map_pose,
    to_original_camera,
)
from kosnet.decode.refine import EdgeRefineConfig, refine_distance
from kosnet.decode.zoom import ZoomConfig, pool_detections

__all__ = [
    "DecodeConfig",
    "decode_kosnet",
    "gaussian_pose",
    "histogram_mean_std",
    "map_pose",
    "to_original_camera",
    "ZoomConfig",
    "pool_detections",
    "EdgeRefineConfig",
    "refine_distance",
]
