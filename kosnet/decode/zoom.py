"""Zoomed second looks: crop around a detection, run the network again, pool what it saw.

A crop that scales the image by s about a detection's centre is a camera of its own,
K_crop = A K with A = [[s_x, 0, t_x], [0, s_y, t_y]] (pixels of the original image to pixels of the
crop, OpenCV's pixel-centre convention; :func:`kosnet.data.crop.zoom_crop` makes the crop). It sees
the same rays as the original camera, so the KOS angles (the viewpoint and the in-plane angles, which
depend only on the viewing ray and the rotation) are the same quantities in both: histograms from the
crop pool bin by bin with those of the original look, and pixels map back through A^-1.

At the training resolution of the ``small`` networks (128x128, output stride 8) a mug 0.7 m away has a
bounding circle of about 2 output cells; a look magnified 1.4-1.8 times gives the angle and circle heads
more cells to work with (docs/decoding.md has the measurements). Pooling: centres and north points are
averaged, radii by their median (in log: for two looks, their geometric mean), so that one look that
misread the radius cannot drag the others with it, histograms by the mean of the normalised
histograms (a linear opinion pool: it never makes a histogram sharper than its sharpest look, so
calibration survives), and covariances by their mean (the looks see the same pixels, so their errors
are not independent and the mean is not divided by the number of looks).

Mirrored looks (``ZoomConfig.mirror``): for an object that is its own mirror image in its x = 0 plane
(``ObjectModel.mirror_symmetric_x``; all the built-ins), the image flipped left to right is an image of
the same object, in the camera :meth:`~kosnet.geometry.camera.CameraIntrinsics.mirrored`. With the
camera mirror F = diag(-1, 1, 1) and the object's S = diag(-1, 1, 1), the pose seen there is
R' = F R S, t' = F t, so the viewpoint is v' = S v (azimuth' = 180 deg - azimuth, the elevation
unchanged) and the in-plane x direction is a' = -F a (inplane_x' = -inplane_x): the histograms map back
by a permutation of their bins (:func:`mirror_histograms`), the pixels through u -> W - 1 - u
(:func:`image_mirror`). The network's errors on the mirror image are partly its own, so the pool gains.

Rolled looks (``ZoomConfig.rolls``): a crop turned about the detection is the view of a camera rolled
about its optical axis, X' = Rz X (:func:`kosnet.data.crop.zoom_crop` ``roll_deg``). The viewpoint
v = -R^T r is the same in both frames (R' = Rz R, r' = Rz r), so the azimuth and elevation histograms
pool as they are; R_ray(Rz r) = Rz R_ray(r) Rz^T gives R_v' = Rz R_v, so inplane_x' = inplane_x + roll,
and for a roll that is a multiple of the bin width the in-plane histogram maps back by a shift of its
bins (:func:`roll_histograms`); the pixels map back through the crop's affine map. Rolls are not
combined with the mirror: each rolled look is of the image itself.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from kosnet.errors import KosnetError, check_real, field_error
from kosnet.schema import Detection

__all__ = [
    "ZoomConfig",
    "parse_zoom",
    "crop_to_original",
    "pool_detections",
    "north_majority",
    "look_scales",
    "image_mirror",
    "mirror_histograms",
    "roll_histograms",
]


def _float_tuple(field: str, values: Any, expected: str) -> tuple[float, ...]:
    """``values`` as a tuple of floats (each checked by the caller); a string or a scalar is refused."""
    try:
        if isinstance(values, (str, bytes)):
            raise TypeError
        return tuple(float(v) for v in values)
    except (TypeError, ValueError):
        raise field_error(KosnetError, field, expected, values) from None


@dataclass(frozen=True)
class ZoomConfig:
    """Second looks at each KOSNet detection (off by default: ``zooms=()``).

    Attributes:
        zooms: magnifications of the extra looks, relative to the network input (1.4: the object appears
            1.4 times larger than in the letterboxed image). Each is > 1.
        max_radius_px: a look magnifies a detection's bounding circle to at most this radius, in
            network-input pixels (beyond the sizes seen in training the network reads radii short).
        min_gain: a look whose magnification would come out below this (a detection already near
            ``max_radius_px``) is skipped.
        gate_cells: a detection in the crop is the same object when its centre lies within this many
            output cells of the crop's centre, or half its radius, whichever is larger.
        hist_power: the pooled angle histograms are raised to this power and renormalised (> 0; 1:
            the plain linear pool). The linear pool is broader than its sharpest look wherever the
            looks disagree; a power above 1, fitted for the lowest azimuth NLL on validation data
            (``examples/fit_decode.py``), takes that back. Detections without looks are unchanged.
        mirror: also look at the image flipped left to right, at the first look's scale and at each of
            ``zooms``, for objects that are mirror-symmetric (module docstring); this doubles the looks.
        rolls: camera rolls, in degrees, of further looks at the first look's scale and at each of
            ``zooms`` (module docstring): each a nonzero multiple of the in-plane bin width (5 degrees
            for the shipped networks) in (-180, 180). ``(-15, 15)`` triples the unmirrored looks.
    """

    zooms: tuple[float, ...] = ()
    max_radius_px: float = 40.0
    min_gain: float = 1.05
    gate_cells: float = 1.0
    hist_power: float = 1.0
    mirror: bool = False
    rolls: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        zooms = _float_tuple("zoom.zooms", self.zooms, "a list of magnifications > 1")
        for k, z in enumerate(zooms):
            if not math.isfinite(z) or z <= 1.0 or z > 8.0:
                raise field_error(KosnetError, f"zoom.zooms[{k}]", "a magnification in (1, 8]", z)
        object.__setattr__(self, "zooms", zooms)
        for name, lo in (("max_radius_px", 1.0), ("min_gain", 1.0), ("gate_cells", 0.0)):
            value = check_real(KosnetError, f"zoom.{name}", getattr(self, name), at_least=lo)
            object.__setattr__(self, name, value)
        power = check_real(KosnetError, "zoom.hist_power", self.hist_power, above=0)
        object.__setattr__(self, "hist_power", power)
        if not isinstance(self.mirror, bool):
            raise field_error(KosnetError, "zoom.mirror", "true or false", self.mirror)
        rolls = _float_tuple("zoom.rolls", self.rolls, "a list of angles in degrees")
        for k, r in enumerate(rolls):
            if not math.isfinite(r) or r == 0.0 or abs(r) >= 180.0:
                expected = "a nonzero angle in (-180, 180) degrees"
                raise field_error(KosnetError, f"zoom.rolls[{k}]", expected, r)
        if len(set(rolls)) != len(rolls):
            raise field_error(KosnetError, "zoom.rolls", "distinct angles", list(rolls))
        object.__setattr__(self, "rolls", rolls)

    @property
    def enabled(self) -> bool:
        return bool(self.zooms) or self.mirror or bool(self.rolls)


def parse_zoom(text: str, field: str = "zoom") -> ZoomConfig | None:
    """``"auto"`` -> None (the weights' sidecar setting), ``"off"`` -> no second looks,
    ``"1.4,1.8"`` -> those magnifications (with the other defaults), ``"1.4,1.8,mirror"`` -> those and
    their mirror images (``ZoomConfig.mirror``), ``"mirror"`` -> the mirror image of the first look only,
    ``"1.4,1.8,roll15"`` -> those and looks rolled by -15 and +15 degrees (``ZoomConfig.rolls``; several
    ``rollA`` tokens add each +-A).

    Raises:
        KosnetError: naming ``field`` for anything else.
    """
    value = str(text).strip().lower()
    if value == "auto":
        return None
    if value == "off":
        return ZoomConfig()
    parts = [v.strip() for v in value.split(",")]
    mirror = "mirror" in parts
    expected = "auto, off or magnifications like 1.4,1.8 (and 'mirror', 'roll15')"
    try:
        zooms = tuple(float(v) for v in parts if v != "mirror" and not v.startswith("roll"))
        rolls = sorted({s * float(v[4:]) for v in parts if v.startswith("roll") for s in (-1.0, 1.0)})
    except ValueError:
        raise field_error(KosnetError, field, expected, text) from None
    try:
        return ZoomConfig(zooms=zooms, mirror=mirror, rolls=tuple(rolls))
    except KosnetError as err:
        raise field_error(
            KosnetError, field, "magnifications in (1, 8] and rolls in (0, 180), like 1.4,1.8,roll15", text
        ) from err


def look_scales(radius_input_px: float, config: ZoomConfig) -> list[float]:
    """The magnifications of one detection's extra looks (relative to the network input), capped so that
    its bounding circle (``radius_input_px`` in the network input) stays within ``max_radius_px``;
    looks below ``min_gain`` and repeats are dropped."""
    out: list[float] = []
    cap = config.max_radius_px / max(float(radius_input_px), 1e-6)
    for z in config.zooms:
        s = min(z, cap)
        if s >= config.min_gain and all(abs(s - t) > 1e-3 for t in out):
            out.append(s)
    return out


def crop_to_original(det: Detection, A: np.ndarray) -> Detection:
    """A detection in a crop's camera, mapped back to the image that ``A`` (from
    :func:`kosnet.data.crop.zoom_crop`) cropped.

    Pixels map through A^-1 and covariances by its linear part; the radius divides by the mean scale.
    The pose (the same in both cameras: they share their rays) is dropped; pool, then recompute it.
    """
    A = np.asarray(A, dtype=np.float64)
    L_inv = np.linalg.inv(A[:, :2])
    s = math.sqrt(abs(float(np.linalg.det(A[:, :2]))))

    def px(p: np.ndarray | None) -> np.ndarray | None:
        return None if p is None else L_inv @ (np.asarray(p, dtype=np.float64) - A[:, 2])

    def cov(c: np.ndarray | None) -> np.ndarray | None:
        return None if c is None else L_inv @ np.asarray(c, dtype=np.float64) @ L_inv.T

    return replace(
        det,
        center_px=px(det.center_px),
        center_cov_px2=cov(det.center_cov_px2),
        north_px=px(det.north_px),
        north_cov_px2=cov(det.north_cov_px2),
        radius_px=det.radius_px / s,
        radius_std_px=det.radius_std_px / s,
        cam_from_object=None,
        pose_covariance=None,
    )


def image_mirror(width: int) -> np.ndarray:
    """(2, 3) map from an image's pixels to those of the image flipped left to right: u -> W - 1 - u."""
    return np.array([[-1.0, 0.0, float(width) - 1.0], [0.0, 1.0, 0.0]])


def mirror_histograms(det: Detection) -> Detection:
    """``det``'s angle histograms as the mirror image sees them (module docstring); its own inverse.

    With the bins centred at (k + 1/2) 360/n degrees, 180 deg - azimuth falls on bin n/2 - 1 - k and
    -inplane_x on bin n - 1 - k, exactly. The elevation histogram is unchanged.

    Raises:
        KosnetError: an odd number of azimuth bins (no bin-to-bin mirror).
    """
    az = np.asarray(det.azimuth_hist)
    ip = np.asarray(det.inplane_x_hist)
    n_az, n_ip = az.size, ip.size
    if n_az % 2:
        raise field_error(KosnetError, "azimuth_hist", "an even number of bins to mirror", n_az)
    return replace(
        det,
        azimuth_hist=az[(n_az // 2 - 1 - np.arange(n_az)) % n_az].copy(),
        inplane_x_hist=ip[n_ip - 1 - np.arange(n_ip)].copy(),
    )


def roll_histograms(det: Detection, roll_deg: float) -> Detection:
    """``det``'s angle histograms, read in a camera rolled by ``roll_deg``
    (:func:`kosnet.data.crop.zoom_crop`), as the unrolled camera sees them: the in-plane histogram's
    bins shifted back by the roll (module docstring), the azimuth and elevation unchanged.

    Raises:
        KosnetError: a roll that is not a whole number of in-plane bins.
    """
    ip = np.asarray(det.inplane_x_hist)
    width = 360.0 / ip.size
    shift = round(float(roll_deg) / width)
    if abs(shift * width - float(roll_deg)) > 1e-9:
        # Name the roll as it is written (``--zoom ...,roll7`` looks at -7 and +7; whether it fits the
        # bins does not depend on the sign), not as the -7 that happens to be looked at first.
        size = abs(float(roll_deg))
        magnitude = str(int(size)) if size.is_integer() else repr(size)
        raise KosnetError(
            f"zoom.rolls: expected rolls that are multiples of the {width:g}-degree in-plane bin, "
            f"found roll{magnitude} (a turn of {magnitude} degrees)",
            field="zoom.rolls",
        )
    return replace(det, inplane_x_hist=np.roll(ip, -shift).copy())


def _pool_hist(hists: Sequence[np.ndarray], field: str, power: float = 1.0) -> np.ndarray:
    sizes = {h.size for h in hists}
    if len(sizes) != 1:
        raise field_error(KosnetError, field, "histograms of one size in every look", sorted(sizes))
    pooled = np.mean([h / max(float(h.sum()), 1e-300) for h in hists], axis=0)
    if power == 1.0:
        return pooled
    sharp = np.power(np.clip(pooled, 0.0, None), power)
    return sharp / max(float(sharp.sum()), 1e-300)


def north_majority(looks: Sequence[Detection]) -> list[Detection]:
    """The looks whose north points lie on the same end of the object's axis as most of them.

    Each look's arm, north minus its own centre, points along the axis as that look sees it. Looks
    that took the other end for the north (a mug from the side is nearly the same upside down) have
    arms in the opposite direction, and the plain mean of two opposite arms lands near the centre: a
    short arm, which the decoder reads as a view along the axis (elevation near 90 degrees), wrong
    for both. So the arms are split by the sign of their projection on the principal direction of
    all of them (the axis line in the image), and the side with more looks is kept; on a tie the side
    of the first look. Looks without a north point are not counted. The looks come back in their order.
    """
    looks = list(looks)
    if len(looks) < 2:
        return looks
    arms = np.array([np.asarray(d.north_px, dtype=np.float64) - np.asarray(d.center_px) for d in looks])
    _, vectors = np.linalg.eigh(arms.T @ arms)
    side = arms @ vectors[:, -1] >= 0.0
    n_pos = int(side.sum())
    keep = side if (n_pos > len(looks) - n_pos or (2 * n_pos == len(looks) and side[0])) else ~side
    return [d for d, k in zip(looks, keep, strict=True) if k]


def pool_detections(looks: Sequence[Detection], hist_power: float = 1.0) -> Detection:
    """One detection from several looks at the same object, all in the same camera (module docstring).

    ``hist_power`` (``ZoomConfig.hist_power``) sharpens the pooled histograms: each is raised to it and
    renormalised.

    The first look's object and score are kept; the pose is dropped (recompute it from the pooled
    quantities). A north point is pooled from the looks that saw one and that agree with most of them
    on which end of the axis it is (:func:`north_majority`): the pooled centre plus their mean arm.

    Raises:
        KosnetError: no looks, or looks at different objects.
    """
    if not looks:
        raise KosnetError("looks: expected at least one detection", field="looks")
    names = {d.object for d in looks}
    if len(names) != 1:
        raise field_error(KosnetError, "looks", "detections of one object", sorted(names))
    base = looks[0]
    center_px = np.mean([d.center_px for d in looks], axis=0)
    norths = north_majority([d for d in looks if d.north_px is not None and d.north_cov_px2 is not None])
    return replace(
        base,
        center_px=center_px,
        center_cov_px2=np.mean([d.center_cov_px2 for d in looks], axis=0),
        radius_px=float(np.exp(np.median([math.log(d.radius_px) for d in looks]))),
        radius_std_px=float(np.mean([d.radius_std_px for d in looks])),
        elevation_hist=_pool_hist([d.elevation_hist for d in looks], "elevation_hist", hist_power),
        azimuth_hist=_pool_hist([d.azimuth_hist for d in looks], "azimuth_hist", hist_power),
        inplane_x_hist=_pool_hist([d.inplane_x_hist for d in looks], "inplane_x_hist", hist_power),
        north_px=center_px + np.mean([d.north_px - d.center_px for d in norths], axis=0) if norths else None,
        north_cov_px2=np.mean([d.north_cov_px2 for d in norths], axis=0) if norths else None,
        cam_from_object=None,
        pose_covariance=None,
    )
