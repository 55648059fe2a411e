"""Package imports stay light: no torch, moderngl or rerun at import (DESIGN section 2)."""

import subprocess
import sys

import pytest

HEAVY = ("torch", "moderngl", "rerun")


@pytest.mark.parametrize(
    "statement",
    [
        "import kosnet",
        "import kosnet.geometry, kosnet.objects, kosnet.schema, kosnet.metrics",
        "import kosnet.cli.main",
        "import fusion, fusion.rerun_viz",
    ],
)
def test_import_is_light(statement):
    code = f"{statement}\nimport sys\nprint(','.join(m for m in {HEAVY!r} if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "", f"{statement!r} imported {out.stdout.strip()}"
