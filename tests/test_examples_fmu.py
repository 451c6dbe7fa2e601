"""The FMU plant example as its README says to run it (`bash examples/fmu-plant/run.sh`): the
quarter car exported as an FMU, on the example's own DBC and mapping, against the skyhook ECU
told that DBC's names; and the example's own pytest file through the project's pytest plugin,
as an ECU team would run it in their repository."""
import json
import os
import subprocess
import sys

import can
import pytest
from asammdf import MDF

from tests.helpers.rig import PORT, ROOT, parse_log

pytestmark = pytest.mark.rig
EXAMPLE = ROOT / "examples" / "fmu-plant"


def test_the_fmu_plant_example_runs_in_one_command(tmp_path):
    """With desk logs asked for: on the user's contract they hold every frame of can.log, and
    the MF4 decodes with the example's own DBC."""
    out = tmp_path / "run"
    r = subprocess.run(["bash", str(EXAMPLE / "run.sh"), str(out), "--log", "bus.blf",
                        "--log", "bus.mf4"], cwd=ROOT, capture_output=True,
                       text=True, timeout=300, env={**os.environ, "PORT": str(PORT + 90),
                                                    "PYTHON": sys.executable})
    assert r.returncode == 0, r.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["link_verdict"]["verdict"] == "clean" and m["complete"], m["failure"]
    assert [c["state"] for c in m["checks"]] == ["pass", "pass"]
    assert m["fmu"]["fmi_version"] == "2.0" and m["fmu"]["cycles"] == 10000
    assert "sensor frames answered" in r.stderr
    reference = parse_log(out / "can.log")
    assert len(reference) >= 20000
    for name in ("bus.blf", "bus.mf4"):
        frames = [(msg.arbitration_id, bytes(msg.data)) for msg in can.LogReader(str(out / name))]
        assert frames == reference, name
    decoded = MDF(str(out / "bus.mf4")).extract_bus_logging(
        {"CAN": [(str(EXAMPLE / "chassis.dbc"), 0)]})
    names = {ch.name for group in decoded.groups for ch in group.channels}
    assert {"BodyAccel", "ForceDemand"} <= names, sorted(names)[:20]


def test_an_ecu_teams_test_runs_through_the_pytest_plugin(tmp_path):
    subprocess.run([sys.executable, "-m", "suspension_hil.cli", "export-fmu",
                    str(EXAMPLE / "quarter_car.fmu")], cwd=ROOT, check=True, capture_output=True)
    r = subprocess.run([sys.executable, "-m", "pytest", str(EXAMPLE), "-p",
                        "no:cacheprovider", "--rootdir", str(EXAMPLE), "--hil-timeout", "240"],
                       cwd=tmp_path, capture_output=True, text=True, timeout=400)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    assert "1 passed" in r.stdout, r.stdout[-2000:]
