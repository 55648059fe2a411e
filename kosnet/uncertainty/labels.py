"""Angle spreads for training labels: finite differences (``"fd"``) or the constant ``"spike"`` (paper IV-D).

Both modes return the dict of :func:`~kosnet.uncertainty.angle_stds` (radians, ``raw`` included), so
the data generator can switch with one argument (``kosnet render --uncertainty fd|spike``).
The belief-volume targets floor every spread at half a bin (2.5 deg); that happens in the target code.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from kosnet.errors import field_error
from kosnet.geometry.camera import CameraIntrinsics
from kosnet.uncertainty.angles import (
    ANGLE_NAMES,
    STD_CAPS_RAD,
    PosePrior,
    angle_stds,
    apply_singularity_caps,
    pose_covariance,
)
from kosnet.uncertainty.errors import UncertaintyError

__all__ = [
    "SPIKE_STD_RAD",
    "UNCERTAINTY_MODES",
    "spike_stds",
    "label_stds",
    "UncertaintyLabel",
    "uncertainty_label",
]

SPIKE_STD_RAD = math.radians(3.0)
"""The constant spread of spike mode: 3 deg (paper IV-D)."""

UNCERTAINTY_MODES = ("fd", "spike")
"""The label modes: finite-difference information, or the constant spike."""


def spike_stds(
    obj: Any = None, cam_from_obj: np.ndarray | None = None, *, std_rad: float = SPIKE_STD_RAD
) -> dict[str, Any]:
    """Spike-mode spreads: ``std_rad`` (3 deg) for every angle, with declared symmetry made exact.

    An object with a continuous symmetry about z has no azimuth and no inplane_x (its x axis is
    arbitrary), so those get the uniform cap, as in FD mode; ``raw`` keeps the constant. With
    ``cam_from_obj`` given, an angle that is undefined at that pose (azimuth at the poles...) also gets
    the cap.

    Returns:
        the :func:`~kosnet.uncertainty.angle_stds` dict (radians).
    """
    try:
        s = float(std_rad)
    except (TypeError, ValueError):
        raise field_error(UncertaintyError, "std_rad", "a finite number > 0", std_rad) from None
    if not math.isfinite(s) or s <= 0.0:
        raise field_error(UncertaintyError, "std_rad", "a finite number > 0", std_rad)
    raw = {name: s for name in ANGLE_NAMES}
    sym = dict(raw)
    symmetry = getattr(obj, "symmetry", None)
    if symmetry is not None and symmetry.is_continuous_z:
        sym["azimuth"] = STD_CAPS_RAD["azimuth"]
        sym["inplane_x"] = STD_CAPS_RAD["inplane_x"]
    if cam_from_obj is not None:
        raw = apply_singularity_caps(raw, cam_from_obj)
        sym = apply_singularity_caps(sym, cam_from_obj)
    return {**sym, "raw": raw}


def label_stds(
    mode: str,
    cam_from_obj: np.ndarray,
    camera: CameraIntrinsics,
    obj: Any,
    *,
    information: np.ndarray | None = None,
    prior: PosePrior | np.ndarray | None = None,
    spike_std_rad: float = SPIKE_STD_RAD,
) -> dict[str, Any]:
    """The angle spreads of one training label, in either mode.

    Args:
        mode: ``"fd"`` (needs ``information`` from :func:`~kosnet.uncertainty.pose_information`) or
            ``"spike"`` (constant ``spike_std_rad``; ``information`` is ignored).
        cam_from_obj: (4, 4) ground-truth pose, metres.
        camera: intrinsics of the image.
        obj: the :class:`~kosnet.objects.ObjectModel`.
        information: (6, 6) raw FD information ([omega, v], GTSAM order).
        prior: FD mode only: the weak prior (None: :data:`~kosnet.uncertainty.DEFAULT_PRIOR`).
        spike_std_rad: spike mode's constant, radians.

    Returns:
        ``{"azimuth", "elevation", "inplane_x", "inplane_z", "raw"}`` (radians).

    Raises:
        UncertaintyError: unknown mode, or ``"fd"`` without ``information``.
    """
    if mode not in UNCERTAINTY_MODES:
        raise field_error(UncertaintyError, "mode", f"one of {UNCERTAINTY_MODES}", mode)
    if mode == "spike":
        return spike_stds(obj, cam_from_obj, std_rad=spike_std_rad)
    if information is None:
        raise field_error(UncertaintyError, "information", "a 6x6 matrix in 'fd' mode", None)
    return angle_stds(information, cam_from_obj, camera, obj, prior=prior)


@dataclass(frozen=True)
class UncertaintyLabel:
    """Everything a dataset stores about one object's uncertainty.

    Attributes:
        mode: ``"fd"`` or ``"spike"``.
        information: (6, 6) raw FD information ([omega, v]); None in spike mode.
        covariance: (6, 6) pose covariance with symmetry applied, ``pose_covariance``; None in spike mode.
        angle_stds: the :func:`label_stds` dict (radians).
    """

    mode: str
    information: np.ndarray | None
    covariance: np.ndarray | None
    angle_stds: dict[str, Any]

    def to_json(self) -> dict[str, Any]:
        """Plain JSON (lists and floats), e.g. for ``scene_kos.json``."""
        return {
            "mode": self.mode,
            "information": None if self.information is None else np.asarray(self.information).tolist(),
            "covariance": None if self.covariance is None else np.asarray(self.covariance).tolist(),
            "angle_stds": {
                **{k: float(self.angle_stds[k]) for k in ANGLE_NAMES},
                "raw": {k: float(self.angle_stds["raw"][k]) for k in ANGLE_NAMES},
            },
        }


def uncertainty_label(
    mode: str,
    renderer: Any,
    scene: Any,
    target: int = 0,
    *,
    obj: Any = None,
    prior: PosePrior | np.ndarray | None = None,
    spike_std_rad: float = SPIKE_STD_RAD,
    **fd_options: Any,
) -> UncertaintyLabel:
    """One object's label in one image: renders the FD information in ``"fd"`` mode, nothing in spike mode.

    Args:
        mode: ``"fd"`` or ``"spike"``.
        renderer: the FD :class:`kosnet.render.Renderer` (e.g. at :func:`~kosnet.uncertainty.fd_camera`
            size; its camera is the one the angles are computed with).
        scene: the :class:`kosnet.render.Scene` of the image.
        target: index of the object in ``scene.objects``.
        obj: its :class:`~kosnet.objects.ObjectModel`; None: ``scene.objects[target].model``.
        prior, spike_std_rad: see :func:`label_stds`.
        **fd_options: keyword arguments of :func:`~kosnet.uncertainty.pose_information`.
    """
    from kosnet.uncertainty.information import pose_information

    if mode not in UNCERTAINTY_MODES:
        raise field_error(UncertaintyError, "mode", f"one of {UNCERTAINTY_MODES}", mode)
    if (
        isinstance(target, bool)
        or not isinstance(target, (int, np.integer))
        or not 0 <= target < len(scene.objects)
    ):
        raise field_error(UncertaintyError, "target", f"an object index in [0, {len(scene.objects)})", target)
    model = scene.objects[target].model if obj is None else obj
    pose = scene.objects[target].cam_from_obj
    if mode == "spike":
        return UncertaintyLabel("spike", None, None, spike_stds(model, pose, std_rad=spike_std_rad))
    L = pose_information(renderer, scene, target, **fd_options)
    stds = angle_stds(L, pose, renderer.camera, model, prior=prior)
    return UncertaintyLabel("fd", L, pose_covariance(L, model, prior=prior), stds)
