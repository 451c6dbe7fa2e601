"""What the run folder says is what happened, against an attacker and a clumsy user on the same
host: forged status frames that stop the controller or start the plant, a second rig on the
same port, a node stopped from outside, a loaded machine under four desk logs, a full disk and
a signal while the folder is written. Each case is a live rig (two node processes and the
launcher) with a third party on its bus, asserting the verdict and the exit code.
(tests/test_rig_reliability.py holds the earlier cases: garbage, bad CRCs, replays, racing
spoofers, signals at random moments, kills.)"""
import json
import os
import signal
import subprocess
import sys
import time

import can
import numpy as np
import pytest

from suspension_hil.runtime.lifecycle import Mode
from tests.helpers.rig import (PORT, Follower, codec, frame, iso_c_scenario, metrics, node_pid,
                               parse_log, rig, scenario_file, start_rig, wait_for)

pytestmark = pytest.mark.rig


def _mode(msg, name, signal_name):
    d = codec().decode(msg.arbitration_id, bytes(msg.data))
    return int(d.values[signal_name]) if d.name == name and d.values else None


def test_two_forged_stop_requests_fail_the_run_and_name_the_controllers_early_stop(tmp_path):
    """Two PlantStatus frames saying stopped, CRCs right, with the plant's next two counters,
    sent right after a real one a second into the run: the controller stops (the contract's
    stop request), the plant runs on in fail-safe; the run fails naming the early stop and
    the frames it came in, whatever the link verdict says."""
    port = PORT + 60
    heard = {"active": 0}

    def answer(msg):
        if _mode(msg, "PlantStatus", "PlantMode") != Mode.ACTIVE:
            return None
        heard["active"] += 1
        if heard["active"] < 10:                 # a second of the run first
            return None
        c = msg.data[1] & 0x0F
        return [frame("PlantStatus", {"PlantMode": int(Mode.STOPPED)}, counter=(c + i) % 15)
                for i in (1, 2)]
    out = tmp_path / "run"
    with Follower(port, out, answer, 1) as forger:
        r, out = rig(tmp_path, "--scenario", str(scenario_file(tmp_path, port=port)),
                     "--duration", "4", "--no-trace")
    assert forger.sent == 1
    m = metrics(out)
    assert r.returncode == 1 and m["failure"], (r.returncode, m["failure"])
    ctrl = m["lives"]["controller"]
    assert ctrl["stopped_by"] == "peer stopped" and len(ctrl["stop_request"]) == 2
    assert [f["id"] for f in ctrl["stop_request"]] == ["0x200", "0x200"]
    assert ctrl["stopped_s"] < m["lives"]["plant"]["run_ended_s"] - 1.0
    assert "the controller stopped at plant cycle" in m["failure"], m["failure"]
    assert "0x200#" in m["failure"]
    assert r.returncode == 1, (r.returncode, m["failure"])


def test_a_forged_controller_status_in_the_wait_phase_starts_nothing(tmp_path):
    """A ControllerStatus saying active, CRC right, sent while the plant waits and before the
    controller is up: the plant's run starts only on a command answering its wait frames, so
    the controller answers (nearly) every cycle of the run and the plant's start signal is
    that command. The forged frame is in the plant's receive counts.

    Its moment is a race the test does not control: the plant's first wait status before any
    frame of the controller. With its designs cached the controller can come up first (seen
    in CI: no forgery sent), so up to three rigs are run until one gives the forger its
    moment, and the test says so if none did."""
    for port in (PORT + 61, PORT + 66, PORT + 67):
        seen = {"controller": False}

        def answer(msg):
            if msg.arbitration_id in (0x101, 0x201):
                seen["controller"] = True
            if seen["controller"] or _mode(msg, "PlantStatus", "PlantMode") != Mode.WAIT:
                return None
            # counter 14, the one before the controller's first (0): the forgery is judged
            # only as the frame it is. With the controller's own first counter it is a second
            # sender when the controller comes up within half a status cycle of it, and the
            # plant then rightly holds its fail-safe all run
            return frame("ControllerStatus", {"CtrlMode": int(Mode.ACTIVE),
                                              "CtrlEstimatorValid": 1}, counter=14)
        out = tmp_path / f"run{port}"
        with Follower(port, out, answer, 1, early=True) as forger:
            r, out = rig(tmp_path, "--scenario", str(scenario_file(tmp_path, port=port)),
                         "--no-trace", name=f"run{port}")
        if forger.sent:
            break
    assert forger.sent == 1, "in three rigs the controller was up before the plant's first " \
                             "wait status: the forgery never had its moment"
    m = metrics(out)
    plant = json.loads((out / "plant.json").read_text())
    answered = m["lifecycle"]["controller"]["frames_answered"]
    assert answered >= 0.95 * plant["cycles"], (answered, plant["cycles"])
    assert plant["commands_applied"] >= 0.95 * plant["cycles"]
    assert plant["start_signal"]["frame"] == "ForceCommand", plant["start_signal"]
    sent = m["link"]["controller"]["sent"]["ControllerStatus"]
    logged = [d for fid, d in parse_log(out / "can.log") if fid == 0x201]
    assert len(logged) == sent + 1                     # the forged one is on the record
    assert r.returncode in (0, 1) and "Traceback" not in r.stderr


def test_a_node_stopped_from_outside_fails_the_run_with_its_cycle(tmp_path):
    """SIGTERM to the plant node alone (not through the launcher): it stops cleanly, exit 0,
    and so does the controller on its stop request; the run still fails, naming the cycle."""
    proc, out = start_rig(tmp_path, 30, port=PORT + 62)
    os.kill(node_pid(out, "plant"), signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    m = metrics(out)
    assert m["exit_codes"] == {"controller": 0, "plant": 0}, m["exit_codes"]
    assert "the plant stopped at cycle" in m["failure"] and "of 30000" in m["failure"]
    assert proc.returncode == 1, err


def test_a_second_rig_on_the_same_port_fails_both_runs_as_compromised(tmp_path):
    """Two rigs started on one port: each node hears the other rig's frames of its messages.
    Each rig's commands carry its run identity (CmdRunId, from its launcher), so a plant takes
    the other rig's commands for another rig's from the first one (or its controller finds a
    second sender first and says so) and holds its fail-safe; its controller, told so in
    PlantStatus, holds its degraded state; both runs fail as compromised, exit 1. (Before, the first rig's plant took 919 of the other
    rig's commands with no safe state.)"""
    port = PORT + 63
    first, out1 = start_rig(tmp_path, 6, port=port, name="first", wait=False)
    second, out2 = start_rig(tmp_path, 6, port=port, name="second", wait=False)
    for proc, out in ((first, out1), (second, out2)):
        _, err = proc.communicate(timeout=180)
        m = metrics(out)
        assert m["link_verdict"]["verdict"] == "compromised: second sender", m["link_verdict"]
        assert proc.returncode == 1 and "Traceback" not in err
        assert m["link"]["plant"]["received"]["ForceCommand"]["other_rig"] > 0
        plant = json.loads((out / "plant.json").read_text())
        caught = next(i for i, what in plant["events"] if what.endswith("fail-safe held"))
        trace = np.load(out / "plant_trace.npz")
        assert np.all(trace["fail_safe"][caught:] == 1) and np.all(trace["force_used"][caught:] == 0)
        ctrl = json.loads((out / "controller.json").read_text())
        assert any("compromised" in what or "another rig" in what or "second sender" in what
                   for _, what in ctrl["events"]), ctrl["events"][-5:]


def _counter(msg) -> int:
    return msg.data[1] & 0x0F


def _trailed(tmp_path, port, answer, node, message):
    """4 s of ISO C with lqr-comfort (forces of a few hundred newtons, far from any limit)
    with a spoofer answering what it hears; the run folder, after the spoofer's first two
    frames were sent, its receiver's second sender counted and the run failed compromised."""
    path = iso_c_scenario(tmp_path, port)
    out = tmp_path / "run"
    with Follower(port, out, answer, 200) as spoofer:
        r, out = rig(tmp_path, "--scenario", str(path), "--no-trace")
    m = metrics(out)
    counts = m["link"][node]["received"][message]
    assert counts["second_sender"] >= 1 and spoofer.sent >= 2, (counts, spoofer.sent)
    assert m["link_verdict"]["verdict"] == "compromised: second sender"
    assert r.returncode == 1 and "Traceback" not in r.stderr
    return out


def test_a_command_spoofer_trailing_the_controller_is_caught_by_its_second_frame(tmp_path):
    """Right after each real command it hears, the spoofer sends a 3000 N command with the
    next counter, its CRC right: the real command then repeats the spoofer's counter. Before,
    the monitor took that for a stuck counter and all 200 spoofs acted; now the frame rate,
    twice one sender's, names a second sender by the spoofer's second frame, and the plant
    holds its fail-safe. At most two spoofed commands are taken, and at most three cycles
    apply one: the plant holds the last command it took through a cycle whose frame it
    refused, and a spoofer answering late puts its frame in the cycle after the genuine one
    (CI saw 3 such cycles once, this host 0 to 2 in 12 runs)."""
    port = PORT + 124

    def answer(msg):
        if msg.arbitration_id != 0x101 or msg.data[4] & 0x0F != int(Mode.ACTIVE):
            return None
        return frame("ForceCommand", {"Force": 3000.0, "CmdMode": int(Mode.ACTIVE),
                                      "CmdEchoCounter": msg.data[1] >> 4},
                     counter=(_counter(msg) + 1) % 15)
    out = _trailed(tmp_path, port, answer, "plant", "ForceCommand")
    trace = np.load(out / "plant_trace.npz")
    events = json.loads((out / "plant.json").read_text())["events"]
    caught = next(i for i, what in events if what.startswith("second sender of ForceCommand"))
    assert np.all(trace["fail_safe"][caught:] == 1) and np.all(trace["force_used"][caught:] == 0)
    assert np.sum(np.abs(trace["force_used"]) > 2000.0) <= 3


def test_a_sensor_spoofer_trailing_the_plant_is_caught_by_its_second_frame(tmp_path):
    """The same trick on SensorFrame, impersonating the plant: 60 m/s² and 0.3 m travel right
    after each real frame, with its next counter. Before, 200 fakes were taken and the wheel
    saw 318 cycles at the force limit; now the controller names a second sender by the
    spoofer's second frame and holds its degraded state, the plant (told in ControllerStatus)
    its fail-safe, and at most two commands came from spoofed values."""
    port = PORT + 125

    def answer(msg):
        if msg.arbitration_id != 0x100:
            return None
        return frame("SensorFrame", {"BodyAcc": 60.0, "SuspTravel": 0.3, "TyreDefl": 0.0},
                     counter=(_counter(msg) + 1) % 15)
    out = _trailed(tmp_path, port, answer, "controller", "SensorFrame")
    ctrl = json.loads((out / "controller.json").read_text())
    assert any(what.startswith("degraded: second sender of SensorFrame")
               for _, what in ctrl["events"]), ctrl["events"][-5:]
    plant = json.loads((out / "plant.json").read_text())
    assert any("the controller found the link compromised" in what
               for _, what in plant["events"]), plant["events"][-5:]
    trace = np.load(out / "plant_trace.npz")
    assert np.sum(np.abs(trace["force_used"]) > 2000.0) <= 2


def _nodes_running(out) -> bool:
    try:
        node_pid(out, "plant")
        return True
    except AssertionError:
        try:
            node_pid(out, "controller")
            return True
        except AssertionError:
            return False


def _burner():
    return subprocess.Popen([sys.executable, "-c", "while True: pass"])


def test_every_desk_log_on_a_loaded_machine_holds_every_frame_or_says_how_many_it_lost(
        tmp_path):
    """A 1 kHz rig with all four desk logs and a CPU burner beside it: each log holds what the
    logger says it wrote, and either every frame the nodes sent is in every log or the verdict
    says the log is incomplete, with the count that is missing."""
    import asammdf  # noqa: F401  (the dev extra installs it: MF4 is one of the four logs)
    burner = _burner()
    try:
        r, out = rig(tmp_path, "--scenario", str(scenario_file(tmp_path, port=PORT + 64)),
                     "--no-trace", *(f"--log=bus{ext}" for ext in (".blf", ".mf4", ".asc",
                                                                   ".trc")))
    finally:
        burner.kill()
        burner.wait()
    m = metrics(out)
    logger = m["bus"]["logger"]
    lines = len(parse_log(out / "can.log"))
    for ext in (".blf", ".mf4", ".asc", ".trc"):
        with can.LogReader(str(out / f"bus{ext}")) as reader:
            read = sum(1 for _ in reader)
        assert read == lines, ext
    sent = sum(sum(m["link"][node]["sent"].values()) for node in ("plant", "controller"))
    log = m["bus"]["log"]
    assert lines == logger["written"] == logger["desk_written"]["bus.blf"]
    if log["missing"] == 0:
        assert logger["written"] >= sent and log["verdict"] == "complete"
    else:
        assert log["verdict"].startswith(f"incomplete: {log['missing']} of the {sent}")
        assert m["link_verdict"]["log"] == log["verdict"]
        assert "incomplete" in (out / "report.md").read_text()
    assert r.returncode in (0, 1) and "Traceback" not in r.stderr


def test_a_signal_while_the_folder_is_written_is_the_interruption_metrics_json_says(tmp_path):
    """SIGTERM once both nodes have written their files and before metrics.json is: the run
    was interrupted, and metrics.json, the report and the exit code (130) all say so."""
    proc, out = start_rig(tmp_path, 2, port=PORT + 65)
    assert wait_for(lambda: (out / "plant.json").is_file() and (out / "controller.json").is_file(),
                    timeout=120)
    assert wait_for(lambda: not _nodes_running(out), timeout=60)
    time.sleep(0.5)                        # the launcher has seen them end: its folder is next
    if not (out / "metrics.json").exists():
        proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    m = metrics(out)
    said = "interrupted by SIGTERM" in (m["failure"] or "")
    assert (proc.returncode == 130) == said, (proc.returncode, m["failure"])
    assert m["interrupted"] == ("SIGTERM" if said else None)
    if proc.returncode == 130:
        assert "interrupted by SIGTERM" in m["failure"]
        assert "interrupted by SIGTERM" in (out / "report.md").read_text()
    else:
        assert proc.returncode == 0 and m["failure"] is None
    assert "Traceback" not in err
