"""The tree passes its linters as pyproject.toml configures them: ruff on everything, mypy
strict on the modules it lists (the list grows; it never shrinks)."""
import subprocess
import sys

import pytest

from tests.helpers.rig import ROOT

pytestmark = pytest.mark.unit


def test_ruff_finds_nothing():
    r = subprocess.run([sys.executable, "-m", "ruff", "check", "."], cwd=ROOT,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr


def test_mypy_strict_finds_nothing_in_the_typed_modules():
    r = subprocess.run([sys.executable, "-m", "mypy", "--no-incremental"], cwd=ROOT,
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "Success: no issues found in 53 source files" in r.stdout, r.stdout
