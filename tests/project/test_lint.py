"""`ruff check` over the package and the tests (pyproject.toml's [tool.ruff]): part of the test command."""

from __future__ import annotations

import shutil
import subprocess
import sys

import pytest

from helpers import REPO


def test_ruff_check_is_clean():
    exe = shutil.which("ruff")
    if exe is None:
        try:
            import ruff  # noqa: F401  (the test extra installs it: pip install -e ".[test]")
        except ImportError:
            pytest.skip("ruff is not installed (pip install -e '.[test]')")
        cmd = [sys.executable, "-m", "ruff"]
    else:
        cmd = [exe]
    p = subprocess.run([*cmd, "check", "neudon_core", "neudon_cli", "tests"], cwd=REPO, capture_output=True,
                       text=True, timeout=300)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-1000:]
