"""A fork server for CLI cases: ``python -m tests.reliability._runner < cases.json``.

It imports the ``kosnet`` command and the heavy libraries its sub-commands use once, then runs each
case in a forked child exactly as ``python -m kosnet ARGS`` would (``kosnet/__main__.py`` through
``runpy``): its own stdin / stdout / stderr files, its own exit status, a traceback and status 1 for
an uncaught exception, a signal for a crash. A segfault or a hang in one case shows as that case's
result, as in a real subprocess, without paying a Python and torch start per case (1-3 s each on
a 2-core machine). The whole batch is one subprocess of the test.

Input (stdin): a JSON list of cases ``{"argv": [...], "timeout_s": 120, "enospc": null}``, where
``"enospc": {"call": "replace" | "rename", "name": BASENAME}`` makes ``os.replace`` / ``os.rename``
onto a file of that name fail with ``ENOSPC`` in that case's process (a full disk at the moment a
write is published).

Output (stdout): a JSON list of ``{"returncode", "stdout", "stderr", "seconds"}``, parallel to the
input; ``returncode`` is -N for a death by signal N (as in ``subprocess``), 124 for a timeout.
"""

from __future__ import annotations

import errno
import json
import os
import signal
import sys
import tempfile
import time
from typing import Any

_PRELOAD = {
    # what each command's run() imports lazily; importing it once here makes a case cheap
    "fuse": ("fusion", "kosnet.schema.files"),
    "track": ("fusion", "kosnet.schema"),
    "uncertainty": (
        "trimesh",
        "kosnet.objects",
        "kosnet.render",
        "kosnet.schema.files",
        "kosnet.uncertainty",
    ),
    "render": ("kosnet.data.generator",),
    "predict": ("torch", "cv2", "kosnet.decode.predictor", "kosnet.decode.overlay", "kosnet.data.dataset"),
    "eval": ("torch", "kosnet.data.bop", "kosnet.decode.evaluation", "kosnet.decode.predictor"),
    # torch.optim imports torch._dynamo on first use (1.5 s here)
    "train": ("torch", "torch._dynamo", "kosnet.train.loop", "kosnet.data.dataset", "kosnet.model.weights"),
}


def _preload(commands: set[str]) -> None:
    """Import the command modules and what they use. No torch op runs here, so torch starts no
    thread pool and forking stays safe; no GL context is made (each child makes its own)."""
    import importlib

    import kosnet.cli.main as main

    for name in sorted(commands):
        if name not in main._COMMANDS:
            continue
        for module in (main._COMMANDS[name][0], *_PRELOAD.get(name, ())):
            try:
                importlib.import_module(module)
            except Exception:  # noqa: BLE001 - the case itself will report it
                pass


def _fail_on(call: str, name: str) -> None:
    """Make ``os.<call>(src, dst)`` raise ENOSPC when ``dst``'s basename is ``name``."""
    real = getattr(os, call)

    def failing(src: Any, dst: Any, *args: Any, **kwargs: Any) -> Any:
        if os.path.basename(os.fspath(dst)) == name:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(src, dst, *args, **kwargs)

    setattr(os, call, failing)


def _child(case: dict[str, Any], out_path: str, err_path: str) -> None:
    """Run one case in this (forked) process and ``os._exit`` with its status. Never returns."""
    code = 1
    try:
        import runpy
        import traceback

        null = os.open(os.devnull, os.O_RDONLY)
        os.dup2(null, 0)
        for fd, path in ((1, out_path), (2, err_path)):
            f = os.open(path, os.O_WRONLY | os.O_TRUNC)
            os.dup2(f, fd)
            os.close(f)
        if case.get("enospc"):
            _fail_on(case["enospc"]["call"], case["enospc"]["name"])
        sys.argv = ["kosnet", *case["argv"]]
        try:
            runpy.run_module("kosnet", run_name="__main__", alter_sys=True)
            code = 0
        except SystemExit as exc:  # what the interpreter does with sys.exit()
            if exc.code is None or isinstance(exc.code, int):
                code = exc.code or 0
            else:
                print(exc.code, file=sys.stderr)
                code = 1
        except BaseException:  # noqa: BLE001 - what the interpreter does with an uncaught exception
            traceback.print_exc()
            code = 1
        sys.stdout.flush()
        sys.stderr.flush()
    finally:
        os._exit(code)


def _wait(pid: int, deadline: float) -> int:
    """The exit status of ``pid`` (subprocess style), 124 after ``deadline``."""
    while True:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            return -os.WTERMSIG(status) if os.WIFSIGNALED(status) else os.WEXITSTATUS(status)
        if time.monotonic() > deadline:
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
            return 124
        time.sleep(0.002)


def run_cases(cases: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Run every case in its own forked process; one result dict per case."""
    _preload({a for c in cases for a in c["argv"][:3] if not a.startswith("-")})
    results = []
    with tempfile.TemporaryDirectory(prefix="kosnet-cli-") as tmp:
        for i, case in enumerate(cases):
            out_path, err_path = os.path.join(tmp, f"{i}.out"), os.path.join(tmp, f"{i}.err")
            for p in (out_path, err_path):
                open(p, "w").close()  # noqa: SIM115
            sys.stdout.flush()
            sys.stderr.flush()
            t0 = time.monotonic()
            pid = os.fork()
            if pid == 0:  # pragma: no cover - the child ends in os._exit
                _child(case, out_path, err_path)
            rc = _wait(pid, t0 + float(case.get("timeout_s", 120.0)))
            with open(out_path, encoding="utf-8", errors="replace") as f:
                out = f.read()
            with open(err_path, encoding="utf-8", errors="replace") as f:
                err = f.read()
            results.append({"returncode": rc, "stdout": out, "stderr": err, "seconds": time.monotonic() - t0})
    return results


if __name__ == "__main__":
    sys.stdout.write(json.dumps(run_cases(json.loads(sys.stdin.read()))))
