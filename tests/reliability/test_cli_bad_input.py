"""Bad input at every CLI boundary: exit status 2, exactly one line on stderr naming the field, no traceback.

Boundaries: detection and sequence documents, camera and pose files, meshes, BOP folders, images,
weights files and command-line arguments. Every case runs as its own process through the fork
server (``conftest.run_batch``); ``test_fork_server_matches_a_fresh_interpreter`` checks that a
fresh ``python -m kosnet`` gives the same status and message for one case of every command.
"""

from __future__ import annotations

import copy
import hashlib
import json
import re
import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from .conftest import REPO, Result, assert_one_line_error, child_env, run_batch


class Ctx:
    """Where a case builds its files."""

    def __init__(self, root: Path, good: dict[str, Path], dataset: Path) -> None:
        self.root, self.good, self.dataset = root, good, dataset
        self.views = json.loads(good["views"].read_text())
        self.cam = json.loads(good["cam"].read_text())

    def g(self, key: str) -> str:
        return str(self.good[key])

    def w(self, name: str, content: str | bytes) -> str:
        p = self.root / name
        p.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(content, bytes):
            p.write_bytes(content)
        else:
            p.write_text(content)
        return str(p)

    def views_with(self, name: str, edit: Callable[[list], Any]) -> str:
        views = copy.deepcopy(self.views)
        edit(views)
        return self.w(name, json.dumps(views))

    def bop(self, name: str, edit: Callable[[Path], Any]) -> str:
        d = self.root / "bop" / name
        shutil.copytree(self.dataset, d)
        edit(d)
        return str(d)

    def weights_with(self, name: str, **meta_changes: Any) -> str:
        src = self.good["weights"]
        dst = self.root / f"{name}.safetensors"
        shutil.copy(src, dst)
        meta = json.loads(src.with_suffix(".json").read_text())
        meta.update(meta_changes)
        dst.with_suffix(".json").write_text(json.dumps(meta))
        return str(dst)


def ply(vertices: list, faces: list) -> str:
    head = (
        f"ply\nformat ascii 1.0\nelement vertex {len(vertices)}\nproperty float x\nproperty float y\n"
        f"property float z\nelement face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    return (
        head
        + "".join(" ".join(str(c) for c in v) + "\n" for v in vertices)
        + "".join(f"{len(f)} " + " ".join(str(i) for i in f) + "\n" for f in faces)
    )


TET = [[0.05, 0, 0], [0, 0.05, 0], [0, 0, 0.05], [-0.03, -0.03, -0.03]]
TET_FACES = [[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]]


def _json_edit(rel: str, fn: Callable[[Any], Any]) -> Callable[[Path], None]:
    def edit(d: Path) -> None:
        p = d / rel
        doc = json.loads(p.read_text())
        fn(doc)
        p.write_text(json.dumps(doc))

    return edit


def _set(path: tuple, value: Any) -> Callable[[Any], None]:
    def fn(doc: Any) -> None:
        for k in path[:-1]:
            doc = doc[k]
        doc[path[-1]] = value

    return fn


def _del(path: tuple) -> Callable[[Any], None]:
    def fn(doc: Any) -> None:
        for k in path[:-1]:
            doc = doc[k]
        del doc[path[-1]]

    return fn


S0 = "train/000000"
GT, CAMS, INFO, KOS = (
    f"{S0}/{n}" for n in ("scene_gt.json", "scene_camera.json", "scene_gt_info.json", "scene_kos.json")
)
MI = "models/models_info.json"

# ---------------------------------------------------------------------------------------- cases
# name -> (build(ctx) -> argv, substrings the one stderr line must hold)
CASES: dict[str, tuple[Callable[[Ctx], list[str]], tuple[str, ...]]] = {}


def case(name: str, *needles: str) -> Callable:
    def register(build: Callable[[Ctx], list[str]]) -> Callable:
        assert name not in CASES, name
        CASES[name] = (build, needles)
        return build

    return register


def simple(name: str, build: Callable[[Ctx], list[str]], *needles: str) -> None:
    case(name, *needles)(build)


# -- detection documents (kosnet fuse) and sequences (kosnet track)
simple("fuse/missing-file", lambda c: ["fuse", str(c.root / "nope.json")], "nope.json", "No such file")
simple("fuse/not-json", lambda c: ["fuse", c.w("nj.json", "{not json")], "nj.json", "invalid JSON", "line 1")
simple("fuse/not-utf8", lambda c: ["fuse", c.w("bin.json", b"\xff\xfe\x00x")], "bin.json", "UTF-8")
simple(
    "fuse/nan-literal",
    lambda c: ["fuse", c.w("nan.json", json.dumps(c.views).replace("0.93", "NaN", 1))],
    "nan.json",
    "NaN",
)
simple(
    "fuse/all-zero-histogram",
    lambda c: ["fuse", c.views_with("zh.json", _set((0, "detections", 0, "azimuth_hist"), [0.0] * 72))],
    "views[0].detections[0].azimuth_hist",
    "all zero",
)
simple(
    "fuse/negative-histogram",
    lambda c: ["fuse", c.views_with("nh.json", _set((1, "detections", 0, "elevation_hist", 3), -1.0))],
    "views[1].detections[0].elevation_hist",
)
simple(
    "fuse/histogram-with-a-string",
    lambda c: ["fuse", c.views_with("sh.json", _set((0, "detections", 0, "inplane_x_hist", 7), "x"))],
    "views[0].detections[0].inplane_x_hist",
)
simple(
    "fuse/missing-field",
    lambda c: ["fuse", c.views_with("mf.json", _del((0, "detections", 0, "center_px")))],
    "views[0].detections[0].center_px",
    "required",
)
simple(
    "fuse/covariance-not-pd",
    lambda c: [
        "fuse",
        c.views_with("pd.json", _set((0, "detections", 0, "center_cov_px2"), [[1, 2], [2, 1]])),
    ],
    "views[0].detections[0].center_cov_px2",
    "positive-definite",
)
simple(
    "fuse/singular-pose-covariance",
    lambda c: [
        "fuse",
        c.views_with("spc.json", _set((0, "detections", 0, "pose_covariance"), [[0.0] * 6] * 6)),
        "--likelihood",
        "gaussian",
    ],
    "views[0].detections[0].pose_covariance",
)
simple(
    "fuse/bad-camera",
    lambda c: ["fuse", c.views_with("bc.json", _set((0, "camera", "fx"), -1))],
    "views[0].camera.fx",
)
simple(
    "fuse/non-rigid-world-from-camera",
    lambda c: ["fuse", c.views_with("wfc.json", _set((1, "world_from_camera", 0, 0), 2.0))],
    "views[1].world_from_camera",
)
simple(
    "fuse/wrong-schema",
    lambda c: ["fuse", c.views_with("ws.json", _set((0, "schema"), "kos-detections/9"))],
    "views[0].schema",
)
simple(
    "fuse/unknown-object",
    lambda c: ["fuse", c.w("uo.json", json.dumps(c.views).replace('"mug"', '"teapot"'))],
    "views[0].detections[0].object",
    "teapot",
)
simple("fuse/not-a-list", lambda c: ["fuse", c.w("nl.json", "42")], "views", "42")
simple("fuse/a-directory", lambda c: ["fuse", str(c.root)], "Is a directory")
simple("fuse/negative-temperature", lambda c: ["fuse", c.g("views"), "--temperature", "-1"], "temperature")
simple("fuse/outlier-prob-above-1", lambda c: ["fuse", c.g("views"), "--outlier-prob", "2"], "outlier_prob")
simple(
    "fuse/unknown-likelihood",
    lambda c: ["fuse", c.g("views"), "--likelihood", "magic"],
    "--likelihood",
    "magic",
)
simple("fuse/no-arguments", lambda c: ["fuse"], "VIEWS.json", "required")
simple("track/missing-file", lambda c: ["track", str(c.root / "nope.jsonl")], "nope.jsonl")
simple(
    "track/torn-line",
    lambda c: ["track", c.w("torn.jsonl", c.good["seq"].read_text() + '{"t": 1.0, "vi')],
    "torn.jsonl",
    "line 2",
)
simple(
    "track/time-goes-back",
    lambda c: [
        "track",
        c.w(
            "back.jsonl",
            c.good["seq"].read_text().replace('"t": 0.0', '"t": 5.0') + c.good["seq"].read_text(),
        ),
    ],
    "line 2",
    "t:",
)
simple("track/missing-views", lambda c: ["track", c.w("nov.jsonl", '{"t": 1.0}\n')], "line 1", "views")
simple("track/negative-lag", lambda c: ["track", c.g("seq"), "--lag", "-1"], "lag")


def _teapot(views: list) -> None:
    views[0]["detections"][0]["object"] = "teapot"


def _teapot_sequence(c: Ctx) -> list[str]:
    views = copy.deepcopy(c.views)
    _teapot(views)
    return ["track", c.w("teapot.jsonl", json.dumps({"t": 0.5, "views": views}) + "\n")]


simple(
    "fuse/unknown-object-names-the-file",
    lambda c: ["fuse", c.views_with("teapot.json", _teapot)],
    "teapot.json: views[0].detections[0].object",
    "unknown object 'teapot'",
)
simple("track/unknown-object-names-the-frame", _teapot_sequence, "teapot.jsonl: frame t=0.5", "'teapot'")
simple("track/nan-lag", lambda c: ["track", c.g("seq"), "--lag", "nan"], "lag")
simple("track/unknown-motion", lambda c: ["track", c.g("seq"), "--motion", "teleport"], "--motion")


# -- camera and pose files (kosnet uncertainty, kosnet predict)
def _unc(c: Ctx, *, cam: str | None = None, pose: str | None = None, obj: str = "mug", extra=()) -> list[str]:
    return [
        "uncertainty",
        "--object",
        obj,
        "--pose",
        pose or c.g("pose"),
        "--camera",
        cam or c.g("cam"),
        "--fd-size",
        "16",
        *extra,
    ]


simple("camera/missing", lambda c: _unc(c, cam=str(c.root / "nocam.json")), "nocam.json", "No such file")
simple("camera/not-json", lambda c: _unc(c, cam=c.w("cnj.json", "[1,")), "cnj.json", "invalid JSON")
simple(
    "camera/nan",
    lambda c: _unc(c, cam=c.w("cnan.json", json.dumps(c.cam).replace("60.0", "NaN", 1))),
    "cnan.json",
    "NaN",
)
simple(
    "camera/wrong-type",
    lambda c: _unc(c, cam=c.w("cwt.json", json.dumps({**c.cam, "width": "big"}))),
    "cwt.json",
    "width",
)
simple(
    "camera/missing-field",
    lambda c: _unc(c, cam=c.w("cmf.json", json.dumps({k: v for k, v in c.cam.items() if k != "fy"}))),
    "cmf.json",
    "fy",
)
simple(
    "camera/negative-focal",
    lambda c: _unc(c, cam=c.w("cnf.json", json.dumps({**c.cam, "fx": -60.0}))),
    "cnf.json",
    "fx",
)
simple("camera/a-list", lambda c: _unc(c, cam=c.w("cl.json", "[1, 2]")), "cl.json", "camera")
simple("pose/missing", lambda c: _unc(c, pose=str(c.root / "nopose.json")), "nopose.json")
simple("pose/missing-key", lambda c: _unc(c, pose=c.w("pmk.json", "{}")), "pmk.json", "cam_from_object")
simple(
    "pose/nan",
    lambda c: _unc(c, pose=c.w("pn.json", c.good["pose"].read_text().replace("0.5", "NaN"))),
    "pn.json",
    "NaN",
)
simple(
    "pose/not-rigid",
    lambda c: _unc(
        c,
        pose=c.w(
            "pnr.json",
            json.dumps({"cam_from_object": [[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.5], [0, 0, 0, 1]]}),
        ),
    ),
    "pnr.json",
    "cam_from_object",
    "rotation",
)
simple(
    "pose/3x3",
    lambda c: _unc(c, pose=c.w("p33.json", json.dumps({"cam_from_object": np.eye(3).tolist()}))),
    "p33.json",
    "4x4",
)
simple(
    "pose/strings",
    lambda c: _unc(c, pose=c.w("ps.json", json.dumps({"cam_from_object": [["a"] * 4] * 4}))),
    "ps.json",
    "cam_from_object",
)
simple(
    "pose/behind-camera",
    lambda c: _unc(
        c,
        pose=c.w(
            "pb.json",
            json.dumps({"cam_from_object": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, -0.5], [0, 0, 0, 1]]}),
        ),
    ),
    "cam_from_obj",
    "behind",
)
simple(
    "pose/inside-the-object",
    lambda c: _unc(
        c,
        pose=c.w(
            "pi.json",
            json.dumps({"cam_from_object": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.01], [0, 0, 0, 1]]}),
        ),
    ),
    "cam_from_obj",
    "inside",
)

# -- meshes (kosnet uncertainty --object FILE [--scale], kosnet render --objects FILE)
simple("mesh/unknown-builtin", lambda c: _unc(c, obj="teapot"), "object", "teapot")
simple("mesh/missing-file", lambda c: _unc(c, obj=str(c.root / "none.ply")), "none.ply", "does not exist")
simple("mesh/empty-file", lambda c: _unc(c, obj=c.w("empty.ply", "")), "empty.ply")
simple("mesh/no-faces", lambda c: _unc(c, obj=c.w("nof.ply", ply(TET, []))), "nof.ply", "empty")
simple(
    "mesh/garbage",
    lambda c: _unc(c, obj=c.w("garb.ply", "ply\nformat ascii 1.0\nelement vertex 3\nend_header\n1")),
    "garb.ply",
)
simple(
    "mesh/one-nan-vertex",
    lambda c: _unc(c, obj=c.w("nan.ply", ply([*TET[:3], ["nan"] * 3], TET_FACES))),
    "nan.ply",
    "NaN",
    "vertex 3",
)
simple(
    "mesh/inf-vertex",
    lambda c: _unc(c, obj=c.w("inf.ply", ply([*TET[:3], ["inf", 0, 0]], TET_FACES))),
    "inf.ply",
    "infinite",
)
simple(
    "mesh/face-index-out-of-range",
    lambda c: _unc(c, obj=c.w("bfi.ply", ply(TET, [[0, 1, 9]]))),
    "bfi.ply",
    "face indices",
)
simple(
    "mesh/degenerate-collinear",
    lambda c: _unc(
        c,
        obj=c.w(
            "deg.ply", ply([[0, 0, 0], [0.01, 0.01, 0.01], [0.02, 0.02, 0.02], [0.03, 0.03, 0.03]], TET_FACES)
        ),
    ),
    "deg.ply",
    "degenerate",
)
simple(
    "mesh/degenerate-point",
    lambda c: _unc(c, obj=c.w("pt.ply", ply([[0.01, 0, 0]] * 4, TET_FACES))),
    "pt.ply",
    "degenerate",
)
simple(
    "mesh/millimetres-without-scale",
    lambda c: _unc(c, obj=c.w("mm.ply", ply([[x * 1000 for x in v] for v in TET], TET_FACES))),
    "mm.ply",
    "millimetres",
    "--scale 0.001",
)
simple(
    "mesh/huge",
    lambda c: _unc(c, obj=c.w("huge.ply", ply([[x * 1e30 for x in v] for v in TET], TET_FACES))),
    "huge.ply",
    "bounding radius",
)
simple(
    "mesh/tiny",
    lambda c: _unc(c, obj=c.w("tiny.ply", ply([[x * 1e-4 for x in v] for v in TET], TET_FACES))),
    "tiny.ply",
    "below",
)
simple(
    "mesh/scale-zero",
    lambda c: _unc(c, obj=c.w("mm0.ply", ply(TET, TET_FACES)), extra=["--scale", "0"]),
    "scale",
)
simple("mesh/scale-nan", lambda c: _unc(c, extra=["--scale", "nan"]), "scale", "nan")
simple(
    "mesh/unsupported-format", lambda c: _unc(c, obj=c.w("x.xyz123", "hello")), "x.xyz123", "not supported"
)
simple(
    "mesh/render-millimetres",
    lambda c: [
        "render",
        "--out",
        str(c.root / "rmm"),
        "--objects",
        c.w("rmm.ply", ply([[x * 1000 for x in v] for v in TET], TET_FACES)),
        "--scenes",
        "1",
        "--images-per-scene",
        "1",
    ],
    "rmm.ply",
    "millimetres",
)

# -- other kosnet uncertainty arguments
simple("uncertainty/ssaa-0", lambda c: _unc(c, extra=["--ssaa", "0"]), "ssaa")
simple("uncertainty/negative-pixel-sigma", lambda c: _unc(c, extra=["--pixel-sigma", "-1"]), "pixel_sigma")
simple("uncertainty/nan-step", lambda c: _unc(c, extra=["--step-rad", "nan"]), "step_rad")
simple("uncertainty/fd-size-3", lambda c: _unc(c, extra=["--fd-size", "3"]), "--fd-size")
simple("uncertainty/bad-background", lambda c: _unc(c, extra=["--background", "red"]), "--background")


# -- images and weights (kosnet predict)
def _pred(
    c: Ctx, image: str | None = None, *, weights: str | None = None, obj: str = "mug", cam=None, extra=()
):
    return [
        "predict",
        image or c.g("image"),
        "--camera",
        cam or c.g("cam"),
        "--object",
        obj,
        "--weights",
        weights or c.g("weights"),
        "--precision",
        "fp32",
        *extra,
    ]


def _image(c: Ctx, name: str, array: np.ndarray) -> str:
    import cv2

    path = c.root / name
    assert cv2.imwrite(str(path), array)
    return str(path)


simple("image/missing", lambda c: _pred(c, str(c.root / "none.png")), "image", "none.png", "does not exist")
simple("image/not-an-image", lambda c: _pred(c, c.w("g.png", b"not a png")), "image", "g.png")
simple(
    "image/gray-1-channel",
    lambda c: _pred(c, _image(c, "gray.png", np.zeros((64, 64), np.uint8))),
    "image",
    "1 channel",
)
simple(
    "image/uint16",
    lambda c: _pred(c, _image(c, "u16.png", np.zeros((64, 64, 3), np.uint16))),
    "image",
    "uint16",
)
simple(
    "image/float32",
    lambda c: _pred(c, _image(c, "f32.tiff", np.zeros((64, 64, 3), np.float32))),
    "image",
    "float32",
)
simple(
    "image/size-differs-from-camera",
    lambda c: _pred(c, _image(c, "small.png", np.zeros((32, 48, 3), np.uint8))),
    "image",
    "64x64",
    "48x32",
)
simple(
    "image/too-small",
    lambda c: _pred(
        c,
        _image(c, "t4.png", np.zeros((4, 4, 3), np.uint8)),
        cam=c.w("cam4.json", json.dumps({**c.cam, "width": 4, "height": 4, "cx": 1.5, "cy": 1.5})),
    ),
    "image",
    "8x8",
)
simple("predict/unknown-object", lambda c: _pred(c, obj="teapot"), "object", "teapot")
simple("predict/bad-camera", lambda c: _pred(c, cam=c.w("pcam.json", json.dumps({**c.cam, "cy": "x"}))), "cy")
simple(
    "weights/missing",
    lambda c: _pred(c, weights=str(c.root / "none.safetensors")),
    "weights",
    "none.safetensors",
)


@case("weights/truncated", "weights", "sha256", "truncated")
def _(c: Ctx) -> list[str]:
    path = Path(c.weights_with("trunc"))
    path.write_bytes(path.read_bytes()[:5000])
    return _pred(c, weights=str(path))


@case("weights/truncated-with-matching-sha256", "weights", "cannot read")
def _(c: Ctx) -> list[str]:
    blob = c.good["weights"].read_bytes()[:5000]
    path = Path(c.weights_with("trunc2", sha256=hashlib.sha256(blob).hexdigest()))
    path.write_bytes(blob)
    return _pred(c, weights=str(path))


@case("weights/one-flipped-byte", "weights", "sha256", "corrupted")
def _(c: Ctx) -> list[str]:
    path = Path(c.weights_with("flip"))
    blob = bytearray(path.read_bytes())
    blob[len(blob) // 2] ^= 0x01
    path.write_bytes(bytes(blob))
    return _pred(c, weights=str(path))


@case("weights/no-sidecar", "weights", "sidecar")
def _(c: Ctx) -> list[str]:
    path = Path(c.weights_with("nosc"))
    path.with_suffix(".json").unlink()
    return _pred(c, weights=str(path))


@case("weights/sidecar-not-json", "weights", "not valid JSON")
def _(c: Ctx) -> list[str]:
    path = Path(c.weights_with("bsc"))
    path.with_suffix(".json").write_text("{")
    return _pred(c, weights=str(path))


simple(
    "weights/sidecar-bad-input-size",
    lambda c: _pred(c, weights=c.weights_with("bis", input_size="x")),
    "weights.input_size",
)
simple(
    "weights/sidecar-bad-bins",
    lambda c: _pred(c, weights=c.weights_with("bb", bins={"elevation": "x"})),
    "weights.bins",
)
simple(
    "weights/sidecar-bad-objects",
    lambda c: _pred(c, weights=c.weights_with("bo", objects="mug")),
    "weights.objects",
)
simple(
    "weights/sidecar-unknown-arch",
    lambda c: _pred(c, weights=c.weights_with("ua", arch="resnet")),
    "weights",
    "arch",
    "resnet",
)
simple(
    "weights/sidecar-other-config",
    lambda c: _pred(c, weights=c.weights_with("oc", config="paper")),
    "weights",
    "does not fit",
)


# -- command-line arguments (kosnet render, eval, train, the dispatcher)
def _render(c: Ctx, *extra: str, scenes: str = "1", ips: str = "1", objects: str = "mug") -> list[str]:
    return [
        "render",
        "--out",
        str(c.root / "r"),
        "--objects",
        objects,
        "--scenes",
        scenes,
        "--images-per-scene",
        ips,
        *extra,
    ]


simple("render/negative-scenes", lambda c: _render(c, scenes="-1"), "--scenes", "-1")
simple("render/zero-images-per-scene", lambda c: _render(c, ips="0"), "--images-per-scene")
simple("render/fractional-scenes", lambda c: _render(c, scenes="1.5"), "--scenes", "1.5")
simple("render/resolution-not-WxH", lambda c: _render(c, "--resolution", "64by64"), "--resolution", "64by64")
simple("render/resolution-zero", lambda c: _render(c, "--resolution", "0x64"), "--resolution")
simple("render/resolution-three-numbers", lambda c: _render(c, "--resolution", "64x64x3"), "--resolution")
simple("render/resolution-huge", lambda c: _render(c, "--resolution", "100000x64"), "--resolution")
simple(
    "render/shard-index-out-of-range",
    lambda c: _render(c, "--shard-index", "3", "--num-shards", "2"),
    "shard_index",
)
simple("render/zero-shards", lambda c: _render(c, "--num-shards", "0"), "num_shards")
simple("render/zero-workers", lambda c: _render(c, "--workers", "0"), "--workers")
simple("render/unknown-object", lambda c: _render(c, objects="teapot"), "object", "teapot")
simple("render/negative-seed", lambda c: _render(c, "--seed", "-1"), "seed", "[0, 4294967295]", "-1")
simple("render/seed-too-large", lambda c: _render(c, "--seed", str(2**32)), "seed", "4294967296")
simple("demo/negative-seed", lambda c: ["demo", "--out", str(c.root / "d"), "--seed", "-1"], "seed", "-1")
simple("render/duplicate-objects", lambda c: _render(c, objects="mug,mug"), "objects")
simple("render/empty-objects", lambda c: _render(c, objects=","), "objects")
simple("render/split-escapes", lambda c: _render(c, "--split", "../x"), "split")
simple("render/unknown-uncertainty", lambda c: _render(c, "--uncertainty", "guess"), "--uncertainty")
simple(
    "render/missing-backgrounds", lambda c: _render(c, "--backgrounds", str(c.root / "nobg")), "--backgrounds"
)
simple("render/missing-required", lambda c: ["render", "--out", str(c.root / "r")], "required", "--objects")
simple("main/unknown-command", lambda c: ["frobnicate"], "frobnicate")


def _train(c: Ctx, data: str | None = None, *extra: str, out: str = "tout") -> list[str]:
    return [
        "train",
        "--data",
        data or str(c.dataset),
        "--out",
        str(c.root / out),
        "--steps",
        "1",
        "--batch-size",
        "4",
        "--input-size",
        "32x32",
        "--uncertainty",
        "spike",
        "--no-progress",
        "--precision",
        "fp32",
        *extra,
    ]


def _train_args(*extra: str) -> Callable[[Ctx], list[str]]:
    def build(c: Ctx) -> list[str]:
        argv = _train(c)
        for flag in extra[::2]:  # replace defaults given again
            if flag in argv:
                i = argv.index(flag)
                del argv[i : i + 2]
        return argv + list(extra)

    return build


simple("train/negative-steps", _train_args("--steps", "-1"), "steps", "-1")
simple("train/zero-batch", _train_args("--batch-size", "0"), "batch_size")
simple("train/seed-too-large", _train_args("--seed", str(2**32)), "seed", "[0, 4294967295]")
simple("train/batch-larger-than-dataset", _train_args("--batch-size", "64"), "dataset", "64")
simple("train/input-size-not-multiple-of-8", _train_args("--input-size", "60x60"), "input_size", "60x60")
simple("train/input-size-garbage", _train_args("--input-size", "big"), "input_size")
simple("train/nan-learning-rate", _train_args("--lr", "nan"), "lr", "nan")
simple("train/zero-checkpoint-every", _train_args("--checkpoint-every", "0"), "checkpoint_every")
simple("train/zero-snapshot-every", _train_args("--snapshot-every", "0"), "snapshot_every")
simple("train/unknown-object", _train_args("--objects", "teapot"), "objects", "teapot")
simple("train/unknown-loss-head", _train_args("--loss-weight", "nose=1"), "loss_weights", "nose")
simple("train/loss-weight-not-a-number", _train_args("--loss-weight", "azimuth=lots"), "loss_weight")
simple(
    "train/missing-init",
    lambda c: _train(c, None, "--init", str(c.root / "none.safetensors")),
    "--init",
    "none.safetensors",
)
simple("train/unknown-arch", _train_args("--arch", "resnet"), "--arch")
simple(
    "eval/max-images-zero",
    lambda c: ["eval", str(c.dataset), "--weights", c.g("weights"), "--max-images", "0"],
    "--max-images",
)
simple(
    "eval/min-visib-nan",
    lambda c: ["eval", str(c.dataset), "--weights", c.g("weights"), "--min-visib", "nan"],
    "--min-visib",
)
simple(
    "eval/unknown-split",
    lambda c: ["eval", str(c.dataset), "--weights", c.g("weights"), "--split", "val"],
    "split",
    "val",
)


# -- BOP folders with missing or malformed keys (kosnet eval DATA, kosnet train --data DATA)
def _eval(c: Ctx, data: str) -> list[str]:
    return ["eval", data, "--weights", c.g("weights"), "--precision", "fp32", "--json"]


BOP_EDITS: dict[str, tuple[Callable[[Path], Any], tuple[str, ...]]] = {
    "no-folder": (lambda d: shutil.rmtree(d), ("expected a BOP dataset folder",)),
    "no-scenes": (lambda d: [shutil.rmtree(p) for p in (d / "train").iterdir() if p.is_dir()], ("split",)),
    "no-models-info": (lambda d: (d / MI).unlink(), ("models_info.json",)),
    "models-info-not-json": (lambda d: (d / MI).write_text("{"), ("models_info.json", "valid JSON")),
    "models-info-no-diameter": (_json_edit(MI, _del(("1", "diameter"))), ("models_info.json", "1.diameter")),
    "models-info-bad-symmetry": (
        _json_edit(MI, _set(("1", "symmetries_continuous"), [{"axis": [0, 0, 0], "offset": [0, 0, 0]}])),
        ("symmetries_continuous[0].axis",),
    ),
    "models-info-key-not-id": (
        _json_edit(MI, _set(("one",), {"diameter": 1.0})),
        ("models_info.json", "obj_id"),
    ),
    "objects-json-bad-name": (_json_edit("models/objects.json", _set(("1",), 5)), ("objects.json", "name")),
    "camera-json-bad-width": (_json_edit("camera.json", _set(("width",), "x")), ("camera.json", "width")),
    "scene-gt-not-json": (lambda d: (d / GT).write_text("{"), ("scene_gt.json", "valid JSON")),
    "scene-gt-a-list": (lambda d: (d / GT).write_text("[]"), ("scene_gt.json",)),
    "scene-gt-key-not-id": (_json_edit(GT, _set(("x",), [])), ("scene_gt.json", "image id")),
    "scene-gt-no-rotation": (_json_edit(GT, _del(("0", 0, "cam_R_m2c"))), ("scene_gt.json", "cam_R_m2c")),
    "scene-gt-short-rotation": (_json_edit(GT, _set(("0", 0, "cam_R_m2c"), [1, 0, 0])), ("0[0].m2c.cam_R",)),
    "scene-gt-not-a-rotation": (
        _json_edit(GT, _set(("0", 0, "cam_R_m2c"), [2, 0, 0, 0, 1, 0, 0, 0, 1])),
        ("0[0].m2c.cam_R", "rotation"),
    ),
    "scene-gt-string-translation": (
        _json_edit(GT, _set(("0", 0, "cam_t_m2c"), ["a", 0, 500])),
        ("0[0].m2c.cam_t",),
    ),
    "scene-gt-absurd-translation": (
        _json_edit(GT, _set(("0", 0, "cam_t_m2c"), [0, 0, 1e308])),
        ("0[0].m2c.cam_t", "mm"),
    ),
    "scene-gt-unknown-obj-id": (_json_edit(GT, _set(("0", 0, "obj_id"), 7)), ("0[0].obj_id", "7")),
    "scene-gt-string-obj-id": (_json_edit(GT, _set(("0", 0, "obj_id"), "mug")), ("0[0].obj_id", "integer")),
    "scene-gt-fractional-obj-id": (_json_edit(GT, _set(("0", 0, "obj_id"), 1.5)), ("0[0].obj_id", "1.5")),
    "scene-camera-no-K": (_json_edit(CAMS, _del(("0", "cam_K"))), ("scene_camera.json", "cam_K")),
    "scene-camera-short-K": (_json_edit(CAMS, _set(("0", "cam_K"), [1, 2, 3])), ("cam_K", "9")),
    "scene-camera-zero-focal": (
        _json_edit(CAMS, _set(("0", "cam_K"), [0, 0, 32, 0, 0, 32, 0, 0, 1])),
        ("cam_K", "fx"),
    ),
    "scene-camera-missing-image": (_json_edit(CAMS, _del(("1",))), ("scene_camera.json", "image 1")),
    "scene-camera-bad-depth-scale": (_json_edit(CAMS, _set(("0", "depth_scale"), "x")), ("0.depth_scale",)),
    "scene-camera-bad-width": (_json_edit(CAMS, _set(("0", "width"), "x")), ("scene_camera.json", "width")),
    "scene-camera-bad-world-rotation": (_json_edit(CAMS, _set(("0", "cam_R_w2c"), [1] * 9)), ("w2c.cam_R",)),
    "gt-info-not-parallel": (
        _json_edit(INFO, lambda doc: doc["0"].pop()),
        ("scene_gt_info.json", "parallel"),
    ),
    "gt-info-bad-visib-fract": (_json_edit(INFO, _set(("0", 0, "visib_fract"), "x")), ("visib_fract",)),
    "gt-info-bad-px-count": (_json_edit(INFO, _set(("0", 0, "px_count_visib"), "x")), ("px_count_visib",)),
    "gt-info-short-bbox": (_json_edit(INFO, _set(("0", 0, "bbox_obj"), [1, 2])), ("bbox_obj",)),
    "kos-no-kos-key": (_json_edit(KOS, _del(("0", 0, "kos"))), ("scene_kos.json", "'kos'")),
    "kos-bad-field": (_json_edit(KOS, _set(("0", 0, "kos", "radius_px"), "x")), ("scene_kos.json", "kos")),
    "kos-negative-radius": (_json_edit(KOS, _set(("0", 0, "kos", "radius_px"), -5)), ("kos.radius_px",)),
    "kos-short-information": (_json_edit(KOS, _set(("0", 0, "information"), [1, 2])), ("information",)),
    "kos-angle-stds-missing": (
        _json_edit(KOS, _set(("0", 0, "angle_stds"), {"azimuth": 1})),
        ("angle_stds",),
    ),
    "kos-negative-angle-std": (
        _json_edit(KOS, _set(("0", 0, "angle_stds", "azimuth"), -1.0)),
        ("angle_stds.azimuth",),
    ),
    "kos-string-obj-id": (_json_edit(KOS, _set(("0", 0, "obj_id"), "x")), ("scene_kos.json", "obj_id")),
    "rgb-missing": (lambda d: (d / S0 / "rgb/000000.png").unlink(), ("rgb/000000.png",)),
    "rgb-not-an-image": (lambda d: (d / S0 / "rgb/000000.png").write_bytes(b"garbage"), ("rgb/000000.png",)),
}
# kosnet eval uses the network's own object models; kosnet train reads the dataset's PLY files.
TRAIN_ONLY = {
    "ply-missing": (lambda d: (d / "models/obj_000001.ply").unlink(), ("obj_000001.ply",)),
    "ply-garbage": (
        lambda d: (d / "models/obj_000001.ply").write_bytes(b"ply\ngarbage"),
        ("obj_000001.ply",),
    ),
    "ply-nan-vertex": (
        lambda d: (d / "models/obj_000001.ply").write_text(ply([*TET[:3], ["nan"] * 3], TET_FACES)),
        ("obj_000001.ply", "finite"),
    ),
}
# Every key is exercised through both commands; eval and train share the reader, so half of the
# keys go through one and half through the other, plus a few through both.
_BOTH = {"no-models-info", "scene-gt-no-rotation", "scene-camera-no-K", "kos-negative-radius", "rgb-missing"}
for i, (name, (edit, needles)) in enumerate(BOP_EDITS.items()):
    if name in _BOTH or i % 2 == 0:
        simple(
            f"bop-eval/{name}", (lambda e, n: lambda c: _eval(c, c.bop(f"e-{n}", e)))(edit, name), *needles
        )
    if name in _BOTH or i % 2 == 1:
        simple(
            f"bop-train/{name}", (lambda e, n: lambda c: _train(c, c.bop(f"t-{n}", e)))(edit, name), *needles
        )
for name, (edit, needles) in TRAIN_ONLY.items():
    simple(f"bop-train/{name}", (lambda e, n: lambda c: _train(c, c.bop(f"t-{n}", e)))(edit, name), *needles)


# The valid inputs themselves, run in the same batch.
GOOD: dict[str, Callable[[Ctx], list[str]]] = {
    "good/fuse": lambda c: ["fuse", c.g("views")],
    "good/track": lambda c: ["track", c.g("seq")],
    "good/predict": lambda c: _pred(c),
}


# ---------------------------------------------------------------------------------------- tests
@pytest.fixture(scope="module")
def results(tmp_path_factory, good, tiny_dataset) -> dict[str, Result]:
    ctx = Ctx(tmp_path_factory.mktemp("bad"), good, tiny_dataset)
    names = [*CASES, *GOOD]
    cases = [{"argv": (CASES[n][0] if n in CASES else GOOD[n])(ctx), "timeout_s": 120} for n in names]
    return dict(zip(names, run_batch(cases), strict=True))


@pytest.mark.parametrize("name", list(CASES))
def test_bad_input_is_one_line_naming_the_field(results, name):
    res = results[name]
    assert_one_line_error(res, *CASES[name][1])
    if name.startswith("track/"):
        # Tracking streams: the frames before the bad line were answered, each as a whole JSON line.
        for line in res.stdout.splitlines():
            assert json.loads(line)["schema"] == "kos-fused/1"
    else:
        assert res.stdout == "", f"no partial output on stdout; {res}"


def test_the_good_inputs_are_accepted(results):
    """The fixtures the cases break are themselves valid (so each case fails for its one defect)."""
    for name in GOOD:
        assert results[name].returncode == 0 and results[name].stderr == "", str(results[name])
    assert json.loads(results["good/fuse"].stdout)[0]["object"] == "mug"
    assert json.loads(results["good/track"].stdout.splitlines()[0])["schema"] == "kos-fused/1"
    assert json.loads(results["good/predict"].stdout)["schema"] == "kos-detections/1"


def test_mesh_in_millimetres_loads_with_scale(good, tmp_path):
    """``kosnet uncertainty --object mm.ply --scale 0.001`` takes the model the error message asks for."""
    mm = tmp_path / "mm.ply"
    mm.write_text(ply([[x * 1000 for x in v] for v in TET], TET_FACES))
    [res] = run_batch(
        [
            {
                "argv": [
                    "uncertainty",
                    "--object",
                    str(mm),
                    "--scale",
                    "0.001",
                    "--pose",
                    str(good["pose"]),
                    "--camera",
                    str(good["cam"]),
                    "--fd-size",
                    "16",
                    "--ssaa",
                    "1",
                    "--json",
                ]
            }
        ]
    )
    assert res.returncode == 0, str(res)
    report = json.loads(res.stdout)
    assert np.all(np.isfinite(report["information"])) and np.all(np.isfinite(report["covariance"]))


def test_fork_server_matches_a_fresh_interpreter(results):
    """One case per command through a fresh ``python -m kosnet``: the same status and the same line."""
    names = [
        "fuse/all-zero-histogram",
        "track/torn-line",
        "mesh/one-nan-vertex",
        "image/gray-1-channel",
        "render/resolution-not-WxH",
        "train/input-size-not-multiple-of-8",
        "bop-eval/no-models-info",
        "main/unknown-command",
    ]
    procs = {}
    for n in names:  # three at a time: interpreter starts are mostly waiting on imports
        procs[n] = subprocess.Popen(
            [sys.executable, "-m", "kosnet", *results[n].argv],
            cwd=REPO,
            env=child_env(),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        if len(procs) % 3 == 0:
            for p in procs.values():
                p.wait(timeout=120)
    for n, p in procs.items():
        out, err = p.communicate(timeout=120)
        fresh = Result(results[n].argv, p.returncode, out, err)
        assert_one_line_error(fresh, *CASES[n][1])
        # Temporary paths differ only by name; the messages are otherwise the same.
        assert re.sub(r"\s+", " ", err.strip()) == re.sub(r"\s+", " ", results[n].stderr.strip()), n
