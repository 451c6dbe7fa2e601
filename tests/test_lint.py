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
    assert "Success: no issues found in 64 source files" in r.stdout, r.stdout


# A function worse than radon's C is one a newcomer cannot hold in mind: none is left (the
# batched kernel's one loop became suspension_hil.kernel's functions, issue 25).


def test_no_function_of_the_packages_is_worse_than_radon_c():
    import json
    r = subprocess.run([sys.executable, "-m", "radon", "cc", "-j", "-n", "D", "suspension_hil",
                        "controller_rt", "plant_rt", "tools"], cwd=ROOT, capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    found = {(path, block["name"]) for path, blocks in json.loads(r.stdout).items()
             for block in blocks}
    assert found == set(), sorted(found)
