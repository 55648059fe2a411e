"""Kill -9 and resume gives the same bytes as an uninterrupted run; so do shards and a worker pool."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from kosnet.data.generator import RenderConfig, render_dataset

REPO = Path(__file__).resolve().parents[2]
ARGS = [
    "--objects",
    "mug",
    "--scenes",
    "3",
    "--images-per-scene",
    "2",
    "--resolution",
    "64x64",
    "--seed",
    "11",
]


def _kosnet(out: Path, *extra: str) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.Popen(
        [sys.executable, "-m", "kosnet", "render", "--out", str(out), *ARGS, *extra],
        cwd=REPO,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _files(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _assert_same(a: Path, b: Path) -> None:
    fa, fb = _files(a), _files(b)
    assert sorted(fa) == sorted(fb)
    different = [name for name in fa if fa[name] != fb[name]]
    assert not different, f"files differ: {different[:5]}"


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("uninterrupted")
    proc = _kosnet(out, "--json")
    stdout, stderr = proc.communicate(timeout=240)
    assert proc.returncode == 0, stderr
    assert '"scenes_rendered": 3' in stdout
    return out


def test_kill_and_resume_is_byte_identical(reference, tmp_path):
    out = tmp_path / "killed"
    proc = _kosnet(out)
    split = out / "train"
    seen_partial = False
    deadline = time.monotonic() + 120
    while proc.poll() is None and time.monotonic() < deadline:
        # Kill while scene 1 is being rendered: scene 0 is done and scene 1's temporary folder exists.
        if split.is_dir() and any(p.name.startswith(".000001.tmp-") for p in split.iterdir()):
            os.kill(proc.pid, signal.SIGKILL)
            seen_partial = True
            break
        time.sleep(0.005)
    proc.communicate(timeout=60)
    assert seen_partial, "the render finished before it could be interrupted"
    assert proc.returncode == -signal.SIGKILL
    assert not (split / "000001").exists() and any(p.name.startswith(".") for p in split.iterdir())
    again = _kosnet(out, "--json")
    stdout, stderr = again.communicate(timeout=240)
    assert again.returncode == 0, stderr
    assert '"scenes_skipped": 1' in stdout and '"scenes_rendered": 2' in stdout
    _assert_same(reference, out)


def test_shards_and_worker_pool_give_the_same_bytes(reference, tmp_path):
    out = tmp_path / "sharded"
    config = RenderConfig(
        out=out, objects=("mug",), scenes=3, images_per_scene=2, resolution=(64, 64), seed=11
    )
    first = render_dataset(config, shard_index=1, num_shards=2, progress=False)
    assert first.scenes_assigned == 1 and sorted(p.name for p in (out / "train").iterdir() if p.is_dir()) == [
        "000001"
    ]
    second = render_dataset(config, shard_index=0, num_shards=2, workers=2, progress=False)
    assert second.scenes_rendered == 2
    _assert_same(reference, out)


def test_a_dead_worker_fails_the_render_with_a_clear_error_instead_of_hanging(tmp_path):
    # A script without a __main__ guard: each spawned worker imports it again and dies while
    # bootstrapping. multiprocessing.Pool replaced them for ever; the render must fail and say why.
    out = tmp_path / "data"
    script = tmp_path / "unguarded.py"
    script.write_text(
        "from kosnet.data.generator import RenderConfig, render_dataset\n"
        f"render_dataset(RenderConfig(out={str(out)!r}, objects=('mug',), scenes=2, images_per_scene=1,"
        " resolution=(64, 64)), workers=2, progress=False)\n"
    )
    proc = subprocess.run(
        [sys.executable, str(script)], capture_output=True, text=True, timeout=240, cwd=tmp_path
    )
    assert proc.returncode != 0
    assert "RenderError: render workers: a worker process died" in proc.stderr
    assert 'if __name__ == "__main__"' in proc.stderr
    leftovers = [p.name for p in (out / "train").iterdir()] if (out / "train").exists() else []
    assert not [n for n in leftovers if ".tmp" in n], leftovers  # no half-written scene folders


def _children(pid: int) -> list[int]:
    """The processes whose parent is ``pid`` (Linux /proc)."""
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(entry.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize(
    "sig, status, message", [(signal.SIGTERM, 143, "terminated"), (signal.SIGKILL, -9, None)]
)
def test_a_stopped_render_leaves_no_worker_behind(tmp_path, sig, status, message):
    # SIGTERM runs the same clean-up as Ctrl-C; after a SIGKILL the kernel ends the workers
    # (PR_SET_PDEATHSIG), which would otherwise wait on their queue for ever.
    cmd = [sys.executable, "-m", "kosnet", "render", "--out", str(tmp_path / "d"), "--objects", "mug"]
    cmd += ["--scenes", "200", "--images-per-scene", "2", "--resolution", "64x64", "--workers", "2"]
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True, cwd=REPO)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not list((tmp_path / "d").glob("train/000000")):
        time.sleep(0.2)
    workers = [c for c in _children(proc.pid) if "spawn_main" in Path(f"/proc/{c}/cmdline").read_text()]
    assert len(workers) == 2, workers
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == status
    if message:
        assert err.strip().endswith(f"kosnet render: {message}"), err
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and any(_alive(w) for w in workers):
        time.sleep(0.1)
    assert not any(_alive(w) for w in workers)


def test_bad_arguments_fail_with_one_line(tmp_path):
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "kosnet",
            "render",
            "--out",
            str(tmp_path),
            "--objects",
            "spoon",
            "--scenes",
            "1",
            "--images-per-scene",
            "1",
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "spoon" in lines[0]
