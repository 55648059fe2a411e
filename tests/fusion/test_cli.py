"""``kosnet fuse``: a JSON list of kos-fused/1 documents, one-line errors with exit status 2."""

import json
import subprocess
import sys

import numpy as np

from fusion.simulate import simulate_scene
from kosnet.schema import parse_fused


def _kosnet(*args):
    return subprocess.run(
        [sys.executable, "-m", "kosnet", *args], capture_output=True, text=True, timeout=120
    )


def test_kosnet_fuse_prints_kos_fused_documents(tmp_path, mug):
    scene = simulate_scene(mug, 3, np.random.default_rng(0))
    path = tmp_path / "views.json"
    path.write_text(json.dumps(scene.views))
    for lik in ("histogram", "gaussian"):
        proc = _kosnet("fuse", str(path), "--likelihood", lik, "--json")
        assert proc.returncode == 0, proc.stderr
        docs = json.loads(proc.stdout)
        assert [d["object"] for d in docs] == ["mug"]
        est = parse_fused(docs[0])
        assert np.linalg.norm(est.world_from_object[:3, 3] - scene.truth["mug"][:3, 3]) < 0.01
        assert len(est.views) == 3


def test_kosnet_fuse_bad_input_is_one_line_and_names_the_field(tmp_path, mug):
    scene = simulate_scene(mug, 2, np.random.default_rng(1))
    scene.views[1]["detections"][0]["center_cov_px2"] = [[1.0, 2.0], [2.0, 1.0]]
    path = tmp_path / "views.json"
    path.write_text(json.dumps(scene.views))
    proc = _kosnet("fuse", str(path))
    assert proc.returncode == 2 and proc.stdout == ""
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1
    assert (
        "views[1].detections[0].center_cov_px2: expected a symmetric positive-definite 2x2 matrix" in lines[0]
    )
    proc = _kosnet("fuse", str(tmp_path / "missing.json"))
    assert proc.returncode == 2 and "missing.json" in proc.stderr
