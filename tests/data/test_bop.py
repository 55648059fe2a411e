"""BOP writer / reader: round trips, real-dataset layouts, symmetry-axis alignment, clear errors."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest
import trimesh

from kosnet.data._io import dumps_json
from kosnet.data.bop import BopDataset, InstanceLabel, SceneImage, mask_bbox, projected_bbox, write_scene
from kosnet.data.bop_models import align_symmetry_axis, read_models
from kosnet.errors import DataError
from kosnet.geometry import CameraIntrinsics
from kosnet.geometry.se3 import so3_exp
from kosnet.objects import Symmetry
from tests.data.helpers import write_fake_dataset


def test_round_trip_poses_cameras_labels(tmp_path):
    truth = write_fake_dataset(tmp_path, scenes=2, images=2)
    ds = BopDataset(tmp_path)
    assert ds.split == "train" and ds.scene_ids == (0, 1) and len(ds) == 4
    assert [ds.models.names[i] for i in ds.models] == ["mug", "plate"]
    for rec in ds:
        key = (rec.scene_id, rec.im_id)
        cam = truth["cameras"][key]
        np.testing.assert_allclose(rec.camera.K, cam.K, atol=1e-12)
        assert (rec.camera.width, rec.camera.height) == (cam.width, cam.height)
        np.testing.assert_allclose(
            rec.world_from_camera[:3, 3], [0.1 * rec.im_id, 0.0, -0.2 * rec.scene_id], atol=1e-12
        )
        for inst, T in zip(rec.instances, truth["poses"][key], strict=True):
            np.testing.assert_allclose(inst.cam_from_obj, T, atol=1e-12)
            assert inst.kos is not None and inst.angle_stds["azimuth"] == pytest.approx(math.radians(4))
            np.testing.assert_allclose(inst.information, np.eye(6) * inst.obj_id)
            visib = rec.load_mask(inst.gt_index)
            assert visib is not None and int(visib.sum()) == inst.px_count_visib
            assert inst.bbox_visib == mask_bbox(visib)
            full = rec.load_mask(inst.gt_index, visible=False)
            assert inst.visib_fract == pytest.approx(visib.sum() / full.sum())
        depth = rec.load_depth()
        assert depth.dtype == np.float32 and np.allclose(depth, 0.8, atol=1e-4)
        assert rec.load_rgb().shape == (cam.height, cam.width, 3)
    # Models: millimetres on disk, metres in memory; nothing temporary left behind.
    mug = ds.models[1]
    np.testing.assert_allclose(mug.bbox, truth["models"][0].bbox, atol=1e-6)
    info = json.loads((tmp_path / "models" / "models_info.json").read_text())
    assert info["1"]["diameter"] == pytest.approx(truth["models"][0].diameter * 1000)
    assert info["2"]["symmetries_continuous"][0]["axis"] == [0.0, 0.0, 1.0]
    assert not [p for p in tmp_path.rglob("*") if p.name.startswith(".")]  # no temporary files left


def test_ground_truth_sha256_follows_the_data_not_its_path(tmp_path):
    import shutil

    write_fake_dataset(tmp_path / "a", scenes=2, images=2)
    shutil.copytree(tmp_path / "a", tmp_path / "b")
    first = BopDataset(tmp_path / "a").ground_truth_sha256()
    assert len(first) == 64 and BopDataset(tmp_path / "b").ground_truth_sha256() == first
    assert BopDataset(tmp_path / "a", scenes=[0]).ground_truth_sha256() != first  # another subset
    gt = tmp_path / "b" / "train" / "000001" / "scene_gt.json"
    doc = json.loads(gt.read_text())
    doc["0"][0]["cam_t_m2c"][2] += 1.0  # one millimetre further
    gt.write_text(json.dumps(doc))
    assert BopDataset(tmp_path / "b").ground_truth_sha256() != first


def test_written_json_is_bop_text(tmp_path):
    write_fake_dataset(tmp_path, scenes=1, images=2, labels=False)
    gt = json.loads((tmp_path / "train" / "000000" / "scene_gt.json").read_text())
    assert list(gt) == ["0", "1"]
    entry = gt["0"][0]
    assert set(entry) == {"cam_R_m2c", "cam_t_m2c", "obj_id"} and len(entry["cam_R_m2c"]) == 9
    assert 300 < np.linalg.norm(entry["cam_t_m2c"]) < 1200  # millimetres
    assert not (tmp_path / "train" / "000000" / "scene_kos.json").exists()
    assert dumps_json({"10": [1.5], "2": {"a": 1}}) == '{\n  "10": [1.5],\n  "2": {"a": 1}\n}\n'
    with pytest.raises(DataError, match="finite"):
        dumps_json({"0": [float("nan")]})


def test_projected_bbox_contains_silhouette_pixels():
    cam = CameraIntrinsics(100.0, 100.0, 31.5, 31.5, 64, 64)
    tri = np.array([[-0.01, -0.02, 0.0], [0.03, 0.0, 0.0], [0.0, 0.025, 0.0]])
    T = np.eye(4)
    T[2, 3] = 0.5
    x, y, w, h = projected_bbox(tri, T, cam)
    uv = cam.project(tri + [0, 0, 0.5])
    # Pixel i is covered when its centre, at i (OpenCV, docs/conventions.md), lies inside.
    assert x == math.ceil(uv[:, 0].min()) and x + w - 1 == math.floor(uv[:, 0].max())
    assert y == math.ceil(uv[:, 1].min()) and y + h - 1 == math.floor(uv[:, 1].max())


def test_projected_bbox_agrees_with_the_rendered_silhouette():
    from kosnet.render import Renderer, Scene, SceneObject

    cam = CameraIntrinsics(100.0, 104.0, 31.3, 29.8, 64, 60)
    renderer = Renderer(cam)

    def rendered_box(mesh, T):
        return mask_bbox(renderer.render(Scene([SceneObject(mesh, T)])).instance == 0)

    # A square facing the camera at several sub-pixel offsets: its box is exactly the covered pixels.
    square = trimesh.creation.box((0.05, 0.04, 0.001))
    for k in range(4):  # edges at fractions of a pixel below and above 0.5 on every side
        T = np.eye(4)
        T[:3, 3] = [0.0023 + 0.00083 * k, -0.0011 + 0.00067 * k, 0.4]
        uv = cam.project(square.vertices @ T[:3, :3].T + T[:3, 3])
        frac = np.concatenate([uv.min(axis=0), uv.max(axis=0)]) % 1.0
        assert np.all((frac > 0.02) & (frac < 0.98))  # no edge through a pixel centre
        assert projected_bbox(square.vertices, T, cam) == rendered_box(square, T), k
    # Random poses of a box: the box of the 8 projected corners contains every rendered pixel.
    box = trimesh.creation.box((0.04, 0.03, 0.02))
    rng = np.random.default_rng(0)
    for _ in range(30):
        T = np.eye(4)
        T[:3, :3] = so3_exp(rng.normal(size=3))
        T[:3, 3] = [rng.uniform(-0.03, 0.03), rng.uniform(-0.03, 0.03), rng.uniform(0.25, 0.45)]
        x, y, w, h = rendered_box(box, T)
        assert x > 0 and y > 0 and x + w < cam.width and y + h < cam.height  # not clipped by the image
        px, py, pw, ph = projected_bbox(box.vertices, T, cam)
        assert px <= x and py <= y and x + w <= px + pw and y + h <= py + ph


# ------------------------------------------------------------------ the writer checks before writing
_W, _H = 80, 60
_CAM = CameraIntrinsics(80.0, 80.0, 39.5, 29.5, _W, _H)


def _pose(z=0.5):
    T = np.eye(4)
    T[2, 3] = z
    return T


def _square_mask():
    m = np.zeros((_H, _W), bool)
    m[20:30, 30:40] = True
    return m


def _images(bad_instance=None, bad_image=None, depth=True):
    """Image 0 is good; image 1 has one good instance and one changed by ``bad_instance``."""
    rng = np.random.default_rng(0)
    good = InstanceLabel(obj_id=1, cam_from_obj=_pose(), mask=_square_mask(), mask_visib=_square_mask())
    out = []
    for im in range(2):
        insts = [good]
        if im == 1:
            kw = {
                "obj_id": 2,
                "cam_from_obj": _pose(0.6),
                "mask": _square_mask(),
                "mask_visib": _square_mask(),
            }
            kw.update(bad_instance or {})
            insts.append(InstanceLabel(**kw))
        img = {
            "im_id": im,
            "rgb": rng.integers(0, 255, (_H, _W, 3), dtype=np.uint8),
            "camera": _CAM,
            "world_from_camera": np.eye(4),
            "instances": insts,
            "depth_m": np.full((_H, _W), 0.5, np.float32) if depth else None,
        }
        if im == 1:
            img.update(bad_image or {})
        out.append(SceneImage(**img))
    return out


_NAN_POSE = _pose()
_NAN_POSE[0, 3] = np.nan
_SHEAR = _pose()
_SHEAR[0, 1] = 0.3


@pytest.mark.parametrize("depth", [True, False])
@pytest.mark.parametrize(
    "bad_instance, bad_image, field",
    [
        ({"mask": np.ones((10, 10), bool)}, None, "image 1.instances[1].mask"),
        ({"mask_visib": np.ones((10, 10), bool)}, None, "image 1.instances[1].mask_visib"),
        ({"mask": np.ones((_W, _H), bool)}, None, "image 1.instances[1].mask"),
        ({"cam_from_obj": 2 * _pose()}, None, "image 1.instances[1].cam_from_obj"),
        ({"cam_from_obj": _NAN_POSE}, None, "image 1.instances[1].cam_from_obj"),
        ({"cam_from_obj": _SHEAR}, None, "image 1.instances[1].cam_from_obj"),
        ({"cam_from_obj": np.eye(3)}, None, "image 1.instances[1].cam_from_obj"),
        ({"cam_from_obj": _pose(2e4)}, None, "image 1.instances[1].cam_from_obj"),
        ({"obj_id": 0}, None, "image 1.instances[1].obj_id"),
        ({"obj_id": 1.5}, None, "image 1.instances[1].obj_id"),
        ({"px_count_all": 99}, None, "image 1.instances[1].px_count_all"),  # below the mask's 100
        ({"px_count_all": 120.5}, None, "image 1.instances[1].px_count_all"),
        (None, {"world_from_camera": 2 * np.eye(4)}, "image 1.world_from_camera"),
        (None, {"depth_m": np.ones((10, 10), np.float32)}, "image 1.depth_m"),
        (None, {"rgb": np.zeros((_H, _W + 1, 3), np.uint8)}, "image 1.rgb"),
        (None, {"rgb": np.zeros((_H, _W), np.uint8)}, "image 1.rgb"),  # grey: the reader wants RGB
        (None, {"rgb": np.zeros((_H, _W, 3), np.uint16)}, "image 1.rgb"),
        (None, {"rgb": np.zeros((_H, _W, 4), np.uint8)}, "image 1.rgb"),
        (None, {"im_id": 0}, "image 0.im_id"),  # twice in one scene: the second would overwrite the first
    ],
)
def test_write_scene_checks_every_image_before_writing_any_file(
    tmp_path, bad_instance, bad_image, field, depth
):
    images = _images(bad_instance, bad_image, depth=depth)
    with pytest.raises(DataError) as err:  # DataError, not a bare numpy ValueError
        write_scene(tmp_path / "scene", images)
    assert type(err.value) is DataError
    assert err.value.field is not None and err.value.field.startswith(field), (err.value.field, field)
    assert str(err.value).startswith(field)
    # Nothing of the scene is on disk: no image, mask or JSON file of image 0 or 1.
    assert not [p for p in tmp_path.rglob("*") if p.is_file()]
    # The good images alone are written, and the reader takes them back.
    write_scene(tmp_path / "ok", _images(depth=depth))
    assert (tmp_path / "ok" / "mask" / "000001_000001.png").is_file()


def _write_real_layout(root, symmetry_doc, rgb_ext=".jpg", rgb_dir="rgb"):
    """A YCB-V-like split: models_eval/ (mm), test/000048 with JPEG images and a camera_uw.json."""
    (root / "models_eval").mkdir(parents=True)
    can = trimesh.creation.cylinder(radius=33.0, height=100.0, sections=24)  # mm, axis along z
    # Store it with its axis along model x and offset by (5, 7, 0) mm, as a dataset might.
    M = np.eye(4)
    M[:3, :3] = so3_exp(np.array([0.0, math.pi / 2, 0.0]))
    M[:3, 3] = [5.0, 7.0, 0.0]
    stored = can.copy()
    stored.apply_transform(M)
    stored.export(root / "models_eval" / "obj_000001.ply")
    info = {
        "1": {
            "diameter": 120.0,
            "min_x": -50.0,
            "min_y": -33.0,
            "min_z": -33.0,
            "size_x": 100.0,
            "size_y": 66.0,
            "size_z": 66.0,
            **symmetry_doc,
        }
    }
    (root / "models_eval" / "models_info.json").write_text(json.dumps(info))
    (root / "camera_uw.json").write_text(
        json.dumps({"width": 64, "height": 48, "fx": 60, "fy": 60, "cx": 32, "cy": 24})
    )
    scene = root / "test" / "000048"
    (scene / rgb_dir).mkdir(parents=True)
    shape = (48, 64) if rgb_dir == "gray" else (48, 64, 3)
    cv2.imwrite(str(scene / rgb_dir / f"000001{rgb_ext}"), np.full(shape, 128, np.uint8))
    R = so3_exp(np.array([0.3, -0.2, 0.1]))
    cams = {"1": {"cam_K": [60.0, 0, 31.5, 0, 60.0, 23.5, 0, 0, 1], "depth_scale": 0.1}}
    gt = {
        "1": [
            {
                "cam_R_m2c": [round(float(x), 8) for x in R.reshape(-1)],
                "cam_t_m2c": [10.0, -20.0, 700.0],
                "obj_id": 1,
            }
        ]
    }
    (scene / "scene_camera.json").write_text(json.dumps(cams))
    (scene / "scene_gt.json").write_text(json.dumps(gt))
    return M, R


def test_real_layout_puts_continuous_axis_on_z(tmp_path):
    sym = {"symmetries_continuous": [{"axis": [1, 0, 0], "offset": [0, 7, 0]}]}
    M, R = _write_real_layout(tmp_path, sym)
    ds = BopDataset(tmp_path, split="test")
    assert ds.models.folder.name == "models_eval"
    align = ds.models.alignments[1]
    assert align.status == "aligned" and ds.models[1].symmetry.is_continuous_z
    # In the KOS frame the can is a z cylinder around O.
    v = ds.models[1].mesh.vertices
    np.testing.assert_allclose(np.hypot(v[:, 0], v[:, 1]).max(), 0.033, atol=1e-6)
    np.testing.assert_allclose(ds.models[1].bbox[:, 2], [-0.05 + 0.005, 0.05 + 0.005], atol=1e-6)
    rec = ds[0]
    assert (rec.camera.width, rec.camera.height) == (64, 48) and rec.rgb_path.suffix == ".jpg"
    assert rec.load_rgb().shape == (48, 64, 3)
    inst = rec.instances[0]
    assert inst.kos is None and inst.visib_fract is None
    # The same physical points, seen through either frame.
    p_obj = v[:5]
    p_model = p_obj @ align.model_from_obj[:3, :3].T + align.model_from_obj[:3, 3]
    lhs = p_obj @ inst.cam_from_obj[:3, :3].T + inst.cam_from_obj[:3, 3]
    rhs = p_model @ inst.cam_from_model[:3, :3].T + inst.cam_from_model[:3, 3]
    np.testing.assert_allclose(lhs, rhs, atol=1e-12)
    np.testing.assert_allclose(inst.cam_from_model[:3, 3], [0.01, -0.02, 0.7])
    assert np.allclose(inst.cam_from_model[:3, :3], R, atol=1e-7)


def test_gray_images_and_unaligned_models(tmp_path):
    # Two continuous axes: the reader keeps the frame and says so.
    sym = {
        "symmetries_continuous": [
            {"axis": [1, 0, 0], "offset": [0, 7, 0]},
            {"axis": [0, 1, 0], "offset": [0, 0, 0]},
        ]
    }
    _write_real_layout(tmp_path, sym, rgb_ext=".tif", rgb_dir="gray")
    ds = BopDataset(tmp_path)
    assert ds.split == "test" and ds.models.alignments[1].status.startswith("cannot")
    rec = ds[0]
    np.testing.assert_allclose(rec.instances[0].cam_from_obj, rec.instances[0].cam_from_model)
    rgb = rec.load_rgb()
    assert rec.rgb_path.parent.name == "gray" and rgb.shape == (48, 64, 3) and np.all(rgb == 128)
    (tmp_path / "models_eval" / "obj_000001.ply").unlink()
    with pytest.raises(DataError, match=r"obj_000001\.ply: expected the model of obj_id 1"):
        ds.models[1]


def test_alignment_cases():
    assert align_symmetry_axis(Symmetry()).status == "kos"
    z = Symmetry(({"axis": np.array([0, 0, 1.0]), "offset": np.zeros(3)},))
    assert align_symmetry_axis(z).is_identity
    two = Symmetry(
        (
            {"axis": np.array([0, 0, 1.0]), "offset": np.zeros(3)},
            {"axis": np.array([1.0, 0, 0]), "offset": np.zeros(3)},
        )
    )
    res = align_symmetry_axis(two)
    assert res.status.startswith("cannot") and res.is_identity
    flip = np.diag([1.0, -1.0, -1.0, 1.0])  # discrete: 180 deg about model x
    down = Symmetry(({"axis": np.array([0, 0, -1.0]), "offset": np.zeros(3)},), (flip,))
    res = align_symmetry_axis(down)
    M = res.model_from_obj
    np.testing.assert_allclose(M[:3, :3] @ [0, 0, 1], [0, 0, -1], atol=1e-12)
    S = res.symmetry.discrete[0]
    np.testing.assert_allclose(M @ S @ np.linalg.inv(M), flip, atol=1e-12)


def test_missing_and_malformed_files_name_file_and_key(tmp_path):
    write_fake_dataset(tmp_path, scenes=1, images=1, labels=False)
    scene = tmp_path / "train" / "000000"
    cams = json.loads((scene / "scene_camera.json").read_text())
    del cams["0"]["cam_K"]
    (scene / "scene_camera.json").write_text(json.dumps(cams))
    ds = BopDataset(tmp_path)
    with pytest.raises(DataError, match=r"scene_camera\.json: 0: expected key 'cam_K'"):
        ds[0]
    (scene / "scene_camera.json").write_text("{ not json")
    with pytest.raises(DataError, match=r"scene_camera\.json: expected valid JSON"):
        BopDataset(tmp_path)
    (scene / "scene_camera.json").unlink()
    with pytest.raises(DataError, match=r"scene_camera\.json: expected a JSON file, found none"):
        BopDataset(tmp_path)
    gt = json.loads((scene / "scene_gt.json").read_text())
    gt["0"][0]["obj_id"] = 9
    (scene / "scene_gt.json").write_text(json.dumps(gt))
    (scene / "scene_camera.json").write_text(json.dumps({"0": {"cam_K": [80, 0, 48, 0, 80, 32, 0, 0, 1]}}))
    with pytest.raises(DataError, match=r"obj_id: expected one of \[1, 2\], found 9"):
        BopDataset(tmp_path)[0]
    with pytest.raises(DataError, match="split folder 'test'"):
        BopDataset(tmp_path, split="test")
    gt["0"][0]["obj_id"] = 1
    (scene / "scene_gt.json").write_text(json.dumps(gt))
    info_path = scene / "scene_gt_info.json"
    info = json.loads(info_path.read_text())
    below_visib = info["0"][0]["px_count_visib"] - 1
    for bad, why in ((-1, ">= 0"), (3.5, "integer"), (below_visib, ">= px_count_visib")):
        info_path.write_text(json.dumps({"0": [{**info["0"][0], "px_count_all": bad}, *info["0"][1:]]}))
        with pytest.raises(DataError, match=rf"px_count_all: expected .*{why}"):
            BopDataset(tmp_path)[0]
    info_path.write_text(json.dumps(info))
    assert BopDataset(tmp_path)[0].instances[0].px_count_all == info["0"][0]["px_count_all"]
    (tmp_path / "models" / "models_info.json").unlink()
    with pytest.raises(DataError, match="models_info.json"):
        BopDataset(tmp_path)


def test_bad_rotation_and_ambiguous_split(tmp_path):
    write_fake_dataset(tmp_path, scenes=1, images=1, labels=False)
    write_fake_dataset(tmp_path, scenes=1, images=1, labels=False, split="val")
    with pytest.raises(DataError, match=r"split.*\['train', 'val'\]"):
        BopDataset(tmp_path)
    scene = tmp_path / "val" / "000000"
    gt = json.loads((scene / "scene_gt.json").read_text())
    gt["0"][0]["cam_R_m2c"] = [1, 0, 0, 0, 2, 0, 0, 0, 1]
    (scene / "scene_gt.json").write_text(json.dumps(gt))
    with pytest.raises(DataError, match=r"cam_R: expected a rotation matrix"):
        BopDataset(tmp_path, split="val")[0]
    # A split folder can be opened directly.
    assert len(BopDataset(tmp_path / "train")) == 1
    models = read_models(tmp_path)
    assert models.obj_id("plate") == 2 and models.obj_id("obj_000001") == 1 and models.obj_id(2) == 2
    with pytest.raises(DataError, match="objects: expected one of"):
        models.obj_id("spoon")
