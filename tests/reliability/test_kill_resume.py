"""``kosnet train`` killed with SIGKILL at random points and resumed ends with the same weights as a
run that never stopped (1e-5), the same per-step log, and no temporary files.

One kill lands while a checkpoint is being written (its temporary file exists), the other at a
random step; the points are drawn from a seeded generator and printed, so a failure can be replayed.
The render counterpart is ``tests/data/test_resume.py``.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from safetensors.torch import load_file

from kosnet.train.checkpoint import load_checkpoint

from .conftest import REPO, child_env, leftovers

STEPS = 12
SEED = 20241215


def _train(data: Path, out: Path) -> subprocess.Popen:
    argv = [
        "train",
        "--data",
        str(data),
        "--out",
        str(out),
        "--config",
        "small",
        "--steps",
        str(STEPS),
        "--checkpoint-every",
        "2",
        "--input-size",
        "64x64",
        "--batch-size",
        "2",
        "--uncertainty",
        "spike",
        "--precision",
        "fp32",
        "--seed",
        "5",
        "--no-progress",
        "--json",
    ]
    return subprocess.Popen(
        [sys.executable, "-m", "kosnet", *argv],
        cwd=REPO,
        env=child_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _logged_steps(out: Path) -> int:
    try:
        return sum(1 for line in (out / "log.jsonl").read_text().splitlines() if line.endswith("}"))
    except OSError:
        return 0


def _kill_when(proc: subprocess.Popen, ready, timeout_s: float = 120.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while proc.poll() is None and time.monotonic() < deadline:
        if ready():
            os.kill(proc.pid, signal.SIGKILL)
            proc.communicate(timeout=60)
            return True
        time.sleep(0.002)
    proc.communicate(timeout=60)
    return False


def _log(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]


def test_sigkill_at_random_points_then_resume_matches_an_uninterrupted_run(tmp_path, tiny_dataset):
    rng = np.random.default_rng(SEED)
    nth_write = int(rng.integers(1, 4))  # kill during the 1st, 2nd or 3rd checkpoint write
    kill_step = int(rng.integers(nth_write * 2 + 2, STEPS - 1))  # then after this many steps are logged
    delay_s = float(rng.uniform(0.0, 0.2))
    print(f"kill points: during checkpoint write {nth_write}, then at step {kill_step} + {delay_s:.3f} s")

    reference = tmp_path / "reference"
    ref = _train(tiny_dataset, reference)  # runs alongside the interrupted one (one thread each)
    out = tmp_path / "killed"

    # Kill 1: while the nth checkpoint's temporary file exists.
    proc = _train(tiny_dataset, out)
    seen = set()

    def writing_checkpoint() -> bool:
        if out.is_dir():
            for p in out.glob(".checkpoint.pt.*.tmp"):
                seen.add(p.name)
        return len(seen) >= nth_write and any(out.glob(".checkpoint.pt.*.tmp"))

    assert _kill_when(proc, writing_checkpoint), "the run ended before its checkpoint write was caught"
    assert proc.returncode == -signal.SIGKILL
    assert any(out.glob(".checkpoint.pt.*.tmp")), "the kill left the temporary checkpoint behind"
    if (out / "checkpoint.pt").exists():  # the previous checkpoint, whole
        assert load_checkpoint(out / "checkpoint.pt")["step"] == 2 * (nth_write - 1)

    # Kill 2: at a random step of the resumed run.
    proc = _train(tiny_dataset, out)
    started = time.monotonic()

    def reached_step() -> bool:
        return _logged_steps(out) >= kill_step and time.monotonic() - started > delay_s

    assert _kill_when(proc, reached_step), "the run ended before the second kill"
    assert proc.returncode == -signal.SIGKILL
    assert not (out / "model.safetensors").exists()
    resumed_at = load_checkpoint(out / "checkpoint.pt")["step"]
    assert 2 * (nth_write - 1) <= resumed_at <= kill_step + 1

    # Resume to the end.
    proc = _train(tiny_dataset, out)
    stdout, stderr = proc.communicate(timeout=240)
    assert proc.returncode == 0, stderr
    summary = json.loads(stdout)
    assert summary["step"] == STEPS and summary["resumed_from"] == resumed_at
    ref_out, ref_err = ref.communicate(timeout=240)
    assert ref.returncode == 0, ref_err
    assert json.loads(ref_out)["resumed_from"] == 0

    # Same weights, same per-step losses, nothing left over.
    a, b = load_file(str(reference / "model.safetensors")), load_file(str(out / "model.safetensors"))
    assert sorted(a) == sorted(b)
    worst = max(float((a[k].double() - b[k].double()).abs().max()) for k in a if a[k].numel())
    assert worst <= 1e-5, f"largest weight difference {worst:g}"
    log_ref, log_out = _log(reference), _log(out)
    assert [r["step"] for r in log_out] == list(range(1, STEPS + 1)), "every step logged exactly once"
    assert np.allclose([r["loss"] for r in log_out], [r["loss"] for r in log_ref], rtol=1e-5, atol=1e-6)
    assert leftovers(out) == [], "the resumed run removed the temporary files of the killed ones"


def test_sigterm_checkpoints_the_step_reached_and_the_run_resumes_to_the_same_end(tmp_path, tiny_dataset):
    # A scheduler's pre-emption sends SIGTERM: the run must save where it is (not only the last
    # periodic checkpoint), say so, exit with 143, and resume.
    out = tmp_path / "terminated"
    proc = _train(tiny_dataset, out)
    deadline = time.monotonic() + 120
    while proc.poll() is None and _logged_steps(out) < 3 and time.monotonic() < deadline:
        time.sleep(0.01)
    proc.send_signal(signal.SIGTERM)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 143, stderr
    assert stderr.strip().endswith("kosnet train: terminated; run the same command again to resume")
    saved = load_checkpoint(out / "checkpoint.pt")["step"]
    assert saved == _logged_steps(out) >= 3  # the step reached, whatever the checkpoint interval
    assert leftovers(out) == []
    proc = _train(tiny_dataset, out)
    stdout, stderr = proc.communicate(timeout=240)
    assert proc.returncode == 0, stderr
    summary = json.loads(stdout)
    assert summary["step"] == STEPS and summary["resumed_from"] == saved
