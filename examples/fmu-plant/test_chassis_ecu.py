"""An ECU team's own test of their damper ECU on the rig, through suspension-hil's pytest
plugin (the `hil_rig` fixture): their DBC, their mapping, the plant as an FMU. Run with
`pytest examples/fmu-plant` after `bash examples/fmu-plant/run.sh` built quarter_car.fmu."""
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).parent
ECU = HERE.parent / "external-ecu" / "skyhook_ecu.py"


def test_the_damper_ecu_keeps_the_body_calm_on_iso_c(hil_rig):
    port = "43317"
    ecu = subprocess.Popen([sys.executable, str(ECU), "--dbc", str(HERE / "chassis.dbc"),
                            "--interface", "hil_udp", "--port", port,
                            "--sensor", "ChassisSensors:BodyAccel",
                            "--command", "DamperDemand:ForceDemand", "--echo", "",
                            "--set", "DemandMode=1", "--status", "", "--plant-status", ""])
    try:
        run = hil_rig(HERE / "scenario.toml", "--dbc", HERE / "chassis.dbc", "--map",
                      HERE / "map.toml", "--controller", "external", "--port", port,
                      "--no-trace", "--duration", "4")
    finally:
        ecu.wait(60)
    assert run.ok, run.failure
    assert all(c["state"] == "pass" for c in run.checks), run.checks
    assert run.metrics["link_verdict"]["verdict"] == "clean"
    assert run.metrics["signals"]["signals.ChassisSensors.BodyAccel.rms"] > 0.1
