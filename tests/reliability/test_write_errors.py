"""Nothing lost: every write is atomic, a full disk is one line and leaves the earlier state intact,
and the temporary files of an interrupted run are removed on the next start.

Kill-and-resume of ``kosnet render`` is ``tests/data/test_resume.py``; of ``kosnet train``,
``test_kill_resume.py``.
"""

from __future__ import annotations

import ast
import errno
import json
import os
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from kosnet.model.weights import load_weights, read_weights_meta, save_weights, sha256_file
from kosnet.schema.jsonio import write_bytes_atomic, write_json_atomic
from kosnet.train.checkpoint import load_checkpoint, save_checkpoint

from .conftest import REPO, assert_one_line_error, leftovers, run_batch


def _fail(*_args, **_kwargs):
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


# ----------------------------------------------------------------------------- the write audit
# Every call that writes a file in kosnet/ and fusion/, and why it cannot leave a torn file behind.
# A new write call fails this test until it is added here with its reason.
AUDITED_WRITES = {
    (
        "kosnet/schema/jsonio.py",
        "write_bytes_atomic",
        "fdopen",
    ): "the atomic writer: temporary file, fsync, replace",
    ("kosnet/model/weights.py", "_stage", "fdopen"): "the atomic writer of weights and checkpoints",
    ("kosnet/train/checkpoint.py", "_torch_save", "save"): "torch.save into atomic_write's temporary file",
    (
        "kosnet/data/_io.py",
        "write_bytes",
        "open",
    ): "files inside a render scene's temporary folder, renamed whole",
    ("kosnet/data/bop.py", "write_scene", "write_bytes"): "the same, through write_scene(atomic=False)",
    ("kosnet/decode/overlay.py", "write_overlay", "savefig"): "into a BytesIO, then write_bytes_atomic",
    ("kosnet/metrics/plots.py", "_save", "savefig"): "into a BytesIO, then write_bytes_atomic",
    (
        "fusion/rerun_viz.py",
        "open_recording",
        "save",
    ): "Rerun writes NAME.rrd.partial; close() fsyncs and renames",
    (
        "kosnet/train/loop.py",
        "_train",
        "open",
    ): "log.jsonl, append-only: a torn last line is dropped on resume",
    ("kosnet/cli/main.py", "_main", "open"): "os.devnull after a broken pipe",
}
_WRITERS = {"write_text", "write_bytes", "imwrite", "savefig", "save", "savez", "savez_compressed", "tofile"}


def _write_calls() -> list[tuple[str, str, str, int]]:
    found = []
    for path in sorted([*(REPO / "kosnet").rglob("*.py"), *(REPO / "fusion").rglob("*.py")]):
        tree = ast.parse(path.read_text(), str(path))
        scope: dict[ast.AST, str] = {}
        for fn in ast.walk(tree):
            if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                for node in ast.walk(fn):
                    scope.setdefault(node, fn.name) if node is not fn else None
        for node in ast.walk(tree):
            if not isinstance(node, ast.Call):
                continue
            f = node.func
            name = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", None)
            if name in ("open", "fdopen"):
                mode = (
                    node.args[1]
                    if len(node.args) > 1
                    else next((k.value for k in node.keywords if k.arg == "mode"), None)
                )
                if not (isinstance(mode, ast.Constant) and any(m in str(mode.value) for m in "wax+")):
                    continue
            elif name not in _WRITERS:
                continue
            found.append((str(path.relative_to(REPO)), scope.get(node, "<module>"), name, node.lineno))
    return found


def test_every_file_write_is_audited():
    calls = _write_calls()
    unaudited = [c for c in calls if c[:3] not in AUDITED_WRITES]
    assert not unaudited, f"writes that are not known to be atomic: {unaudited}"
    assert {c[:3] for c in calls} <= set(AUDITED_WRITES)


# ------------------------------------------------------------------------- library: a full disk
def test_json_write_that_fails_at_the_rename_keeps_the_old_file(tmp_path, monkeypatch):
    target = tmp_path / "out.json"
    write_json_atomic(target, {"v": 1})
    monkeypatch.setattr(os, "replace", _fail)
    with pytest.raises(OSError) as info:
        write_json_atomic(target, {"v": 2})
    assert info.value.errno == errno.ENOSPC and info.value.filename == str(target)
    assert json.loads(target.read_text()) == {"v": 1}
    assert leftovers(tmp_path) == []


def test_bytes_write_that_fails_at_fsync_keeps_the_old_file(tmp_path, monkeypatch):
    target = tmp_path / "shard.png"
    write_bytes_atomic(target, b"old")
    monkeypatch.setattr(os, "fsync", lambda fd: _fail())
    with pytest.raises(OSError, match="No space left"):
        write_bytes_atomic(target, b"new")
    assert target.read_bytes() == b"old" and leftovers(tmp_path) == []


class _FullDisk:
    """A file whose writes fail with ENOSPC after ``room`` bytes."""

    def __init__(self, f, room: int) -> None:
        self.f, self.room = f, room

    def write(self, data) -> int:
        self.room -= len(data)
        if self.room < 0:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return self.f.write(data)

    def __getattr__(self, name):
        return getattr(self.f, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.f.close()


def _disk_fills_after(monkeypatch, room: int) -> None:
    import kosnet.model.weights as weights

    real = os.fdopen
    monkeypatch.setattr(
        weights.os, "fdopen", lambda fd, mode="r", *a, **k: _FullDisk(real(fd, mode, *a, **k), room)
    )


def test_checkpoint_write_on_a_full_disk_is_an_oserror_and_keeps_the_old_checkpoint(tmp_path, monkeypatch):
    path = tmp_path / "checkpoint.pt"

    def state(step, n):
        return {
            "step": step,
            "epoch": 0,
            "position": step,
            "config": {},
            "model": {"w": torch.ones(n)},
            "optimizer": {},
            "scheduler": {},
            "rng": {},
        }

    save_checkpoint(path, state(4, 10))
    _disk_fills_after(monkeypatch, 4096)
    with pytest.raises(OSError) as info:  # not torch's "unexpected pos" RuntimeError
        save_checkpoint(path, state(6, 100_000))
    assert info.value.errno == errno.ENOSPC and info.value.filename == str(path)
    monkeypatch.undo()
    assert load_checkpoint(path)["step"] == 4
    assert leftovers(tmp_path) == []


def test_weights_on_a_full_disk_keep_the_old_pair(tmp_path, monkeypatch):
    """The sidecar write fails after the weights were staged: neither file is replaced."""
    from kosnet.model import build

    path = tmp_path / "model.safetensors"
    torch.manual_seed(0)
    model = build("kosnet-kp2", "small", ("mug",))
    save_weights(model, path, input_size=(64, 64), train_command="first", data_seeds=[0])
    before = sha256_file(path)
    _disk_fills_after(monkeypatch, 10**9)  # room for the weights ...
    import kosnet.model.weights as weights

    real_stage = weights._stage

    def stage(p, write):
        if Path(p).suffix == ".json":  # ... but not for the sidecar
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(p))
        return real_stage(p, write)

    monkeypatch.setattr(weights, "_stage", stage)
    with torch.no_grad():
        next(model.parameters()).add_(1.0)
    with pytest.raises(OSError, match="No space left"):
        save_weights(model, path, input_size=(64, 64), train_command="second", data_seeds=[0])
    monkeypatch.undo()
    assert sha256_file(path) == before and read_weights_meta(path)["train_command"] == "first"
    load_weights(path)  # the pair still matches
    assert leftovers(tmp_path) == []


# ---------------------------------------------------------------------------- CLI: a full disk
def test_full_disk_in_the_cli_is_one_line_and_keeps_the_earlier_state(tmp_path, good, tiny_dataset):
    out_json = tmp_path / "pred" / "out.json"
    out_json.parent.mkdir()
    out_json.write_text('{"old": true}\n')
    run = tmp_path / "run"
    run.mkdir()
    # Leftovers of an interrupted run: the next start removes them.
    for name in (".checkpoint.pt.k1l2m3.tmp", ".model.safetensors.a1b2.tmp", ".log.jsonl.x9.tmp"):
        (run / name).write_bytes(b"partial")
    train = [
        "train",
        "--data",
        str(tiny_dataset),
        "--out",
        str(run),
        "--batch-size",
        "2",
        "--input-size",
        "32x32",
        "--uncertainty",
        "spike",
        "--no-progress",
        "--precision",
        "fp32",
        "--checkpoint-every",
        "2",
    ]
    render = [
        "render",
        "--out",
        str(tmp_path / "data"),
        "--objects",
        "mug",
        "--scenes",
        "2",
        "--images-per-scene",
        "1",
        "--resolution",
        "32x32",
        "--uncertainty",
        "spike",
    ]
    res = run_batch(
        [
            {
                "argv": [
                    "predict",
                    str(good["image"]),
                    "--camera",
                    str(good["cam"]),
                    "--object",
                    "mug",
                    "--weights",
                    str(good["weights"]),
                    "--precision",
                    "fp32",
                    "--out",
                    str(out_json),
                ],
                "enospc": {"call": "replace", "name": "out.json"},
            },
            {"argv": [*train, "--steps", "2"]},
            {"argv": [*train, "--steps", "4"], "enospc": {"call": "replace", "name": "checkpoint.pt"}},
            {"argv": render, "enospc": {"call": "rename", "name": "000001"}},
        ]
    )
    # predict: one line naming the file; the earlier document is untouched.
    assert_one_line_error(res[0], "No space left on device", str(out_json))
    assert out_json.read_text() == '{"old": true}\n' and leftovers(out_json.parent) == []
    # train: the first run finished (and removed the leftovers); the resumed one could not save its
    # checkpoint at step 4: one line, and the step-2 checkpoint and the weights are intact.
    assert res[1].returncode == 0, str(res[1])
    assert_one_line_error(res[2], "No space left on device", str(run / "checkpoint.pt"))
    assert leftovers(run) == []
    assert load_checkpoint(run / "checkpoint.pt")["step"] == 2
    assert read_weights_meta(run / "model.safetensors")["metrics"]["steps"] == 2
    load_weights(run / "model.safetensors")
    # render: scene 0 is complete and scene 1's temporary folder is gone.
    assert_one_line_error(res[3], "No space left on device")
    split = tmp_path / "data" / "train"
    assert (split / "000000" / "scene_gt.json").is_file() and not (split / "000001").exists()
    assert leftovers(tmp_path / "data") == []


# --------------------------------------------------------------------------- leftovers cleanup
def test_render_removes_stale_dataset_level_temporaries(tmp_path):
    """Temporary files of dataset-level writes older than STALE_TMP_S go; a fresh one (a concurrent
    shard may be writing it) stays. Scene folders: tests/data/test_resume.py."""
    from kosnet.data.generator import STALE_TMP_S, RenderConfig, render_dataset

    out = tmp_path / "data"
    config = RenderConfig(out=out, objects=("mug",), scenes=0, images_per_scene=1, resolution=(32, 32))
    render_dataset(config, progress=False)
    old = time.time() - 2 * STALE_TMP_S
    stale = [
        out / ".camera.json.aa11.tmp",
        out / "models" / ".objects.json.bb22.tmp",
        out / "train" / ".kosnet_render.json.cc33.tmp",
    ]
    for p in stale:
        p.write_bytes(b"torn")
        os.utime(p, (old, old))
    fresh = out / "models" / ".models_info.json.dd44.tmp"
    fresh.write_bytes(b"being written")
    render_dataset(config, progress=False)
    assert not any(p.exists() for p in stale) and fresh.exists()


def test_recording_is_published_whole_and_a_leftover_partial_is_removed(tmp_path):
    import rerun as rr

    from fusion.rerun_viz import RerunLogger, open_recording

    final = tmp_path / "demo.rrd"
    partial = tmp_path / "demo.rrd.partial"
    partial.write_bytes(b"torn recording of a killed run")
    log = RerunLogger(open_recording("reliability", save=final), save=final)
    assert not final.exists(), "nothing is published before close()"
    log.rec.log("world/points", rr.Points3D(np.zeros((3, 3))))
    assert log.close() == final
    assert final.is_file() and not partial.exists()
    from rerun.chunk import RrdReader  # the published file reads back

    assert RrdReader(str(final)).stream().collect() is not None
