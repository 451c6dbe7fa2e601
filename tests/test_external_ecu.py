"""`hil rig --controller external`: the plant, the CAN log and the report, driven by an ECU of
its own — the example in examples/external-ecu, written with python-can and cantools only."""
import subprocess
import sys

import numpy as np
import pytest

from suspension_hil.can import e2e
from tests.helpers.rig import HIL, PORT, ROOT, metrics, scenario_file

ECU = ROOT / "examples" / "external-ecu" / "skyhook_ecu.py"
DBC = ROOT / "dbc" / "suspension.dbc"


def _example():
    import importlib.util
    spec = importlib.util.spec_from_file_location("skyhook_ecu", ECU)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.unit
def test_the_example_ecu_imports_nothing_of_the_project_and_its_crc_is_the_contracts():
    source = ECU.read_text()
    assert "suspension_hil" not in source.replace("suspension-hil", "") and "import e2e" not in source
    crc8_p01 = _example().crc8_p01
    rng = np.random.default_rng(5)
    for frame_id in (0x100, 0x101, 0x200, 0x201):
        for _ in range(200):
            data = bytearray(rng.integers(0, 256, 8, dtype=np.uint8).tobytes())
            e2e.protect(data, frame_id, int(rng.integers(0, 15)))
            assert crc8_p01(frame_id, bytes(data)) == data[0]


@pytest.mark.rig
def test_an_external_ecu_drives_the_plant_and_the_run_folder_says_so(tmp_path):
    port = PORT + 43
    out = tmp_path / "run"
    rig = subprocess.Popen(HIL + ["rig", "--quiet", "--controller", "external", "--no-trace",
                                  "--scenario", str(scenario_file(tmp_path, port=port)),
                                  "--out", str(out)], cwd=ROOT, stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True)
    ecu = subprocess.Popen([sys.executable, str(ECU), "--dbc", str(DBC), "--interface", "hil_udp",
                            "--port", str(port)], cwd=tmp_path, stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True)
    _, rig_err = rig.communicate(timeout=240)
    _, ecu_err = ecu.communicate(timeout=60)
    assert rig.returncode == 0, rig_err
    assert "waits" in rig_err and "for an ECU" in rig_err
    assert ecu.returncode == 0 and "sensor frames answered" in ecu_err, ecu_err
    m = metrics(out)
    assert m["controller"] == "external ECU" and m["complete"] and not m["failure"]
    assert m["exit_codes"] == {"plant": 0}
    assert "controller.json" not in m["files"]                 # nothing expected of a node
    assert all(state.startswith(("present", "written")) for state in m["files"].values())
    commands = m["link"]["plant"]["received"]["ForceCommand"]
    assert commands["bad_crc"] == 0 and commands["accepted"] >= 2700, commands
    assert m["link"]["plant"]["received"]["ControllerStatus"]["accepted"] >= 20
    trace = np.load(out / "traces.npz")
    assert np.abs(trace["force"]).max() > 100.0                # the ECU's skyhook acted
    assert m["link_verdict"]["verdict"] == "clean", m["link_verdict"]
    assert (out / "report.md").read_text().startswith("# Rig run: external ECU")
