"""Two-process DistributedDataParallel (gloo, CPU) under torchrun, on loopback only."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

WORKER = Path(__file__).with_name("ddp_worker.py")


def _torchrun(out: Path, steps: int) -> subprocess.CompletedProcess:
    env = dict(os.environ, GLOO_SOCKET_IFNAME="lo", OMP_NUM_THREADS="1", MASTER_ADDR="127.0.0.1")
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--standalone",
        "--nproc_per_node=2",
        str(WORKER),
        "--out",
        str(out),
        "--steps",
        str(steps),
    ]
    return subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=240)


def test_two_process_gloo_ddp(tmp_path):
    out = tmp_path / "run"
    result = _torchrun(out, 3)
    assert result.returncode == 0, result.stderr[-3000:]
    digests = [(tmp_path / f"digest.{r}").read_text().split() for r in range(2)]
    assert [d[0] for d in digests] == ["0", "1"] and all(d[1] == "3" for d in digests)
    assert digests[0][2] == digests[1][2]  # DDP kept the replicas identical
    # Rank 0 alone wrote the run's files: one line per step, no duplicates from rank 1.
    assert {p.name for p in out.iterdir()} == {
        "checkpoint.pt",
        "log.jsonl",
        "model.safetensors",
        "model.json",
    }
    lines = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in lines] == [1, 2, 3]
    # Resume under DDP continues from the checkpoint.
    result = _torchrun(out, 4)
    assert result.returncode == 0, result.stderr[-3000:]
    assert (tmp_path / "digest.0").read_text().split()[1] == "4"
    assert [json.loads(line)["step"] for line in (out / "log.jsonl").read_text().splitlines()] == [1, 2, 3, 4]
