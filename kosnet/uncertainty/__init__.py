"""Finite-difference uncertainty (paper III-C): pose information from renders, angle spreads, labels.

``pose_information`` renders the scene with the target perturbed along the six GTSAM tangent
directions and returns Lambda = J^T J / pixel_sigma^2; ``angle_stds`` maps Lambda to the standard
deviations of the KOS angles; ``label_stds`` gives the training-label spreads in ``"fd"`` or
``"spike"`` mode. See ``docs/uncertainty.md``. Importing this package does not import moderngl.
"""

from kosnet.uncertainty.angles import (
    ANGLE_NAMES,
    CIRCULAR_STD_CAP_RAD,
    DEFAULT_PRIOR,
    ELEVATION_STD_CAP_RAD,
    STD_CAPS_RAD,
    PosePrior,
    angle_stds,
    angle_stds_from_covariance,
    pose_covariance,
    remove_symmetric_directions,
    symmetry_generators,
    validate_information,
)
from kosnet.uncertainty.errors import NoInformationWarning, UncertaintyError
from kosnet.uncertainty.information import (
    DEFAULT_GRID_PX,
    DEFAULT_PIXEL_SIGMA,
    DEFAULT_SSAA,
    DEFAULT_STEP_M,
    DEFAULT_STEP_RAD,
    FD_AMBIENT,
    FD_KEY_DIRECTION,
    FD_KEY_INTENSITY,
    RENDERS_PER_SAMPLE,
    fd_lights,
    fd_scene,
    image_jacobian,
    perturbed_poses,
    pose_information,
)
from kosnet.uncertainty.labels import (
    SPIKE_STD_RAD,
    UNCERTAINTY_MODES,
    UncertaintyLabel,
    label_stds,
    spike_stds,
    uncertainty_label,
)
from kosnet.uncertainty.scenes import fd_camera, orbit_pose, reference_camera

__all__ = [
    "ANGLE_NAMES",
    "CIRCULAR_STD_CAP_RAD",
    "DEFAULT_GRID_PX",
    "DEFAULT_PIXEL_SIGMA",
    "DEFAULT_PRIOR",
    "DEFAULT_SSAA",
    "DEFAULT_STEP_M",
    "DEFAULT_STEP_RAD",
    "ELEVATION_STD_CAP_RAD",
    "FD_AMBIENT",
    "FD_KEY_DIRECTION",
    "FD_KEY_INTENSITY",
    "NoInformationWarning",
    "PosePrior",
    "RENDERS_PER_SAMPLE",
    "SPIKE_STD_RAD",
    "STD_CAPS_RAD",
    "UNCERTAINTY_MODES",
    "UncertaintyError",
    "UncertaintyLabel",
    "angle_stds",
    "angle_stds_from_covariance",
    "fd_camera",
    "fd_lights",
    "fd_scene",
    "image_jacobian",
    "label_stds",
    "orbit_pose",
    "perturbed_poses",
    "pose_covariance",
    "pose_information",
    "reference_camera",
    "remove_symmetric_directions",
    "spike_stds",
    "symmetry_generators",
    "uncertainty_label",
    "validate_information",
]
