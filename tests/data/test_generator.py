"""The synthetic generator: an independent re-read of the files it writes, and the scene randomisation."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh

from kosnet.data.bop import BopDataset, InstanceLabel, SceneImage, write_scene
from kosnet.data.bop_models import write_models
from kosnet.data.dataset import BopKosDataset
from kosnet.data.generator import RENDER_FORMAT, RenderConfig, render_dataset
from kosnet.data.randomize import RandomizationRanges, sample_camera, sample_scene
from kosnet.data.synth import SceneSettings, render_scene_images, silhouette
from kosnet.errors import DataError
from kosnet.geometry import CameraIntrinsics
from kosnet.geometry.se3 import inverse
from kosnet.objects import load_object

W, H = 96, 80


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth")
    config = RenderConfig(
        out=out, objects=("mug", "plate"), scenes=2, images_per_scene=2, resolution=(W, H), seed=5
    )
    summary = render_dataset(config, progress=False)
    assert summary.scenes_rendered == 2 and summary.images_rendered == 4
    return out


def _mat(values, shape):
    return np.asarray(values, dtype=np.float64).reshape(shape)


def test_independent_reread_of_written_files(rendered):
    split = rendered / "train"
    info = json.loads((rendered / "models" / "models_info.json").read_text())
    names = json.loads((rendered / "models" / "objects.json").read_text())
    assert names == {"1": "mug", "2": "plate"}
    assert (
        info["1"]["diameter"] > 100 and "symmetries_continuous" in info["2"]
    )  # millimetres; plate symmetric
    scenes = sorted(p for p in split.iterdir() if p.is_dir())
    assert [p.name for p in scenes] == ["000000", "000001"]
    n_instances = 0
    for scene in scenes:
        cams = json.loads((scene / "scene_camera.json").read_text())
        gts = json.loads((scene / "scene_gt.json").read_text())
        infos = json.loads((scene / "scene_gt_info.json").read_text())
        kos = json.loads((scene / "scene_kos.json").read_text())
        assert list(cams) == list(gts) == list(infos) == list(kos) == ["0", "1"]
        world_from_obj = {}
        for im, gt_list in gts.items():
            K = _mat(cams[im]["cam_K"], (3, 3))
            assert cams[im]["depth_scale"] == 0.1
            cam_from_world = np.eye(4)
            cam_from_world[:3, :3] = _mat(cams[im]["cam_R_w2c"], (3, 3))
            cam_from_world[:3, 3] = _mat(cams[im]["cam_t_w2c"], (3,)) / 1000.0
            rgb = cv2.imread(str(scene / "rgb" / f"{int(im):06d}.png"), cv2.IMREAD_UNCHANGED)
            depth = cv2.imread(str(scene / "depth" / f"{int(im):06d}.png"), cv2.IMREAD_UNCHANGED)
            assert rgb.shape == (H, W, 3) and rgb.dtype == np.uint8 and depth.dtype == np.uint16
            assert len(infos[im]) == len(kos[im]) == len(gt_list) >= 2
            for j, (gt, gi, lab) in enumerate(zip(gt_list, infos[im], kos[im], strict=True)):
                n_instances += 1
                R = _mat(gt["cam_R_m2c"], (3, 3))
                t_mm = _mat(gt["cam_t_m2c"], (3,))
                np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-9)
                assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-9)
                assert 150.0 < np.linalg.norm(t_mm) < 5000.0 and t_mm[2] > 0  # millimetres, in front
                uvw = K @ t_mm
                u, v = uvw[:2] / uvw[2]
                x, y, w, h = gi["bbox_obj"]
                assert x - 0.5 <= u <= x + w - 0.5 and y - 0.5 <= v <= y + h - 0.5, (u, v, gi["bbox_obj"])
                assert 0 <= u < W and 0 <= v < H  # foreground centres are in view
                name = f"{int(im):06d}_{j:06d}.png"
                visib = cv2.imread(str(scene / "mask_visib" / name), cv2.IMREAD_UNCHANGED) > 0
                full = cv2.imread(str(scene / "mask" / name), cv2.IMREAD_UNCHANGED) > 0
                # px_count_all counts the silhouette outside the image too (BOP); the masks are in-image.
                assert int(visib.sum()) == gi["px_count_visib"] and gi["px_count_all"] >= int(full.sum())
                if x >= 1 and y >= 1 and x + w <= W - 1 and y + h <= H - 1:
                    assert gi["px_count_all"] == int(full.sum())
                assert not np.any(visib & ~full)
                assert gi["visib_fract"] == pytest.approx(visib.sum() / max(gi["px_count_all"], 1))
                if visib.any():
                    ys, xs = np.nonzero(visib)
                    assert gi["bbox_visib"] == [
                        xs.min(),
                        ys.min(),
                        xs.max() - xs.min() + 1,
                        ys.max() - ys.min() + 1,
                    ]
                    assert np.all(depth[visib] > 0)
                    # Depth at visible pixels is the object's, within its bounding sphere.
                    radius_mm = info[str(gt["obj_id"])]["diameter"]
                    assert np.all(np.abs(depth[visib] * 0.1 - t_mm[2]) < radius_mm)
                # KOS labels: parallel to scene_gt, the centre is the projection of t.
                assert lab["obj_id"] == gt["obj_id"] and lab["uncertainty"] == "fd"
                np.testing.assert_allclose(lab["kos"]["center_px"], [u, v], atol=1e-9)
                assert lab["kos"]["distance"] == pytest.approx(np.linalg.norm(t_mm) / 1000.0)
                L = _mat(lab["information"], (6, 6))
                np.testing.assert_allclose(L, L.T, rtol=1e-9, atol=1e-9)
                assert np.linalg.eigvalsh(L).min() > -1e-6 * max(1.0, np.abs(L).max())
                stds = lab["angle_stds"]
                assert all(
                    0 < stds[k] < 2 * math.pi for k in ("azimuth", "elevation", "inplane_x", "inplane_z")
                )
                # The scene is static: every camera gives the same world pose of an instance.
                T = np.eye(4)
                T[:3, :3], T[:3, 3] = R, t_mm / 1000.0
                wfo = inverse(cam_from_world) @ T
                if j in world_from_obj:
                    np.testing.assert_allclose(wfo, world_from_obj[j], atol=1e-9)
                world_from_obj[j] = wfo
    assert n_instances >= 8


def test_generated_dataset_feeds_the_reader_and_the_torch_dataset(rendered):
    ds = BopDataset(rendered)
    assert ds.models.names == {1: "mug", 2: "plate"} and ds.models[2].symmetry.is_continuous_z
    rec = ds[0]
    assert rec.instances[0].kos is not None and rec.instances[0].information.shape == (6, 6)
    plate = [i for i in rec.instances if i.name == "plate"][0]
    assert plate.angle_stds["azimuth"] > plate.angle_stds["raw"]["azimuth"] * 0.99  # symmetry applied
    torch_ds = BopKosDataset(rendered, arch="kosnet-kp7", input_size=(64, 64), uncertainty="fd")
    s = torch_ds[1]
    assert s["keypoints"].shape == (14, 8, 8) and s["azimuth"].shape == (144, 8, 8)
    assert float(s["keypoints"].max()) > 0.5


def test_resume_refuses_other_arguments(rendered):
    other = RenderConfig(
        out=rendered, objects=("mug", "plate"), scenes=2, images_per_scene=2, resolution=(W, H), seed=6
    )
    with pytest.raises(DataError, match="kosnet_render.json.*different seed"):
        render_dataset(other, progress=False)
    objs = RenderConfig(
        out=rendered, objects=("mug",), scenes=2, images_per_scene=2, resolution=(W, H), seed=5
    )
    with pytest.raises(DataError, match="objects.json: expected the objects"):
        render_dataset(objs, progress=False)
    same = RenderConfig(
        out=rendered, objects=("mug", "plate"), scenes=2, images_per_scene=2, resolution=(W, H), seed=5
    )
    summary = render_dataset(same, progress=False)
    assert summary.scenes_skipped == 2 and summary.images_rendered == 0


def _one_can(out, resolution, **extra) -> RenderConfig:
    """One spike-labelled scene of one can on a plain background (no plane, no distractors)."""
    ranges = RandomizationRanges(plane_p=0.0, distractors=(0, 0), instances_per_object=(1, 1))
    return RenderConfig(
        out=out, objects=("can",), scenes=1, images_per_scene=1, resolution=resolution,
        uncertainty="spike", ranges=ranges, **extra,
    )


def test_resume_refuses_a_dataset_of_an_older_render_format(tmp_path):
    config = _one_can(tmp_path, (32, 24))
    render_dataset(config, progress=False)
    doc_path = tmp_path / "train" / "kosnet_render.json"
    doc = json.loads(doc_path.read_text())
    assert doc["format"] == RENDER_FORMAT
    # Format 1 counted px_count_all / visib_fract inside the image only: its scenes must not be mixed in.
    doc["format"] = "kosnet-render/1"
    doc_path.write_text(json.dumps(doc))
    with pytest.raises(DataError, match="kosnet_render.json.*different format"):
        render_dataset(RenderConfig(**{**config.__dict__, "scenes": 2}), progress=False)


def _direct_padded_count(model, pose, camera):
    """The whole silhouette's pixels on BOP's 3W x 3H canvas, rendered here without the code under test."""
    from kosnet.render import Renderer, Scene, SceneObject

    W, H = camera.width, camera.height
    canvas = CameraIntrinsics(camera.fx, camera.fy, camera.cx + W, camera.cy + H, 3 * W, 3 * H)
    big = Renderer(canvas).render(Scene([SceneObject(model, pose)])).instance == 0
    return big, int(big.sum())


def _gt_info(scene_dir):
    return json.loads((scene_dir / "scene_gt_info.json").read_text())["0"]


def test_visib_fract_counts_the_silhouette_outside_the_image(tmp_path):
    from kosnet.render import Renderer, Scene, SceneObject

    cam = CameraIntrinsics(100.0, 100.0, 47.5, 39.5, 96, 80)
    renderer = Renderer(cam)
    square = trimesh.creation.box((0.1, 0.08, 0.02))  # facing the camera
    z = 0.5

    def at_pixel(u, v):
        T = np.eye(4)
        T[:3, 3] = [(u - cam.cx) * z / cam.fx, (v - cam.cy) * z / cam.fy, z]
        return T

    # Centred on the left edge of the image (u = -0.5), on its bottom-right corner, and inside it.
    cases = [(at_pixel(-0.5, 39.5), 0.5), (at_pixel(95.5, 79.5), 0.25), (at_pixel(47.5, 39.5), 1.0)]
    labels, expected = [], []
    for T, fract in cases:
        mask, n_all = silhouette(renderer, Scene([SceneObject(square, T)]))
        big, n_direct = _direct_padded_count(square, T, cam)
        assert n_all == n_direct
        # The canvas samples the image's pixel grid: its middle is the in-image mask, pixel for pixel.
        np.testing.assert_array_equal(big[80:160, 96:192], mask)
        assert mask.shape == (80, 96) and (fract == 1.0) == (n_all == int(mask.sum()))
        labels.append(InstanceLabel(obj_id=1, cam_from_obj=T, mask=mask, mask_visib=mask, px_count_all=n_all))
        expected.append((fract, n_direct, int(mask.sum())))
    # Nothing in front: visib_fract is the share of the whole silhouette inside the image.
    rgb = np.zeros((80, 96, 3), np.uint8)
    scene_dir = tmp_path / "ds" / "train" / "000000"
    write_scene(scene_dir, [SceneImage(0, rgb, cam, np.eye(4), labels, depth_m=np.ones((80, 96)))])
    for gi, (fract, n_direct, n_in) in zip(_gt_info(scene_dir), expected, strict=True):
        assert gi["visib_fract"] == pytest.approx(fract, abs=0.03)
        assert gi["visib_fract"] == pytest.approx(n_in / n_direct, abs=1e-12)
        assert gi["px_count_all"] == n_direct and gi["px_count_visib"] == gi["px_count_valid"] == n_in
    # The reader hands the same counts back.
    write_models(tmp_path / "ds", [load_object("mug")])  # obj_id 1; the reader needs a models folder
    read = BopDataset(tmp_path / "ds")[0].instances
    assert [(i.px_count_all, i.px_count_visib) for i in read] == [(n, k) for _, n, k in expected]
    mask_png = cv2.imread(str(scene_dir / "mask" / "000000_000000.png"), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(mask_png > 0, labels[0].mask)  # BOP's masks stay in-image
    # Labels built by hand without px_count_all fall back to the in-image mask (documented).
    plain = [
        InstanceLabel(obj_id=1, cam_from_obj=lab.cam_from_obj, mask=lab.mask, mask_visib=lab.mask)
        for lab in labels
    ]
    write_scene(tmp_path / "plain", [SceneImage(0, rgb, cam, np.eye(4), plain)])
    for gi, (_, _, n_in) in zip(_gt_info(tmp_path / "plain"), expected, strict=True):
        assert gi["px_count_all"] == n_in and gi["visib_fract"] == 1.0


def test_generated_px_count_all_is_the_padded_render_of_the_object_alone():
    objs = (load_object("mug"), load_object("plate"))
    settings = SceneSettings(
        resolution=(48, 40),
        images_per_scene=2,
        uncertainty="spike",
        ranges=RandomizationRanges(distractors=(0, 0)),
    )
    truncated = 0
    for im in render_scene_images(objs, settings, 0, 0):
        for inst in im.instances:
            big, _ = _direct_padded_count(objs[inst.obj_id - 1], inst.cam_from_obj, im.camera)
            big[40:80, 48:96] = False
            assert inst.px_count_all == int(inst.mask.sum()) + int(big.sum())
            truncated += int(big.any())
    assert truncated >= 2  # this seed cuts objects at the border


def test_spike_mode_with_a_background_folder(tmp_path):
    folder = tmp_path / "backgrounds"
    folder.mkdir()
    for i, color in enumerate(((255, 0, 0), (0, 0, 255))):
        cv2.imwrite(str(folder / f"bg{i}.png"), np.full((40, 50, 3), color, np.uint8))
    out = tmp_path / "spike"
    config = _one_can(out, (48, 40), backgrounds=folder)
    render_dataset(config, progress=False)
    doc = json.loads((out / "train" / "kosnet_render.json").read_text())
    assert doc["backgrounds"]["images"] == 2 and doc["uncertainty"] == "spike"
    label = json.loads((out / "train" / "000000" / "scene_kos.json").read_text())["0"][0]
    assert label["information"] is None and label["uncertainty"] == "spike"
    assert label["angle_stds"]["elevation"] == pytest.approx(math.radians(3.0))
    assert label["angle_stds"]["azimuth"] > 1.0  # the can's continuous symmetry: uniform azimuth
    rgb = cv2.imread(str(out / "train" / "000000" / "rgb" / "000000.png"))[..., ::-1]
    corners = rgb[[0, 0, -1, -1], [0, -1, 0, -1]]
    assert all(tuple(c) in ((255, 0, 0), (0, 0, 255)) for c in corners)  # the user's background shows
    with pytest.raises(ValueError, match="fd"):
        BopKosDataset(out, input_size=(48, 40), uncertainty="fd")[0]
    assert BopKosDataset(out, input_size=(48, 40), uncertainty="spike")[0]["azimuth"].shape == (72, 5, 6)


def _foot(p):
    v = np.asarray(p.model.mesh.vertices) @ p.world_from_obj[:3, :3].T
    return float(np.max(np.hypot(v[:, 0], v[:, 1])))


def test_randomisation_ranges_and_plausible_arrangements():
    objs = (load_object("mug"), load_object("plate"), load_object("can"))
    ranges = RandomizationRanges()
    for seed in range(6):
        rng = np.random.default_rng(seed)
        spec = sample_scene(rng, objs, ranges)
        fg = [spec.objects[i] for i in spec.foreground]
        counts = np.bincount([p.object_index for p in fg], minlength=3)
        assert np.all((counts >= 1) & (counts <= 3))
        n_distractors = sum(p.kind == "distractor" for p in spec.objects)
        assert n_distractors <= 10
        for a, p in enumerate(fg):
            v = np.asarray(p.model.mesh.vertices) @ p.world_from_obj[:3, :3].T + p.world_from_obj[:3, 3]
            assert v[:, 2].min() > -1e-9  # nothing below the support plane
            for q in fg[a + 1 :]:
                d = np.linalg.norm(p.world_from_obj[:3, 3] - q.world_from_obj[:3, 3])
                dxy = np.linalg.norm(p.world_from_obj[:2, 3] - q.world_from_obj[:2, 3])
                assert d >= p.radius_m + q.radius_m - 1e-9 or dxy >= _foot(p) + _foot(q) - 1e-9
        for p in spec.objects:
            if p.kind == "distractor":
                assert all(
                    np.linalg.norm(p.world_from_obj[:3, 3] - q.world_from_obj[:3, 3])
                    >= p.radius_m + q.radius_m
                    for q in fg
                )
        resting = [
            p
            for p in fg
            if abs(
                np.min(
                    (np.asarray(p.model.mesh.vertices) @ p.world_from_obj[:3, :3].T)[:, 2]
                    + p.world_from_obj[2, 3]
                )
            )
            < 1e-6
        ]
        assert resting  # with resting_p = 0.75 some instance rests on the plane
        for _ in range(3):
            cam, world_from_cam = sample_camera(rng, spec, ranges, 128, 96)
            f_ratio = cam.fx / 128
            assert ranges.focal_ratio[0] <= f_ratio <= ranges.focal_ratio[1]
            assert world_from_cam[2, 3] > 0  # above the plane
            cam_from_world = inverse(world_from_cam)
            for p in fg:
                c = cam_from_world[:3, :3] @ p.world_from_obj[:3, 3] + cam_from_world[:3, 3]
                u, v = cam.project(c[None])[0]
                assert c[2] > 0 and 0 <= u < 128 and 0 <= v < 96
    with pytest.raises(ValueError, match="ranges.resting_p"):
        RandomizationRanges(resting_p=2.0)


def test_written_json_has_no_temporary_leftovers(rendered):
    assert not [p for p in Path(rendered).rglob("*") if p.name.startswith(".")]


def test_scratch_dataset_is_a_fresh_tiny_bop_dataset_of_the_asked_split():
    import shutil

    from kosnet.data.generator import render_scratch_dataset

    out = render_scratch_dataset(("mug",), split="val", seed=3, prefix="kosnet_scratch_test_")
    try:
        assert out.name.startswith("kosnet_scratch_test_") and (out / "val").is_dir()
        ds = BopDataset(out)
        assert len(ds) == 2 and all(i.name == "mug" for rec in ds for i in rec.instances)
        assert ds[0].load_rgb().shape == (128, 128, 3)
        again = render_scratch_dataset(("mug",), split="val", seed=3, prefix="kosnet_scratch_test_")
        assert again != out  # a new folder each time, so scripts never resume someone else's data
        shutil.rmtree(again)
    finally:
        shutil.rmtree(out)


@pytest.mark.parametrize("seed", [-1, 2**32, 1.5, True])
def test_a_seed_numpy_or_torch_would_refuse_is_refused_before_anything_is_written(tmp_path, seed):
    from kosnet.demo import DemoConfig
    from kosnet.errors import KosnetError
    from kosnet.train.config import TrainConfig

    with pytest.raises(KosnetError, match=r"^seed: expected an integer in \[0, 4294967295\]"):
        RenderConfig(out=tmp_path / "d", objects=("mug",), scenes=1, images_per_scene=1, seed=seed)
    assert not (tmp_path / "d").exists()
    for build in (lambda: DemoConfig(seed=seed), lambda: TrainConfig(steps=1, seed=seed)):
        with pytest.raises(KosnetError, match=r"^seed: expected"):
            build()
    ok = RenderConfig(out=tmp_path / "d", objects=("mug",), scenes=1, images_per_scene=1, seed=2**32 - 1)
    assert ok.seed == 2**32 - 1
