"""Pure geometry: SE(3) in GTSAM's conventions, camera intrinsics, the KOS representation, angle bins.

No I/O and nothing heavy: numpy and scipy only.
"""

from kosnet.geometry.bins import (
    AZIMUTH_BINS,
    ELEVATION_BINS,
    INPLANE_BINS,
    AngleBins,
    LogDensity,
    circular_bins,
    elevation_bins,
    gaussian_histogram,
)
from kosnet.geometry.camera import CameraIntrinsics
from kosnet.geometry.kos import KOS_ROWS, KOSParams, kos_from_pose, kos_jacobian, pose_from_kos
from kosnet.geometry.se3 import (
    adjoint,
    exp_se3,
    inverse,
    local,
    log_se3,
    make_pose,
    retract,
    validate_pose,
)

__all__ = [
    "AZIMUTH_BINS",
    "ELEVATION_BINS",
    "INPLANE_BINS",
    "AngleBins",
    "CameraIntrinsics",
    "KOSParams",
    "KOS_ROWS",
    "LogDensity",
    "adjoint",
    "circular_bins",
    "elevation_bins",
    "exp_se3",
    "gaussian_histogram",
    "inverse",
    "kos_from_pose",
    "kos_jacobian",
    "local",
    "log_se3",
    "make_pose",
    "pose_from_kos",
    "retract",
    "validate_pose",
]
