"""The documentation: the README a newcomer reads first, and the site of pages under docs/, built
strict (mkdocs.yml) so that a broken link, a page left out of the nav or an API entry whose
module does not import fails here."""
from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
MKDOCS = [sys.executable, "-m", "mkdocs", "build", "--strict"]
QUIET = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}      # not --quiet: it hides the warnings
pytestmark = pytest.mark.unit


def _config(tmp_path: Path, docs: Path) -> Path:
    """mkdocs.yml as the project has it, reading `docs` and writing into tmp_path."""
    config = yaml.safe_load((ROOT / "mkdocs.yml").read_text())
    config["docs_dir"], config["site_dir"] = str(docs), str(tmp_path / "site")
    for plugin in config["plugins"]:
        if isinstance(plugin, dict) and "mkdocstrings" in plugin:
            plugin["mkdocstrings"]["handlers"]["python"]["paths"] = [str(ROOT)]
    path = tmp_path / "mkdocs.yml"
    path.write_text(yaml.safe_dump(config, sort_keys=False))
    return path


def test_the_readme_gives_the_purpose_and_both_commands_first_in_under_300_lines():
    readme = (ROOT / "README.md").read_text()
    lines = readme.splitlines()
    assert len(lines) < 300, len(lines)
    first_screen = "\n".join(lines[:45])
    assert "active vehicle suspension over CAN" in first_screen
    assert "bash tools/run.sh rig --scenario scenarios/rig_iso_c.toml --out runs/rig" in first_screen
    assert "bash tools/setup.sh && .venv/bin/python -m pytest" in first_screen
    for target in re.findall(r"\]\((docs/[^)#]+)", readme):          # the map of the docs
        assert (ROOT / target).is_file(), target


def test_every_page_is_in_the_site_and_it_builds_strict(tmp_path):
    config = yaml.safe_load((ROOT / "mkdocs.yml").read_text())
    listed = set()

    def walk(entries):
        for entry in entries:
            for value in entry.values():
                walk(value) if isinstance(value, list) else listed.add(value)
    walk(config["nav"])
    pages = {str(p.relative_to(ROOT / "docs")) for p in (ROOT / "docs").rglob("*.md")}
    assert pages == listed, (pages - listed, listed - pages)
    r = subprocess.run(MKDOCS + ["-f", str(_config(tmp_path, ROOT / "docs"))], cwd=ROOT,
                       env=QUIET, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    api = (tmp_path / "site" / "api" / "index.html").read_text()
    for name in ("RigOutcome", "LinkVerdict", "CheckResult", "Codec", "HilRun"):
        assert name in api, name


def test_a_broken_link_fails_the_build(tmp_path):
    docs = tmp_path / "docs"
    shutil.copytree(ROOT / "docs", docs)
    page = docs / "rig.md"
    page.write_text(page.read_text() + "\nSee [the missing page](no-such-page.md).\n")
    r = subprocess.run(MKDOCS + ["-f", str(_config(tmp_path, docs))], cwd=ROOT,
                       env=QUIET, capture_output=True, text=True, timeout=300)
    assert r.returncode != 0 and "no-such-page.md" in r.stderr, r.stderr[-3000:]
