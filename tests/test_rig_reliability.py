"""The live two-process rig against what a clumsy user, an attacker and the machine do to it:
stray frames of every kind, bad-CRC floods, a replayed log, spoofed status and command frames,
signals at random moments, a killed node, a disk that fills, a long run. Each injector is a
third party on the same bus (the tool slot of hil_udp). Counts and outcomes only, no times."""
import json
import os
import random
import re
import resource
import signal
import subprocess
import threading
import time

import can
import numpy as np
import pytest

from suspension_hil.runtime.lifecycle import Mode
from tests.helpers.rig import (PORT, Follower, Injector, frame, metrics, node_pid, parse_log, rig,
                               rig_running, scenario_file, send_raw, start_rig, wait_for)

pytestmark = pytest.mark.rig


def _garbage(kind: str) -> can.Message | bytes:
    """One stray frame of a kind no node may act on, or a datagram that is no frame at all."""
    std = dict(is_extended_id=False)
    return {"short_sensor": lambda: can.Message(arbitration_id=0x100, data=b"\x01", **std),
            "empty_command": lambda: can.Message(arbitration_id=0x101, data=b"", **std),
            "remote": lambda: can.Message(arbitration_id=0x100, is_remote_frame=True, dlc=8,
                                          **std),
            "error": lambda: can.Message(arbitration_id=0x4, is_error_frame=True, **std),
            "unknown_id": lambda: can.Message(arbitration_id=0x555, data=bytes(8), **std),
            "extended_0x100": lambda: can.Message(arbitration_id=0x100, data=bytes(8),
                                                  is_extended_id=True),
            "raw_datagram": lambda: b"\xde\xad\xbe\xef"}[kind]()


KINDS = ("short_sensor", "empty_command", "remote", "error", "unknown_id", "extended_0x100",
         "raw_datagram")


def _counted(m) -> dict:
    """Per node, what it counted of each garbage kind."""
    out = {}
    for node in ("plant", "controller"):
        link = m["link"][node]
        rx = link["received"]["receiver"]
        own = "SensorFrame" if node == "controller" else "ForceCommand"
        out[node] = {"remote": rx["remote_frames"], "error": rx["error_frames"],
                     "unknown": rx["unknown_id"], "raw_datagram": link["transport"]["garbage"],
                     "bad_length": link["received"][own]["bad_length"],
                     "unmonitored": rx["unmonitored"]}
    return out


@pytest.mark.parametrize("rate_hz, each", [(100, 30), (2000, 300)])
def test_garbage_of_every_kind_is_counted_and_harms_nothing(tmp_path, rate_hz, each):
    port = PORT + 21 + (rate_hz > 100)
    kinds = [KINDS[k % len(KINDS)] for k in range(each * len(KINDS))]
    with Injector(port, lambda k: _garbage(kinds[k]), rate_hz, len(kinds), tmp_path / "run",
                  burst=1 if rate_hz <= 100 else 10) as inj:
        r, out = rig(tmp_path, "--scenario", str(scenario_file(tmp_path, port=port)),
                     "--no-trace", "--duration", "6")
    assert inj.sent == len(kinds)
    m = metrics(out)
    counted = _counted(m)
    assert m["exit_codes"] == {"controller": 0, "plant": 0}       # no node died of it
    assert m["complete"] and not m["bus"]["logger"]["failure"], m["bus"]["logger"]
    assert m["bus"]["logger"]["frames"] >= 12000
    v = m["link_verdict"]
    assert v["verdict"] == "disturbed by frames nobody injected", v
    # the rule that decides the exit code: disturbed and control touched fails the run
    assert (r.returncode == 1) == bool(v["control_touched"]), (r.returncode, v)
    if rate_hz <= 100:           # nothing is lost at this rate: every frame counted exactly
        for node, c in counted.items():
            assert c["remote"] == c["error"] == c["raw_datagram"] == each, (node, c)
            assert c["unknown"] == 2 * each, (node, c)         # 0x555 and the extended 0x100
            assert c["bad_length"] == each, (node, c)          # its own message, short
            assert c["unmonitored"] == each, (node, c)         # the other node's, short
        assert r.returncode == 0 and not v["control_touched"], v
    else:                        # a flood: the kernel may drop some on a loaded loopback
        for node, c in counted.items():
            for kind in ("remote", "error", "raw_datagram", "bad_length"):
                assert each // 4 <= c[kind] <= each, (node, kind, c)


def test_a_bad_crc_flood_nobody_injected_fails_the_run_and_says_why(tmp_path):
    port = PORT + 11
    # in bursts of 10 back to back: each burst alone exhausts a monitor's error budget (5),
    # whatever the scheduler makes of the rate
    bad = frame("SensorFrame", {"BodyAcc": 1.0}, corrupt=True)
    with Injector(port, lambda _k: bad, 2000, 2000, tmp_path / "run", burst=10) as inj:
        r, out = rig(tmp_path, "--scenario", str(scenario_file(tmp_path, port=port)),
                     "--no-trace", "--duration", "8")     # long enough to take the whole flood
    m = metrics(out)
    v = m["link_verdict"]
    assert inj.sent == 2000
    assert v["verdict"] == "disturbed by frames nobody injected", v
    # never accepted, every one that reached the controller counted (the kernel drops some of
    # a flood on a loaded loopback: the logger saw a similar share); the controller degraded,
    # so the run is not a success
    sensors = m["link"]["controller"]["received"]["SensorFrame"]
    waited = json.loads((out / "controller.json").read_text())["wait_frames_answered"]
    accepted = 8000 + waited                  # the run's and the wait phase's it answered
    assert sensors["accepted"] == accepted
    assert sensors["frames"] - accepted == sensors["bad_crc"] > 1000
    assert v["control_touched"] and r.returncode == 1 and "link disturbed" in m["failure"]
    assert m["exit_codes"] == {"controller": 0, "plant": 0}


def test_a_single_short_frame_and_a_raw_datagram_are_counted_and_harm_nothing(tmp_path):
    port = PORT + 12
    out = tmp_path / "run"
    short = can.Message(arbitration_id=0x100, data=b"\x01", is_extended_id=False)
    with Injector(port, lambda _k: short, 100, 1, out):
        raw = threading.Thread(target=lambda: (wait_for(lambda: rig_running(out)),
                                               send_raw(b"\xde\xad", port)))
        raw.start()
        r, out = rig(tmp_path, "--scenario", str(scenario_file(tmp_path, port=port)),
                     "--no-trace")
        raw.join()
    assert r.returncode == 0, r.stderr
    m = metrics(out)
    assert m["complete"] and not m["failure"]
    assert m["link"]["controller"]["received"]["SensorFrame"]["bad_length"] == 1
    assert m["link"]["controller"]["transport"]["garbage"] == 1
    assert m["link_verdict"]["verdict"] == "disturbed by frames nobody injected"
    assert m["bus"]["logger"]["frames"] >= 6000 and not m["bus"]["logger"]["failure"]


def _counter(msg) -> int:
    return msg.data[1] & 0x0F


def test_a_counter_following_command_spoofer_is_caught_and_never_drives_the_wheel(tmp_path):
    """On each sensor frame it hears, the spoofer sends a 3000 N command echoing it, with the
    controller's next counter and a right CRC, racing the real controller: one sender cannot
    send two payloads with one counter, so the plant takes it for a second sender, holds its
    fail-safe for the rest of the run, and the run fails as compromised."""
    port = PORT + 23
    last = {}

    def answer(msg):
        if msg.arbitration_id == 0x101:
            last["cmd"] = _counter(msg)
        elif msg.arbitration_id == 0x100 and "cmd" in last:
            return frame("ForceCommand", {"Force": 3000.0, "CmdMode": int(Mode.ACTIVE),
                                          "CmdEchoCounter": _counter(msg)},
                         counter=(last["cmd"] + 1) % 15)
        return None
    out = tmp_path / "run"
    with Follower(port, out, answer, 20) as spoofer:
        r, out = rig(tmp_path, "--scenario", str(scenario_file(tmp_path, port=port)),
                     "--no-trace")
    assert spoofer.sent == 20
    m = metrics(out)
    plant = m["link"]["plant"]["received"]["ForceCommand"]
    assert plant["second_sender"] >= 1, plant
    assert m["link_verdict"]["verdict"] == "compromised: second sender"
    assert r.returncode == 1 and "compromised" in m["failure"]
    trace = np.load(out / "plant_trace.npz")
    events = json.loads((out / "plant.json").read_text())["events"]
    caught = next(i for i, what in events if what.startswith("second sender"))  # (a stall
    # before it may have engaged and released the fail-safe on its own)
    assert np.all(trace["fail_safe"][caught:] == 1)          # held to the end of the run
    assert np.all(trace["force_used"][caught:] == 0.0)
    # what got through before the real command gave it away: at most a cycle or two
    assert np.sum(np.abs(trace["force_used"]) > 2400.0 + 1e-6) <= 2


def test_a_spoofed_stop_request_neither_stops_the_controller_nor_passes_unseen(tmp_path):
    """One PlantStatus saying STOPPED, with a right CRC and the plant's next counter, sent just
    after a real one: the controller does not stop on one frame, the real plant's next status
    repeats the counter, which gives the spoof away."""
    port = PORT + 24

    def answer(msg):
        if msg.arbitration_id == 0x200:
            return frame("PlantStatus", {"PlantMode": int(Mode.STOPPED)},
                         counter=(_counter(msg) + 1) % 15)
        return None
    out = tmp_path / "run"
    with Follower(port, out, answer, 1):
        r, out = rig(tmp_path, "--scenario", str(scenario_file(tmp_path, port=port)),
                     "--no-trace")
    m = metrics(out)
    ctrl = m["lifecycle"]["controller"]
    assert ctrl["frames_answered"] >= 0.9 * m["lifecycle"]["plant"]["cycles"]   # not stopped
    status = m["link"]["controller"]["received"]["PlantStatus"]
    assert status["second_sender"] + status["frozen"] >= 1, status
    assert m["link_verdict"]["verdict"] != "clean"
    assert r.returncode == 1, m["link_verdict"]


def test_a_replayed_log_of_an_earlier_run_is_caught_as_a_second_sender(tmp_path):
    """Every frame of a recorded run, CRCs and counters right, played into a new run at
    2000/s: payloads the monitors have never seen (older than their memory), yet sequences one
    sender cannot produce; and the recorded commands carry the earlier run's identity
    (CmdRunId), so the plant takes them for another rig's."""
    port = PORT + 25
    r, first = rig(tmp_path, "--scenario", str(scenario_file(tmp_path, port=port)),
                   "--no-trace", name="recorded")
    assert r.returncode == 0, r.stderr
    recorded = [can.Message(arbitration_id=fid, data=data, is_extended_id=False)
                for fid, data in parse_log(first / "can.log")][:6000]
    with Injector(port, lambda k: recorded[k], 2000, len(recorded), tmp_path / "run",
                  burst=10):
        r, out = rig(tmp_path, "--scenario", str(scenario_file(tmp_path, port=port)),
                     "--no-trace", "--duration", "8")
    m = metrics(out)
    seen = {node: sum(c.get("second_sender", 0) + c.get("other_rig", 0) for name, c in
                      m["link"][node]["received"].items() if name != "receiver")
            for node in ("plant", "controller")}
    assert seen["plant"] >= 1 and seen["controller"] >= 1, seen
    assert m["link_verdict"]["verdict"] == "compromised: second sender"
    assert r.returncode == 1


def test_sigterm_mid_run_leaves_a_complete_readable_run_folder(tmp_path):
    proc, out = start_rig(tmp_path, 60)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    m = metrics(out)
    assert "SIGTERM" in m["failure"] and m["complete"] is False
    cycles = m["timing"]["plant_loop"]["cycles"]
    assert 0 < cycles < 60000
    trace = np.load(out / "traces.npz")
    assert len(trace["t"]) == cycles
    assert json.loads((out / "controller.json").read_text())["frames_answered"] > 0
    assert parse_log(out / "can.log")                        # whole lines, decodable
    assert (out / "report.md").read_text().startswith("# Rig run")
    # the recording is merged whatever ended the run, and every expected file is accounted for
    assert (out / "recording.rrd").stat().st_size > 10_000
    assert all(state.startswith(("present", "written")) for state in m["files"].values()), m["files"]


def _check_folder(out, m):
    """Every file metrics.json says is present reads back whole."""
    from suspension_hil.runtime.trace import verify
    for name, state in m["files"].items():
        path = out / name
        if not state.startswith("present"):
            continue
        if name.endswith(".json"):
            json.loads(path.read_text())
        elif name.endswith(".npz"):
            with np.load(path) as z:
                assert all(len(z[k]) == len(z["t"]) for k in z.files), name
        elif name == "can.log":
            parse_log(path)
        elif name.endswith(".rrd"):
            assert verify(path).returncode == 0, name


def test_twenty_signals_at_random_moments_leave_complete_folders(tmp_path):
    """SIGINT or SIGTERM at a seeded random moment from the launcher's start to past its
    run's end: during start-up, the run, the stop and the writing of the folder. 4-s runs and
    moments up to 8 s: a launcher lives about 6.5 s here (start-up, the run, the folder), so
    about four in five signals land while it runs (with 2-s runs and moments up to 7 s, once
    the start-up got faster, only 9 of 20 did in one CI run)."""
    rnd = random.Random(17)
    endings = []
    for i in range(20):
        sig = (signal.SIGINT, signal.SIGTERM)[i % 2]
        proc, out = start_rig(tmp_path, 4, port=PORT + 30 + i, name=f"run{i}", wait=False)
        time.sleep(rnd.uniform(0.3, 8.0))
        ended_first = proc.poll() is not None
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=120)
        assert "Traceback" not in err, (i, err)
        if ended_first:
            assert proc.returncode == 0, (i, err)
        else:
            assert proc.returncode in (130, 0), (i, proc.returncode, err)   # 0: it had just ended
        if not out.exists():             # stopped before a run began: said, nothing to keep
            assert proc.returncode == 130 and "hil: interrupted by SIG" in err, (i, err)
            endings.append("before the run")
            continue
        m = metrics(out)
        assert (out / "scenario.toml").is_file() and (out / "report.md").is_file()
        for node in ("plant", "controller"):
            if m["files"][f"{node}.json"].startswith("present"):    # a node that wrote its
                assert m["files"][f"{node}_trace.npz"].startswith("present"), (i, m["files"])
        if m["files"]["plant_trace.npz"].startswith("present"):
            assert m["files"]["traces.npz"].startswith("present"), (i, m["files"])
        _check_folder(out, m)
        endings.append("ended" if ended_first else proc.returncode)
        for name, state in m["files"].items():     # empty only for a bus that had no frame
            assert state != "empty" or (name == "can.log" and
                                        m["bus"]["logger"]["frames"] == 0), (i, name)
    assert endings.count(130) >= 10, endings          # most were interrupted, not finished


@pytest.mark.parametrize("victim, survivor", [("controller", "plant"), ("plant", "controller")])
def test_a_node_killed_with_sigkill_is_named_and_the_other_stopped(tmp_path, victim, survivor):
    proc, out = start_rig(tmp_path, 60, port=PORT + 26 + (victim == "plant"))
    os.kill(node_pid(out, victim), signal.SIGKILL)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 1, err
    m = metrics(out)
    assert f"{victim} node exited with code -9" in m["failure"]
    assert m["exit_codes"][survivor] == 0                    # stopped cleanly by SIGTERM
    assert json.loads((out / f"{survivor}.json").read_text())["stopped_by"] in (
        "signal", "peer silent")
    # what the killed node never wrote is listed as missing; the other's part is there
    files = m["files"]
    assert files[f"{victim}.json"] == "missing" and files[f"{victim}_trace.npz"] == "missing"
    assert files[f"{survivor}.json"].startswith("present")
    assert files[f"{survivor}_trace.npz"].startswith("present")
    assert f"Files missing or empty: {victim}.json" in (out / "report.md").read_text()
    assert "Traceback" not in err


def _small_disk(folder):
    """A 3 MB tmpfs at `folder` where mounting is allowed; else None, and the caller limits
    the file size instead (the same write errors, EFBIG rather than ENOSPC)."""
    folder.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=3m", "tmpfs", str(folder)],
                       capture_output=True)
    return folder if r.returncode == 0 else None


def _limit_file_size():
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)          # the write fails instead of killing
    resource.setrlimit(resource.RLIMIT_FSIZE, (3 << 20, 3 << 20))


def test_a_disk_that_fills_stops_the_rig_with_a_clear_error_and_no_traceback(tmp_path):
    disk = tmp_path / "small"
    mounted = _small_disk(disk)
    try:
        r, out = rig(disk, "--scenario", str(scenario_file(tmp_path, port=PORT + 28)),
                     "--duration", "60", timeout=300,
                     preexec_fn=None if mounted else _limit_file_size)
        assert r.returncode == 1, (r.returncode, r.stderr)
        assert "Traceback" not in r.stderr, r.stderr
        assert "No space left on device" in r.stderr or "File too large" in r.stderr, r.stderr
        assert str(out) in r.stderr, r.stderr                 # the folder is named
        assert "CAN log" in r.stderr                          # what stopped the run
        assert (out / "scenario.toml").is_file()
        for node in ("plant", "controller"):                  # whatever a node could still say
            text = (out / f"{node}.stderr.txt").read_text()
            assert "Traceback" not in text, (node, text)
        if (out / "metrics.json").is_file():         # a file-size limit leaves room for it
            codes = {str(c) for c in metrics(out)["exit_codes"].values()}
        else:                                         # a full disk: the message has them
            found = re.search(r"exit codes \{'controller': (-?\d+), 'plant': (-?\d+)\}",
                              r.stderr)
            codes = set(found.groups()) if found else {"none in the message"}
        # stopped, not killed: each wrote its files or said it could not (5)
        assert codes <= {"0", "5"}, r.stderr
        log = out / "can.log"                # cut back to its last whole line, readable
        assert log.read_bytes().endswith(b"\n")
        from suspension_hil.rig.replay import read_log
        contents = read_log(log)
        assert contents.frames and not contents.cut and contents.lines == len(parse_log(log))
    finally:
        if mounted:
            subprocess.run(["umount", str(disk)])


def test_two_minutes_at_1_khz_grow_neither_memory_nor_timing(tmp_path):
    """The soak's question on a short run (scenarios/soak.toml asks it for an hour), with the
    recording in 30 s segments, as an hour's is in 300 s ones."""
    scenario = tmp_path / "s.toml"
    scenario.write_text(f'[run]\nduration_s = 120.0\ntrace_segment_s = 30.0\n'
                        f'[plant]\nroad = "iso8608:C"\n[link.bus]\nport = {PORT + 13}\n')
    r, out = rig(tmp_path, "--scenario", str(scenario), timeout=400)
    assert r.returncode == 0, r.stderr
    m = metrics(out)
    for node, mem in m["memory"].items():
        assert mem["samples"] >= 100, node
        assert mem["growth_mib"] < 8, (node, mem)            # every record preallocated
        assert mem["slope_mib_per_h"] is not None            # the hour's figure (README) is
        # the slope's; over two minutes the first megabytes of warm-up dominate it
    windows = m["timing"]["plant_windows"]
    assert len(windows) == 10 and sum(w["cycles"] for w in windows) == 120_000
    assert all(w["cpu_work_p50_us"] > 0 for w in windows)
    assert (out / "memory.csv").read_text().startswith("node,t_s,rss_kib\n")
    assert (out / "recording.rrd").stat().st_size > 1e6 and not list(out.glob("*-part*.rrd"))
