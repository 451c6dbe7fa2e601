"""`hil replay`: a recorded rig run's sensor frames into a controller node give the recorded
commands back for the same controller, and show the difference for another; a malformed log is
named with its line."""
import json
import subprocess

import pytest

from suspension_hil.config import ConfigError
from suspension_hil.rig.replay import read_log
from tests.helpers.rig import HIL, PORT, ROOT, rig, scenario_file


@pytest.mark.unit
def test_a_malformed_log_line_is_named_with_its_number(tmp_path):
    log = tmp_path / "can.log"
    log.write_text("(1.000000) can0 100#0011223344556677\n(1.001000) can0 101#zz\n")
    with pytest.raises(ConfigError) as err:
        read_log(log)
    assert err.value.value == f"{log}:2" and "not a candump -l line" in str(err.value)
    log.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(ConfigError, match="not a text file"):
        read_log(log)
    with pytest.raises(ConfigError, match="no such file"):
        read_log(tmp_path / "none.log")


@pytest.mark.unit
def test_a_log_without_plant_frames_is_refused(tmp_path):
    from suspension_hil.rig.replay import replay
    from suspension_hil.scenario import resolve
    log = tmp_path / "can.log"
    log.write_text("(1.000000) can0 101#0011223344556677\n")
    with pytest.raises(ConfigError, match="holds no frame the plant sends"):
        replay(read_log(log).frames, resolve({}))


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("replay")
    r, out = rig(tmp, "--scenario", str(scenario_file(tmp, port=PORT + 42)), "--no-trace")
    assert r.returncode == 0, r.stderr
    return out


def _replay(*args):
    r = subprocess.run(HIL + ["replay", *args, "--json"], cwd=ROOT, capture_output=True,
                       text=True, timeout=600)
    return r, json.loads(r.stdout) if r.stdout.strip().startswith("{") else None


@pytest.mark.rig
def test_replaying_a_rig_run_gives_its_commands_back_exactly(recorded):
    """Exactly, wherever the recorded controller was not stalled: a stall that let its sensor
    frames go stale on its own clock (a timeout, then degraded) is not in the log, so the
    replay can only agree up to there."""
    report = json.loads((recorded / "controller.json").read_text())
    stalled = report["link"]["received"]["SensorFrame"]["timeouts"]
    r, result = _replay(str(recorded / "can.log"), "--out", str(recorded / "replay"))
    assert r.returncode == 0, r.stderr
    assert result["law"] == "fapismc-designed" and result["recorded"] >= 2990
    if not stalled:
        assert result["same"], result
        assert result["identical"] == result["recorded"] == result["replayed"]
        strict, _ = _replay(str(recorded / "can.log"), "--tolerance", "0")
        assert strict.returncode == 0
    else:
        first_event = next(i for i, what in report["events"] if what.startswith("degraded"))
        first = result["first_difference"]
        assert first is None or first >= first_event - 5, (result, report["events"])
    assert (recorded / "replay" / "replay.json").is_file()


@pytest.mark.rig
def test_another_controller_replayed_shows_where_and_how_much_it_differs(recorded):
    r, result = _replay(str(recorded / "can.log"), "--controller", "lqr-comfort",
                        "--tolerance", "1.0")
    assert r.returncode == 1, r.stderr                    # commands differ by more than 1 N
    assert result["law"] == "lqr-comfort" and result["identical"] < result["recorded"] // 2
    assert result["max_abs_diff_n"] > 1.0 and result["first_difference"] is not None
