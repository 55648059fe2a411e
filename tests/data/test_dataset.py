"""The torch Dataset: team-contracts shapes, letterboxing with K adjusted, deterministic samples."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import torch

from kosnet.data.dataset import BopKosDataset, letterbox
from kosnet.data.targets import to_output_cells
from kosnet.errors import DataError
from kosnet.geometry import CameraIntrinsics, kos_from_pose
from tests.data.helpers import write_fake_dataset


@pytest.fixture(scope="module")
def dataset_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("bop")
    truth = write_fake_dataset(root, scenes=2, images=2, size=(96, 64))
    return root, truth


@pytest.mark.parametrize(
    "arch,K",
    [("kosnet-kp2", 2), ("kosnet-kp7", 7), ("dope", 9)],
)
def test_shapes_match_team_contracts(dataset_root, arch, K):
    root, _ = dataset_root
    ds = BopKosDataset(root, arch=arch, input_size=(64, 48), uncertainty="fd")
    assert len(ds) == 4 and ds.objects == ("mug", "plate")
    s = ds[0]
    n, h, w = 2, 6, 8
    assert s["image"].shape == (3, 48, 64) and s["image"].dtype == torch.float32
    assert 0.0 <= float(s["image"].min()) and float(s["image"].max()) <= 1.0
    if arch == "dope":
        expected = {"beliefs": n * 9, "affinities": n * 16}
    else:
        expected = {
            "keypoints": n * K,
            "links": n * 2 * (K - 1),
            "circle": n,
            "elevation": n * 36,
            "azimuth": n * 72,
            "inplane_x": n * 72,
        }
    assert set(s) == {"image", "weight", *expected}
    for key, c in expected.items():
        assert s[key].shape == (c, h, w) and s[key].dtype == torch.float32, key
    assert s["weight"].shape == () and float(s["weight"]) == 1.0
    batch = torch.utils.data.default_collate([ds[0], ds[1]])
    assert batch["image"].shape == (2, 3, 48, 64)


def test_letterbox_and_channel_blocks(dataset_root):
    root, truth = dataset_root
    ds = BopKosDataset(
        root, objects=["plate", "mug"], input_size=(64, 64), uncertainty="spike", augment=False
    )
    assert ds.obj_ids == (2, 1)
    for index in range(len(ds)):
        rec = ds.record(index)
        cam = ds.input_camera(index)
        assert (cam.width, cam.height) == (64, 64)
        s = ds[index]
        for block, obj in enumerate((truth["models"][1], truth["models"][0])):
            T = truth["poses"][(rec.scene_id, rec.im_id)][1 - block]
            kos = kos_from_pose(T, cam, obj)
            centre = s["keypoints"][2 * block].numpy()
            i, j = np.unravel_index(np.argmax(centre), centre.shape)
            c = to_output_cells(kos.center_px, 8)
            assert abs(j - c[0]) <= 0.5 + 1e-9 and abs(i - c[1]) <= 0.5 + 1e-9
    # 96 x 64 into 64 x 64: scaled by 2/3, padded 10 rows top and bottom; the padding stays black.
    img = ds[0]["image"]
    assert float(img[:, :10].abs().max()) == 0.0 and float(img[:, 54:].abs().max()) == 0.0


def test_letterbox_matches_scaled_camera():
    cam = CameraIntrinsics(50.0, 50.0, 47.5, 31.5, 96, 64)
    img = np.zeros((64, 96, 3), np.uint8)
    img[31:33, 47:49] = 255  # a blob around the principal point (47.5, 31.5)
    out, new = letterbox(img, cam, (48, 48))
    ys, xs = np.nonzero(out[..., 0])
    w = out[ys, xs, 0].astype(float)
    np.testing.assert_allclose(
        [np.sum(xs * w) / w.sum(), np.sum(ys * w) / w.sum()], [new.cx, new.cy], atol=0.05
    )
    assert new.fx == pytest.approx(25.0) and new.cy == pytest.approx((31.5 + 0.5) * 0.5 - 0.5 + 8)


def test_deterministic_per_seed_epoch_index(dataset_root):
    root, _ = dataset_root
    a = BopKosDataset(root, input_size=(64, 48), uncertainty="fd", seed=3)
    b = BopKosDataset(root, input_size=(64, 48), uncertainty="fd", seed=3)
    b[1]  # touching other samples first changes nothing
    torch.testing.assert_close(a[2]["image"], b[2]["image"], rtol=0, atol=0)
    a.set_epoch(1)
    assert not torch.equal(a[2]["image"], b[2]["image"])
    b.set_epoch(1)
    torch.testing.assert_close(a[2]["image"], b[2]["image"], rtol=0, atol=0)
    torch.testing.assert_close(a[2]["azimuth"], b[2]["azimuth"], rtol=0, atol=0)


def test_fd_needs_labels(tmp_path):
    write_fake_dataset(tmp_path, scenes=1, images=1, labels=False)
    with pytest.raises(DataError, match="scene_kos.json.*uncertainty='spike'"):
        BopKosDataset(tmp_path, input_size=(64, 48), uncertainty="fd")
    ds = BopKosDataset(tmp_path, input_size=(64, 48), uncertainty="spike")
    assert ds[0]["azimuth"].shape == (144, 6, 8)
    with pytest.raises(ValueError, match="multiples of the stride"):
        BopKosDataset(tmp_path, input_size=(60, 48), uncertainty="spike")


def test_import_kosnet_data_is_light():
    code = (
        "import kosnet.data, kosnet.data.bop, kosnet.data.targets, kosnet.data.augment, sys;"
        "print(','.join(m for m in ('torch', 'moderngl') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


def test_zoom_augmentation_crops_about_an_instance_and_labels_in_the_crop_camera(dataset_root):
    from kosnet.data.augment import AugmentConfig

    root, truth = dataset_root
    plain = AugmentConfig(blur_p=0.0, noise_p=0.0, channel_swap_p=0.0)
    zoomed = AugmentConfig(blur_p=0.0, noise_p=0.0, channel_swap_p=0.0, zoom_p=1.0, zoom_range=(1.5, 2.0))
    a = BopKosDataset(root, input_size=(64, 48), uncertainty="fd", augment=plain, seed=2)
    b = BopKosDataset(root, input_size=(64, 48), uncertainty="fd", augment=zoomed, seed=2)
    for index in range(len(a)):
        cam_a, cam_b = a.input_view(index)[1], b.input_view(index)[1]
        assert cam_b.fx / cam_a.fx == pytest.approx(cam_b.fy / cam_a.fy)
        assert 1.5 <= cam_b.fx / cam_a.fx <= 2.0
        rec = b.record(index)
        s = b[index]
        for block, obj in enumerate(truth["models"]):
            T = truth["poses"][(rec.scene_id, rec.im_id)][block]
            kos = kos_from_pose(T, cam_b, obj)
            c = to_output_cells(kos.center_px, 8)
            if not (0 <= c[0] <= 7 and 0 <= c[1] <= 5):
                continue  # the crop cut this instance's centre off
            centre = s["keypoints"][2 * block].numpy()
            i, j = np.unravel_index(np.argmax(centre), centre.shape)
            assert abs(j - c[0]) <= 0.5 + 1e-9 and abs(i - c[1]) <= 0.5 + 1e-9
    # Reproducible per (seed, epoch, index), and different in the next epoch.
    b2 = BopKosDataset(root, input_size=(64, 48), uncertainty="fd", augment=zoomed, seed=2)
    torch.testing.assert_close(b[1]["image"], b2[1]["image"], rtol=0, atol=0)
    b2.set_epoch(1)
    assert b2.input_view(1)[1] != b.input_view(1)[1]
    # Without the zoom the samples are the letterboxed ones, as before the zoom existed.
    again = BopKosDataset(root, input_size=(64, 48), augment=plain)
    torch.testing.assert_close(a[1]["image"], again[1]["image"])


def test_bad_zoom_settings_name_the_field():
    from kosnet.data.augment import AugmentConfig
    from kosnet.errors import KosnetError

    for kwargs, field in (
        ({"zoom_p": 2.0}, "augment.zoom_p"),
        ({"zoom_range": (0.5, 2.0)}, "augment.zoom_range"),
        ({"zoom_range": "big"}, "augment.zoom_range"),
        ({"zoom_jitter": 0.9}, "augment.zoom_jitter"),
    ):
        with pytest.raises(KosnetError) as err:
            AugmentConfig(**kwargs)
        assert err.value.field == field


@pytest.mark.parametrize("arch", ["kosnet-kp2", "kosnet-kp7"])
def test_flip_augmentation_mirrors_image_and_every_target(dataset_root, arch):
    """The flipped sample's targets are the plain sample's, mirrored: maps flipped along the width, the
    links' x components negated, KP7's +x and -x crossings swapped, azimuth bin k on n/2 - 1 - k and
    in-plane-x bin k on n - 1 - k (the decoder's ``mirror_histograms``, derived independently)."""
    from kosnet.data.augment import AugmentConfig

    root, _ = dataset_root
    plain = AugmentConfig(blur_p=0.0, noise_p=0.0, channel_swap_p=0.0)
    flip = AugmentConfig(blur_p=0.0, noise_p=0.0, channel_swap_p=0.0, flip_p=1.0)
    a = BopKosDataset(root, arch=arch, input_size=(64, 48), uncertainty="fd", augment=plain)
    b = BopKosDataset(root, arch=arch, input_size=(64, 48), uncertainty="fd", augment=flip)
    K = 7 if arch == "kosnet-kp7" else 2
    perm = [0, 1, 3, 2, 4, 5, 6][:K]  # the keypoint each flipped keypoint was
    for index in range(len(a)):
        assert b.flipped(index) and not a.flipped(index)
        sa, sb = a[index], b[index]
        torch.testing.assert_close(sb["image"], sa["image"].flip(-1), rtol=0, atol=0)
        assert b.input_view(index)[1] == a.input_view(index)[1].mirrored()
        for key in ("circle", "elevation"):
            torch.testing.assert_close(sb[key], sa[key].flip(-1), atol=1e-5, rtol=0)
        n_az = sa["azimuth"].shape[0] // 2
        n_ip = sa["inplane_x"].shape[0] // 2
        bins = {"azimuth": (n_az // 2 - 1 - np.arange(n_az)) % n_az, "inplane_x": n_ip - 1 - np.arange(n_ip)}
        for block in range(2):
            kp = slice(block * K, (block + 1) * K)
            expected = sa["keypoints"][kp][perm].flip(-1)
            torch.testing.assert_close(sb["keypoints"][kp], expected, atol=1e-5, rtol=0)
            n = 2 * (K - 1)
            la = sa["links"][block * n : (block + 1) * n].reshape(K - 1, 2, *sa["links"].shape[1:])
            lb = sb["links"][block * n : (block + 1) * n].reshape(K - 1, 2, *sb["links"].shape[1:])
            la = la[[p - 1 for p in perm[1:]]].flip(-1)
            torch.testing.assert_close(lb[:, 0], -la[:, 0], atol=1e-5, rtol=0)
            torch.testing.assert_close(lb[:, 1], la[:, 1], atol=1e-5, rtol=0)
            for key, mirror in bins.items():
                m = len(mirror)
                va, vb = sa[key][block * m : (block + 1) * m], sb[key][block * m : (block + 1) * m]
                torch.testing.assert_close(vb, va[mirror].flip(-1), atol=1e-5, rtol=0)
        assert float(sa["azimuth"].sum()) > 0  # the comparison above is not of empty maps


def test_flip_augmentation_skips_images_with_an_unmirrored_object(dataset_root):
    from kosnet.data.augment import AugmentConfig
    from kosnet.errors import KosnetError

    root, _ = dataset_root
    half = AugmentConfig(blur_p=0.0, noise_p=0.0, channel_swap_p=0.0, flip_p=0.5)
    ds = BopKosDataset(root, input_size=(64, 48), uncertainty="fd", augment=half, seed=1)
    draws = [[ds.flipped(i) for i in range(len(ds))] for ds.epoch in range(12)]
    assert 0 < sum(map(sum, draws)) < 12 * len(ds)  # drawn, about half the time
    ds.epoch = 0
    # as if it were not its own mirror image (the cached property's slot; the model is frozen)
    ds.bop.models[ds.obj_ids[0]].__dict__["mirror_symmetric_x"] = False
    assert not any(ds.flipped(i) for i in range(len(ds)))
    with pytest.raises(KosnetError) as err:
        AugmentConfig(flip_p=1.5)
    assert err.value.field == "augment.flip_p"
