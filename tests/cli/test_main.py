"""The `kosnet` dispatcher: help, version and one-line errors."""

import subprocess
import sys

from kosnet.cli.main import main


def test_help_lists_every_command(capsys):
    assert main([]) == 0
    out = capsys.readouterr().out
    for name in ("demo", "render", "train", "predict", "eval", "uncertainty", "fuse", "track"):
        assert name in out


def test_console_help_runs_without_traceback():
    res = subprocess.run([sys.executable, "-m", "kosnet", "--help"], capture_output=True, text=True)
    assert res.returncode == 0
    assert "usage: kosnet" in res.stdout


def test_unknown_command_is_a_usage_error():
    res = subprocess.run([sys.executable, "-m", "kosnet", "frobnicate"], capture_output=True, text=True)
    assert res.returncode == 2
    assert "Traceback" not in res.stderr
