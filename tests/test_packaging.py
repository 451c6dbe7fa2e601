"""The wheel: three import names (the two nodes and the project package), the DBC inside it,
and metadata current setuptools builds without a deprecation warning."""
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.unit


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    import shutil
    out = tmp_path_factory.mktemp("wheel")
    had_build = (ROOT / "build").exists()
    # `build` shows the backend's own output, where setuptools prints its deprecations
    r = subprocess.run([sys.executable, "-m", "build", "--wheel", "--outdir", str(out), str(ROOT)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    if not had_build:                  # setuptools builds in the source tree: leave it as it was
        shutil.rmtree(ROOT / "build", ignore_errors=True)
    (path,) = out.glob("suspension_hil-*.whl")
    return path, r.stdout + r.stderr


def test_the_wheel_installs_exactly_three_import_names(wheel):
    path, _ = wheel
    names = zipfile.ZipFile(path).namelist()
    top = {n.split("/")[0] for n in names if not n.split("/")[0].endswith((".dist-info", ".data"))}
    assert top == {"plant_rt", "controller_rt", "suspension_hil"}
    assert "suspension_hil/dbc/suspension.dbc" in names


def test_the_build_raises_no_deprecation_warning(wheel):
    _, output = wheel
    assert "deprecat" not in output.lower(), output
