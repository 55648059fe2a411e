"""Helpers and shared fixtures of the reliability tests (docs/reliability.md).

``run_batch`` runs many ``kosnet`` invocations through one fork-server subprocess
(:mod:`tests.reliability._runner`): each case is its own process, started from an interpreter that
has already imported the command, so a case costs milliseconds instead of a Python and torch start.
``kosnet`` runs the real ``sys.executable -m kosnet`` (``test_cli_bad_input`` checks that both give
the same exit status and stderr).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]


def child_env() -> dict[str, str]:
    """The environment of every child: the checkout importable, one BLAS / OpenMP thread (keeps a
    loaded 2-core machine usable, and makes training runs bit-for-bit comparable)."""
    path = os.pathsep.join(p for p in (str(REPO), os.environ.get("PYTHONPATH", "")) if p)
    return dict(os.environ, PYTHONPATH=path, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")


@dataclass(frozen=True)
class Result:
    """What one ``kosnet`` run did."""

    argv: tuple[str, ...]
    returncode: int
    stdout: str
    stderr: str
    seconds: float = 0.0

    def __str__(self) -> str:
        return f"kosnet {' '.join(self.argv)} -> {self.returncode}\nstderr: {self.stderr!r}"


def run_batch(cases: list[dict[str, Any]], timeout_s: float = 300.0) -> list[Result]:
    """Run ``[{"argv": [...], ...}]`` in one fork-server subprocess; one :class:`Result` per case."""
    proc = subprocess.run(
        [sys.executable, "-m", "tests.reliability._runner"],
        input=json.dumps(cases),
        capture_output=True,
        text=True,
        cwd=REPO,
        env=child_env(),
        timeout=timeout_s,
    )
    assert proc.returncode == 0, f"the case runner itself failed:\n{proc.stderr[-3000:]}"
    out = json.loads(proc.stdout)
    return [
        Result(tuple(c["argv"]), r["returncode"], r["stdout"], r["stderr"], r["seconds"])
        for c, r in zip(cases, out, strict=True)
    ]


def kosnet(*args: str, timeout_s: float = 180.0) -> Result:
    """``sys.executable -m kosnet ARGS`` in a fresh interpreter."""
    proc = subprocess.run(
        [sys.executable, "-m", "kosnet", *args],
        capture_output=True,
        text=True,
        cwd=REPO,
        env=child_env(),
        timeout=timeout_s,
    )
    return Result(tuple(args), proc.returncode, proc.stdout, proc.stderr)


def assert_one_line_error(res: Result, *needles: str, status: int = 2) -> str:
    """Exit ``status``, no traceback, exactly one line on stderr that holds every needle."""
    assert "Traceback" not in res.stderr, str(res)
    assert res.returncode == status, str(res)
    text = res.stderr.rstrip("\n")
    lines = text.split("\n")
    assert len(lines) == 1 and "\r" not in text and text.strip(), f"expected one line on stderr; {res}"
    for needle in needles:
        assert needle in lines[0], f"{needle!r} not in the message; {res}"
    return lines[0]


def leftovers(folder: Path) -> list[str]:
    """Temporary files and folders of interrupted writes under ``folder``."""
    return sorted(
        str(p.relative_to(folder))
        for p in folder.rglob("*")
        if p.name.endswith((".tmp", ".partial")) or ".tmp-" in p.name
    )


# ------------------------------------------------------------------------------------ fixtures
@pytest.fixture(scope="session")
def good(tmp_path_factory) -> dict[str, Path]:
    """Valid inputs for every command: camera, pose, views, sequence, image, random weights."""
    import cv2
    import torch

    from kosnet.model import build
    from kosnet.model.weights import save_weights
    from kosnet.schema.examples import example_view_doc

    d = tmp_path_factory.mktemp("good")
    cam = {"fx": 60.0, "fy": 60.0, "cx": 31.5, "cy": 31.5, "width": 64, "height": 64}
    (d / "cam.json").write_text(json.dumps(cam))
    pose = {"cam_from_object": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.5], [0, 0, 0, 1]]}
    (d / "pose.json").write_text(json.dumps(pose))
    doc = example_view_doc(1)
    (d / "views.json").write_text(json.dumps([doc, doc]))
    (d / "seq.jsonl").write_text(json.dumps({"t": 0.0, "views": [doc]}) + "\n")
    image = np.random.default_rng(0).integers(0, 255, (64, 64, 3), dtype=np.uint8)
    assert cv2.imwrite(str(d / "image.png"), image)
    torch.manual_seed(0)
    model = build("kosnet-kp2", "small", ("mug",))
    save_weights(model, d / "weights.safetensors", input_size=(64, 64), train_command="t", data_seeds=[0])
    return {
        "dir": d,
        "cam": d / "cam.json",
        "pose": d / "pose.json",
        "views": d / "views.json",
        "seq": d / "seq.jsonl",
        "image": d / "image.png",
        "weights": d / "weights.safetensors",
    }


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory) -> Path:
    """``kosnet render --scenes 2 --images-per-scene 2 --resolution 64x64 --uncertainty spike``."""
    out = tmp_path_factory.mktemp("tiny") / "data"
    res = kosnet(
        "render",
        "--out",
        str(out),
        "--objects",
        "mug",
        "--scenes",
        "2",
        "--images-per-scene",
        "2",
        "--resolution",
        "64x64",
        "--uncertainty",
        "spike",
        "--seed",
        "3",
        "--json",
    )
    assert res.returncode == 0, str(res)
    return out
