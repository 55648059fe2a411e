"""Decoding: oracle round trips through the real training targets, empty images, schema validity."""

import math

import numpy as np
import pytest

from kosnet.data.targets import InstanceTarget, TargetConfig, dope_targets, kosnet_targets
from kosnet.decode import DecodeConfig, decode_kosnet, gaussian_pose, to_original_camera
from kosnet.decode.dope import decode_dope
from kosnet.errors import KosnetError
from kosnet.geometry import CameraIntrinsics, kos_from_pose
from kosnet.geometry.bins import LogDensity, circular_bins, elevation_bins
from kosnet.geometry.se3 import local, rotation_angle
from kosnet.objects import load_object
from kosnet.schema import parse_detections
from tests.helpers import look_at_pose

CAM = CameraIntrinsics(160.0, 160.0, 63.5, 63.5, 128, 128)
OUT_HW = (16, 16)


def mug_pose(azimuth_deg=40.0, elevation_deg=25.0, distance=0.5, roll=0.3, shift=(0.02, -0.01)):
    el, az = math.radians(elevation_deg), math.radians(azimuth_deg)
    v = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    T = look_at_pose(v, distance, roll)
    T[:3, 3] += [shift[0], shift[1], 0.0]
    return T


def oracle_maps(objects_and_poses, keypoints=2, stds=None):
    """Targets rendered from ground truth, stacked object-major like the network's output."""
    maps = {}
    by_object = {}
    for obj, T in objects_and_poses:
        s = stds or {"elevation": math.radians(4), "azimuth": math.radians(4), "inplane_x": math.radians(4)}
        by_object.setdefault(obj.name, (obj, []))[1].append(
            InstanceTarget.from_pose(T, CAM, obj, keypoint_count=keypoints, stds=s)
        )
    for _obj, inst in by_object.values():
        for k, v in kosnet_targets(inst, OUT_HW, keypoints).items():
            maps.setdefault(k, []).append(v)
    return {k: np.concatenate(v) for k, v in maps.items()}, [o for o, _ in by_object.values()]


@pytest.mark.parametrize("keypoints", [2, 7])
@pytest.mark.parametrize("azimuth", [40.0, 200.0, 358.0])
def test_oracle_round_trip_recovers_the_pose(keypoints, azimuth):
    mug = load_object("mug")
    T = mug_pose(azimuth_deg=azimuth)
    maps, objs = oracle_maps([(mug, T)], keypoints)
    dets = decode_kosnet(maps, objs, CAM)
    assert len(dets) == 1
    d = dets[0]
    truth = kos_from_pose(T, CAM, mug)
    stride = 8
    assert np.linalg.norm(d.center_px - truth.center_px) < 0.5 * stride
    assert abs(d.radius_px - truth.radius_px) < 0.5 * stride
    assert d.north_px is not None
    assert np.linalg.norm(d.north_px - truth.north_px) < 0.5 * stride
    # Pose within the bin (5 deg) and stride resolution.
    assert math.degrees(rotation_angle(d.cam_from_object[:3, :3], T[:3, :3])) < 7.5
    assert np.linalg.norm(d.cam_from_object[:3, 3] - T[:3, 3]) < 0.05
    parse_detections({"schema": "kos-detections/1", "camera": CAM.to_json(), "detections": [d.to_json()]})


def test_gaussian_pose_covariance_covers_the_error():
    mug = load_object("mug")
    rng = np.random.default_rng(0)
    nees = []
    for _ in range(20):
        T = mug_pose(
            azimuth_deg=rng.uniform(0, 360), elevation_deg=rng.uniform(-10, 50), roll=rng.uniform(0, 6)
        )
        maps, objs = oracle_maps([(mug, T)])
        dets = decode_kosnet(maps, objs, CAM)
        assert len(dets) == 1
        err = local(dets[0].cam_from_object, T)
        nees.append(float(err @ np.linalg.solve(dets[0].pose_covariance, err)))
    # Errors come from discretisation, which the decoded spreads must cover (not overconfident).
    assert np.median(nees) < 20.0


def test_two_instances_of_two_objects():
    mug, plate = load_object("mug"), load_object("plate")
    poses = [
        (mug, mug_pose(shift=(-0.12, -0.1), distance=0.9)),
        (mug, mug_pose(azimuth_deg=120, shift=(0.12, 0.1), distance=0.9)),
        (plate, mug_pose(azimuth_deg=10, elevation_deg=60, shift=(0.13, -0.12), distance=1.0)),
    ]
    maps, objs = oracle_maps(poses)
    dets = decode_kosnet(maps, objs, CAM)
    assert sorted(d.object for d in dets) == ["mug", "mug", "plate"]
    # Each instance is decoded at its own pose: matched by centre, within the bin and stride resolution
    # (the plate's rotation about its axis is free, so its axis is compared).
    for obj, T in poses:
        d = min(dets, key=lambda d: np.linalg.norm(d.cam_from_object[:3, 3] - T[:3, 3]))
        assert d.object == obj.name
        assert np.linalg.norm(d.cam_from_object[:3, 3] - T[:3, 3]) < 0.05
        if obj.name == "plate":
            axis_cos = d.cam_from_object[:3, 2] @ T[:3, 2]
            assert math.degrees(math.acos(min(1.0, axis_cos))) < 7.5
        else:
            assert math.degrees(rotation_angle(d.cam_from_object[:3, :3], T[:3, :3])) < 7.5


def test_empty_image_gives_no_detections():
    zeros = {
        "keypoints": np.zeros((2, *OUT_HW)),
        "links": np.zeros((2, *OUT_HW)),
        "circle": np.zeros((1, *OUT_HW)),
        "elevation": np.zeros((36, *OUT_HW)),
        "azimuth": np.zeros((72, *OUT_HW)),
        "inplane_x": np.zeros((72, *OUT_HW)),
    }
    assert decode_kosnet(zeros, [load_object("mug")], CAM) == []


def test_symmetric_plate_has_finite_wide_covariance_about_its_axis():
    plate = load_object("plate")
    T = mug_pose(elevation_deg=45)
    flat = {"elevation": math.radians(4), "azimuth": 1e3, "inplane_x": 1e3}
    maps, objs = oracle_maps([(plate, T)], stds=flat)
    (d,) = decode_kosnet(maps, objs, CAM)
    assert np.all(np.isfinite(d.pose_covariance))
    # The axis direction is still known: rotation error modulo yaw is small.
    z_est, z_true = d.cam_from_object[:3, 2], T[:3, 2]
    assert math.degrees(math.acos(np.clip(z_est @ z_true, -1, 1))) < 8.0
    w = np.linalg.eigvalsh(d.pose_covariance[:3, :3])
    assert math.sqrt(w.max()) > 1.0  # yaw about the axis is essentially unconstrained


def test_mapping_back_to_the_original_camera():
    original = CameraIntrinsics(400.0, 400.0, 319.5, 239.5, 640, 480)
    boxed, scale, pad = original.letterboxed(128, 128)
    mug = load_object("mug")
    T = mug_pose()
    truth_orig = kos_from_pose(T, original, mug)
    inst = InstanceTarget.from_pose(
        T, boxed, mug, stds={"elevation": 0.07, "azimuth": 0.07, "inplane_x": 0.07}
    )
    maps = kosnet_targets([inst], OUT_HW)
    (d,) = decode_kosnet(maps, [mug], boxed)
    back = to_original_camera(d, scale, pad, original, mug)
    assert np.linalg.norm(back.center_px - truth_orig.center_px) < 4 / scale
    assert abs(back.radius_px - truth_orig.radius_px) < 0.5 * 8 / scale  # half a cell of the network input
    np.testing.assert_allclose(back.cam_from_object[:3, 3], d.cam_from_object[:3, 3], atol=1e-6)
    T2, C2 = gaussian_pose(back, original, mug)
    assert np.all(np.linalg.eigvalsh(C2) > 0)


def test_dope_oracle_round_trip():
    mug = load_object("mug")
    T = mug_pose()
    inst = InstanceTarget.from_pose(T, CAM, mug, keypoint_count=9)
    maps = dope_targets([inst], OUT_HW, TargetConfig())
    (d,) = decode_dope(maps, [mug], CAM)
    assert np.linalg.norm(d.cam_from_object[:3, 3] - T[:3, 3]) < 0.05
    assert math.degrees(rotation_angle(d.cam_from_object[:3, :3], T[:3, :3])) < 10.0


def test_a_blob_centred_between_cells_is_one_peak():
    from kosnet.decode.peaks import find_peaks

    mug = load_object("mug")
    cam = CameraIntrinsics(154.0, 154.0, 63.5, 63.5, 128, 128)  # O exactly between four cells
    T = np.eye(4)
    T[2, 3] = 0.6
    inst = InstanceTarget.from_pose(T, cam, mug, stds={"elevation": 0.07, "azimuth": 0.07, "inplane_x": 0.07})
    maps = kosnet_targets([inst], OUT_HW)
    peaks = find_peaks(maps["keypoints"][0])
    assert len(peaks) == 1
    assert peaks[0].x == pytest.approx(7.5, abs=1e-6) and peaks[0].y == pytest.approx(7.5, abs=1e-6)
    assert len(decode_kosnet(maps, [mug], cam)) == 1


def _flatten(maps, head):
    """Replace a head's angle volume by the centre belief times a flat histogram (an unlearned angle)."""
    vol = maps[head]
    maps = dict(maps)
    maps[head] = np.repeat(vol.max(axis=0, keepdims=True), vol.shape[0], axis=0)
    return maps


@pytest.mark.parametrize("azimuth", [30.0, 95.0, 250.0])
def test_kp7_handle_keypoint_recovers_an_unlearned_azimuth(azimuth):
    from kosnet.geometry import kos_from_pose

    mug = load_object("mug")
    T = mug_pose(azimuth_deg=azimuth, elevation_deg=20.0)
    maps, objs = oracle_maps([(mug, T)], keypoints=7)
    flat = _flatten(maps, "azimuth")
    (kp7,) = decode_kosnet(flat, objs, CAM, DecodeConfig(use_crossings=True))
    truth = math.degrees(kos_from_pose(T, CAM, mug).azimuth)
    got = math.degrees(LogDensity(kp7.azimuth_hist, circular_bins(72)).peak[0])
    assert abs((got - truth + 180) % 360 - 180) < 6.0, (got, truth)
    assert math.degrees(rotation_angle(kp7.cam_from_object[:3, :3], T[:3, :3])) < 8.0
    # Turned off (the default), the crossings say nothing; nor does KP2 on the same maps.
    (off,) = decode_kosnet(flat, objs, CAM)
    assert np.ptp(off.azimuth_hist) < 1e-6 * off.azimuth_hist.max()
    kp2_maps = dict(flat, keypoints=flat["keypoints"][:2], links=flat["links"][:2])
    (kp2,) = decode_kosnet(kp2_maps, objs, CAM)
    assert np.ptp(kp2.azimuth_hist) < 1e-6 * kp2.azimuth_hist.max()


def test_crossing_temperature_tempers_the_keypoints_likelihood():
    """With a flat network histogram the refined histogram is the crossings' likelihood itself, so a
    temperature t gives its t-th power: log h_t = t log h_1 + const."""
    from kosnet.decode.kos import DecodeConfig

    mug = load_object("mug")
    T = mug_pose(azimuth_deg=95.0, elevation_deg=20.0)
    maps, objs = oracle_maps([(mug, T)], keypoints=7)
    flat = _flatten(maps, "azimuth")
    (full,) = decode_kosnet(flat, objs, CAM, DecodeConfig(use_crossings=True))
    (half,) = decode_kosnet(flat, objs, CAM, DecodeConfig(use_crossings=True, crossing_temperature=0.5))
    log_full, log_half = np.log(full.azimuth_hist), np.log(half.azimuth_hist)
    np.testing.assert_allclose(log_half - log_half.max(), 0.5 * (log_full - log_full.max()), atol=1e-9)
    assert np.argmax(half.azimuth_hist) == np.argmax(full.azimuth_hist)  # the same mode, less sharp
    (one,) = decode_kosnet(flat, objs, CAM, DecodeConfig(use_crossings=True, crossing_temperature=1.0))
    np.testing.assert_allclose(one.azimuth_hist, full.azimuth_hist)


@pytest.mark.parametrize("bad", [0.0, -0.5, 1.5, math.nan, True])
def test_crossing_temperature_must_lie_in_0_1(bad):
    from kosnet.decode.kos import DecodeConfig
    from kosnet.errors import KosnetError

    with pytest.raises(KosnetError) as err:
        DecodeConfig(crossing_temperature=bad)
    assert err.value.field == "decode.crossing_temperature"


def test_kp7_leaves_a_symmetric_objects_azimuth_to_the_network():
    """The plate's +-x, +-y crossings are undefined (free rotation about z): its azimuth is the network's."""
    plate = load_object("plate")
    T = mug_pose(azimuth_deg=60.0, elevation_deg=35.0)
    maps, objs = oracle_maps([(plate, T)], keypoints=7)
    maps["keypoints"][2:6] = np.roll(maps["keypoints"][2:6], 3, axis=2)  # misplaced crossings
    (kp7,) = decode_kosnet(maps, objs, CAM, DecodeConfig(use_crossings=True))
    kp2_maps = dict(maps, keypoints=maps["keypoints"][:2], links=maps["links"][:2])
    (kp2,) = decode_kosnet(kp2_maps, objs, CAM)
    np.testing.assert_allclose(kp7.azimuth_hist, kp2.azimuth_hist, rtol=1e-6)


@pytest.mark.parametrize("elevation", [50.0, 65.0, -45.0])
def test_north_arm_sharpens_a_broad_elevation(elevation):
    """A broad elevation histogram (std 30 deg, right sign): the MAP takes the north point's arm length.

    The arm is f h cos(el) / z, so it measures the elevation well away from 0 (here about 6 deg at 1 sigma
    for a 25-px arm); near el = 0 it says little, and the histogram decides.
    """
    mug = load_object("mug")
    T = mug_pose(azimuth_deg=70.0, elevation_deg=elevation, distance=0.3, shift=(0.01, 0.0))
    stds = {"elevation": math.radians(30), "azimuth": math.radians(4), "inplane_x": math.radians(4)}
    maps, objs = oracle_maps([(mug, T)], keypoints=2, stds=stds)
    # Shift the broad histogram's peak by 12 deg (about 2 bins) from the truth.
    maps["elevation"] = np.roll(maps["elevation"], 2 if elevation < 0 else -2, axis=0)
    (det,) = decode_kosnet(maps, objs, CAM)
    from kosnet.geometry import kos_from_pose

    got = math.degrees(kos_from_pose(det.cam_from_object, CAM, mug).elevation)
    peak = math.degrees(LogDensity(det.elevation_hist, elevation_bins(36)).peak[0])
    assert abs(got - elevation) < 4.0 and abs(got - elevation) < abs(peak - elevation) - 4.0, (got, peak)


def test_radius_of_an_exact_ring_is_unbiased():
    """The ring fit gives an exact target's radius back (the profile peak alone was about 2% short)."""
    from kosnet.geometry import kos_from_pose

    mug = load_object("mug")
    rng = np.random.default_rng(0)
    errors = []
    for _ in range(12):
        T = mug_pose(
            azimuth_deg=rng.uniform(0, 360),
            elevation_deg=rng.uniform(-60, 60),
            distance=rng.uniform(0.3, 0.9),
            shift=tuple(rng.uniform(-0.05, 0.05, 2)),
        )
        maps, objs = oracle_maps([(mug, T)])
        (det,) = decode_kosnet(maps, objs, CAM)
        errors.append(det.radius_px / kos_from_pose(T, CAM, mug).radius_px - 1.0)
    assert np.max(np.abs(errors)) < 1e-3, errors


@pytest.mark.parametrize("width", [1.5, 2.0])
def test_radius_of_a_blurred_ring_is_unbiased(width):
    """A network unsure of the radius blurs its ring; the fit tries wider templates, so no outward bias."""
    from kosnet.geometry import kos_from_pose

    mug = load_object("mug")
    errors = []
    for d in (0.3, 0.45, 0.6):
        T = mug_pose(distance=d)
        inst = InstanceTarget.from_pose(
            T,
            CAM,
            mug,
            keypoint_count=2,
            stds={k: math.radians(4) for k in ("elevation", "azimuth", "inplane_x")},
        )
        maps = kosnet_targets([inst], OUT_HW, 2, TargetConfig(circle_sigma_cells=0.75 * width))
        (det,) = decode_kosnet(maps, [mug], CAM)
        errors.append(det.radius_px / kos_from_pose(T, CAM, mug).radius_px - 1.0)
    assert np.max(np.abs(errors)) < 0.01, errors


def test_radius_scale_multiplies_every_decoded_radius_and_moves_the_depth():
    """DecodeConfig.radius_scale calibrates the circle head: radius and its std scale by k, depth by 1/k."""
    from kosnet.decode.kos import DecodeConfig

    mug = load_object("mug")
    maps, objs = oracle_maps([(mug, mug_pose(distance=0.6))])
    (plain,) = decode_kosnet(maps, objs, CAM)
    (scaled,) = decode_kosnet(maps, objs, CAM, DecodeConfig(radius_scale=0.98))
    assert scaled.radius_px == pytest.approx(0.98 * plain.radius_px, rel=1e-12)
    assert scaled.radius_std_px == pytest.approx(0.98 * plain.radius_std_px, rel=1e-12)
    np.testing.assert_allclose(scaled.center_px, plain.center_px)
    z_plain, z_scaled = plain.cam_from_object[2, 3], scaled.cam_from_object[2, 3]
    assert z_scaled / z_plain == pytest.approx(1 / 0.98, rel=2e-3)


@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf])
def test_radius_scale_must_be_positive_and_finite(bad):
    from kosnet.decode.kos import DecodeConfig
    from kosnet.errors import KosnetError

    with pytest.raises(KosnetError) as err:
        DecodeConfig(radius_scale=bad)
    assert err.value.field == "decode.radius_scale"


def test_two_mugs_two_cells_apart_are_both_detected():
    """Centre peaks two output cells (16 px) apart are two objects, not one blob (nms_cells=1)."""
    mug = load_object("mug")
    poses = [mug_pose(distance=0.8, shift=(-0.02, 0.0)), mug_pose(distance=0.8, shift=(0.06, 0.0))]
    maps, objs = oracle_maps([(mug, T) for T in poses])
    centres = sorted(kos_from_pose(T, CAM, mug).center_px[0] for T in poses)
    np.testing.assert_allclose(centres, [59.5, 75.5], atol=0.1)  # cells 7 and 9 of row 7.5
    assert len(decode_kosnet(maps, objs, CAM, DecodeConfig(nms_cells=2))) == 1  # the old radius merged them
    dets = decode_kosnet(maps, objs, CAM)
    assert len(dets) == 2
    np.testing.assert_allclose(sorted(d.center_px[0] for d in dets), centres, atol=1.0)


def test_decoding_only_some_objects_or_only_the_one_nearest_a_pixel():
    mug, plate = load_object("mug"), load_object("plate")
    poses = [mug_pose(distance=0.8, shift=(-0.06, 0.0)), mug_pose(distance=0.8, shift=(0.06, 0.0))]
    plate_pose = mug_pose(distance=0.9, shift=(0, 0.08))
    maps, objs = oracle_maps([(mug, poses[0]), (mug, poses[1]), (plate, plate_pose)])
    every = decode_kosnet(maps, objs, CAM)
    assert sorted(d.object for d in every) == ["mug", "mug", "plate"]
    mugs = decode_kosnet(maps, objs, CAM, only=("mug",))
    assert [d.object for d in mugs] == ["mug", "mug"]
    for got, want in zip(mugs, [d for d in every if d.object == "mug"], strict=True):
        np.testing.assert_allclose(got.cam_from_object, want.cam_from_object)
    for T in poses:  # the mug nearest each centre, and nothing else
        c = kos_from_pose(T, CAM, mug).center_px
        (near,) = decode_kosnet(maps, objs, CAM, only=("mug",), nearest_px=c + 3.0)
        assert np.linalg.norm(near.center_px - c) < 4.0
        want = min((d for d in mugs), key=lambda d: np.linalg.norm(d.center_px - c))
        np.testing.assert_allclose(near.azimuth_hist, want.azimuth_hist)


def test_refine_azimuth_leaves_out_only_elevations_that_cannot_matter():
    """Pruning elevation bins below ELEVATION_PRUNE of the peak changes the refined histogram by less
    than the documented bound (here: a histogram with a floor, as the decoder makes them)."""
    from kosnet.decode import keypoint_angles as ka

    mug = load_object("mug")
    T = mug_pose(azimuth_deg=95.0, elevation_deg=20.0)
    maps, objs = oracle_maps([(mug, T)], keypoints=7)
    config = DecodeConfig(use_crossings=True, hist_floor=1e-7)
    (pruned,) = decode_kosnet(_flatten(maps, "azimuth"), objs, CAM, config)
    kept = ka.ELEVATION_PRUNE
    try:
        ka.ELEVATION_PRUNE = 0.0
        (full,) = decode_kosnet(_flatten(maps, "azimuth"), objs, CAM, config)
    finally:
        ka.ELEVATION_PRUNE = kept
    h_el = pruned.elevation_hist
    assert (h_el >= kept * h_el.max()).sum() < 12  # most of the 36 elevations were left out
    bound = 36 * kept / ka.OUTLIER_EPS
    np.testing.assert_allclose(pruned.azimuth_hist, full.azimuth_hist, rtol=bound)
    assert not np.array_equal(pruned.azimuth_hist, full.azimuth_hist)  # pruning did change something


def test_a_far_off_principal_point_still_gives_a_valid_pose_covariance():
    # cx 10000 px for a 64 px image (inside the schema's range): the rays are nearly parallel to the
    # image plane, the translation's variances fell to ~1e-13 beside rotation variances ~1, and the
    # detection was refused as "pose_covariance: not positive definite".
    from dataclasses import replace

    from kosnet.geometry import CameraIntrinsics

    mug = load_object("mug")
    maps, objs = oracle_maps([(mug, mug_pose())])
    det = decode_kosnet(maps, objs, CAM)[0]
    far = CameraIntrinsics(CAM.fx, CAM.fy, 10000.0, CAM.cy, CAM.width, CAM.height)
    T, C = gaussian_pose(det, far, mug)
    lam = np.linalg.eigvalsh(C)
    assert lam[0] >= 1e-10 * lam.sum() * (1 - 1e-6)
    checked = replace(det, cam_from_object=T, pose_covariance=C)  # validates
    assert np.allclose(checked.pose_covariance, C)
    _, C_normal = gaussian_pose(det, CAM, mug)
    assert np.linalg.eigvalsh(C_normal)[0] > 1e-10 * np.trace(C_normal)  # the floor leaves these alone


def test_the_dope_detection_keeps_the_pnp_pose_and_its_covariance_is_taken_there():
    from kosnet.decode.predictor import dope_as_detection
    from kosnet.geometry import kos_jacobian

    mug = load_object("mug")
    T = mug_pose(azimuth_deg=70, elevation_deg=25)
    maps = dope_targets([InstanceTarget.from_pose(T, CAM, mug, keypoint_count=9)], OUT_HW, TargetConfig())
    (d,) = decode_dope(maps, [mug], CAM)
    det = dope_as_detection(d, CAM, mug, (36, 72, 72))
    np.testing.assert_allclose(det.cam_from_object, d.cam_from_object, atol=1e-12)  # re-orthonormalised
    # The covariance is the Gaussian one linearised at the PnP pose, (J^T W J + P)^-1 with J the KOS
    # Jacobian there, assembled here from its rows: centre, radius, azimuth, elevation and the north
    # point or in-plane-x (whichever map_pose uses), with the detection's own variances.
    from kosnet.decode.kos import histogram_mean_std, map_pose

    J = kos_jacobian(d.cam_from_object, CAM, mug)
    _, use = map_pose(det, CAM, mug)
    az_std = histogram_mean_std(det.azimuth_hist, True, 0.0, 2 * math.pi)[1]
    el_std = histogram_mean_std(det.elevation_hist, False, -math.pi / 2, math.pi / 2)[1]
    ip_std = histogram_mean_std(det.inplane_x_hist, True, 0.0, 2 * math.pi)[1]
    rows = [(J[0:2], det.center_cov_px2), (J[2:3], [[det.radius_std_px**2]])]
    rows += [(J[3:4], [[az_std**2]]), (J[4:5], [[el_std**2]])]
    rows += [(J[7:9], det.north_cov_px2)] if use == "z" else [(J[5:6], [[ip_std**2]])]
    info = np.diag([math.pi**-2] * 3 + [1.0] * 3)  # gaussian_pose's default weak prior (pi rad, 1 m)
    for Jr, C in rows:
        info += Jr.T @ np.linalg.inv(np.asarray(C, dtype=np.float64)) @ Jr
    np.testing.assert_allclose(det.pose_covariance, np.linalg.inv(info), rtol=1e-6, atol=1e-14)
    T_map, _ = gaussian_pose(det, CAM, mug)
    assert not np.allclose(T_map, d.cam_from_object, atol=1e-9)  # the histograms' MAP is elsewhere


def test_a_bad_dope_map_is_named_not_an_index_or_key_error():
    mug, plate = load_object("mug"), load_object("plate")
    inst = InstanceTarget.from_pose(mug_pose(), CAM, mug, keypoint_count=9)
    maps = dope_targets([inst], OUT_HW, TargetConfig())
    with pytest.raises(KosnetError, match=r"^maps\.beliefs: expected \(C, h, w\) with C = 9 x 2"):
        decode_dope(maps, [mug, plate], CAM)
    with pytest.raises(KosnetError, match=r"^maps\.affinities: expected the head"):
        decode_dope({"beliefs": maps["beliefs"]}, [mug], CAM)
    bad = dict(maps, beliefs=np.where(maps["beliefs"] > 0.5, np.nan, maps["beliefs"]))
    with pytest.raises(KosnetError, match="NaN or infinity"):
        decode_dope(bad, [mug], CAM)


def test_non_finite_maps_of_the_one_object_decoded_are_refused():
    # With ``only``, object 0 is skipped: the plate's own channels must still be checked.
    mug, plate = load_object("mug"), load_object("plate")
    maps, objs = oracle_maps([(mug, mug_pose(shift=(-0.1, 0.0))), (plate, mug_pose(shift=(0.1, 0.0)))])
    assert [o.name for o in objs] == ["mug", "plate"]
    for head in ("keypoints", "circle", "azimuth"):
        bad = {k: v.copy() for k, v in maps.items()}
        c = bad[head].shape[0] // 2
        bad[head][c:] = np.nan  # the plate's half
        with pytest.raises(KosnetError, match=rf"^maps\.{head}: expected finite belief maps"):
            decode_kosnet(bad, objs, CAM, only=("plate",))
        assert len(decode_kosnet(bad, objs, CAM, only=("mug",))) == 1  # the mug's channels are fine


@pytest.mark.parametrize("size", [(641, 481), (1280, 721)])
def test_mapping_back_from_the_letterbox_uses_the_exact_scale_of_each_axis(size):
    # A detection placed at a point's pixel in the letterboxed input maps back to that point's pixel
    # in the original image, to 1e-9 px, when the resize is not a whole fraction.
    W, H = size
    original = CameraIntrinsics(0.9 * W, 0.9 * W, (W - 1) / 2 + 3.3, (H - 1) / 2 - 2.1, W, H)
    boxed, _, pad = original.letterboxed(128, 128)
    mug = load_object("mug")
    T = mug_pose(shift=(0.08, -0.05))
    k_in, k_orig = kos_from_pose(T, boxed, mug), kos_from_pose(T, original, mug)
    (d,) = decode_kosnet(*oracle_maps([(mug, T)]), CAM)  # any detection; its pixels are replaced
    from dataclasses import replace

    d = replace(d, center_px=k_in.center_px, north_px=k_in.north_px, radius_px=k_in.radius_px)
    out = to_original_camera(d, (boxed.fx / original.fx, boxed.fy / original.fy), pad, original)
    np.testing.assert_allclose(out.center_px, k_orig.center_px, atol=1e-9)
    np.testing.assert_allclose(out.north_px, k_orig.north_px, atol=1e-9)
    np.testing.assert_array_equal(out.cam_from_object, d.cam_from_object)  # without obj: pose kept
    assert out.radius_px == pytest.approx(k_orig.radius_px, rel=2e-3)  # the circle is not exactly scaled
