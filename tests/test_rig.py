"""`hil rig` with two real processes over the loopback multicast bus (the default transport
here): physics against `hil sim`, the CAN log, fault counts, SIGTERM, a dying node, bad input.
Nothing here asserts a time; counts and agreement only."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from suspension_hil.dbc import SUSPENSION_DBC

pytestmark = pytest.mark.rig

ROOT = Path(__file__).resolve().parents[1]
HIL = [sys.executable, "-m", "suspension_hil.cli"]
PORT = 30000 + os.getpid() % 10000       # a port of its own: parallel runs never meet
TOLERANCE = 0.05          # rig vs hil sim, relative, when no deadline is missed; each missed
MISS_WEIGHT = 2.0         # deadline holds a command one cycle more, so add 2x the miss rate


def scenario_file(tmp_path, extra=""):
    path = tmp_path / "scenario.toml"
    path.write_text(f"""
[run]
duration_s = 3.0
[plant]
road = "bump"
[controller]
law = "fapismc-designed"
[link.bus]
port = {PORT}
{extra}""")
    return path


def rig(tmp_path, *args, name="run", timeout=180):
    out = tmp_path / name
    r = subprocess.run(HIL + ["rig", "--quiet", "--out", str(out), *args], cwd=ROOT,
                       capture_output=True, text=True, timeout=timeout)
    return r, out


@pytest.fixture(scope="module")
def clean_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("rig")
    r, out = rig(tmp, "--scenario", str(scenario_file(tmp)))
    assert r.returncode == 0, r.stderr
    return out, json.loads((out / "metrics.json").read_text())


def test_rig_physics_match_hil_sim(clean_run):
    out, m = clean_run
    assert m["complete"] and m["exit_codes"] == {"controller": 0, "plant": 0}
    assert m["transport"]["interface"] == "udp_multicast" and m["transport"]["hop_limit"] == "0"
    miss_rate = m["timing"]["plant_deadline_misses"] / m["timing"]["plant_loop"]["cycles"]
    tolerance = TOLERANCE + MISS_WEIGHT * miss_rate
    for key, diff in m["rig_vs_sim"].items():
        assert abs(diff) <= tolerance, (key, diff, tolerance, m["timing"])
    for name in ("scenario.toml", "can.log", "traces.npz", "report.md", "plots/signals.png"):
        assert (out / name).is_file(), name


def test_run_folder_holds_timing_link_faults_and_bus(clean_run):
    _, m = clean_run
    t = m["timing"]
    assert t["plant_loop"]["cycles"] == 3000
    assert t["sensor_to_command_us"]["n"] > 2900 and t["sensor_to_command_us"]["p50"] > 0
    for key in ("p50", "p99", "p99.9", "max"):
        assert key in t["plant_loop"]["lateness_us"] and key in t["controller_compute_us"]
    link = m["link"]
    assert link["plant"]["sent"]["SensorFrame"] == 3000
    assert link["controller"]["received"]["SensorFrame"]["accepted"] == 3000
    commands = link["plant"]["received"]["ForceCommand"]
    # nothing lost by the counter; a sender stall of 15+ cycles may read as 15 lost by time
    assert commands["lost"] - commands["lost_by_time"] == 0, commands
    assert commands["lost_by_time"] % 15 == 0, commands
    assert m["faults"] == {} and m["bus"]["load"] == pytest.approx(0.5454, abs=1e-3)


def parse_log(path):
    frames = []
    for line in path.read_text().splitlines():
        _, _, frame = line.split()[:3]
        fid, data = frame.split("#")
        frames.append((int(fid, 16), bytes.fromhex(data)))
    return frames


def test_can_log_decodes_with_cantools_and_counters_are_continuous(clean_run):
    out, _ = clean_run
    log = out / "can.log"
    r = subprocess.run([sys.executable, "-m", "cantools", "decode", "--single-line",
                        str(SUSPENSION_DBC)], stdin=log.open(), capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    for name in ("SensorFrame(", "ForceCommand(", "PlantStatus(", "ControllerStatus("):
        assert name in r.stdout, name
    assert "Unknown" not in r.stdout
    frames = parse_log(log)
    for fid in (0x100, 0x101):
        counters = [d[1] & 0x0F for f, d in frames if f == fid]
        assert len(counters) >= 3000
        steps = np.diff(counters) % 15
        assert np.all(steps == 1), (hex(fid), np.flatnonzero(steps != 1)[:10])


def test_fault_counts_in_metrics_equal_what_the_fault_bus_injected(tmp_path):
    faults = tmp_path / "faults.toml"
    # bursts in frames, longer than the 5-cycle timeout and short enough for the 4-bit counter
    # to prove every loss whatever the scheduler does (a longer one is counted by arrival time,
    # which a stalled sender distorts; tests/test_link.py covers those with a regular sender)
    faults.write_text("""
[[faults]]
kind = "drop"
ids = [0x101]
direction = "rx"
start_s = 1.0
stop_s = 1.5
max_frames = 12
[[faults]]
kind = "drop"
ids = [0x101]
direction = "rx"
start_s = 2.0
stop_s = 2.5
max_frames = 10
[[faults]]
kind = "drop"
ids = [0x100]
direction = "tx"
start_s = 1.5
stop_s = 2.0
max_frames = 13
""")
    r, out = rig(tmp_path, "--scenario", str(scenario_file(tmp_path)), "--road", "iso8608:C",
                 "--faults", str(faults))
    assert r.returncode == 0, r.stderr
    m = json.loads((out / "metrics.json").read_text())
    injected = m["faults"]["drop"]
    assert injected == {"0x100": 13, "0x101": 22}
    plant, ctrl = m["lifecycle"]["plant"], m["lifecycle"]["controller"]
    why = (injected, m["link"], plant, ctrl, m["timing"])
    # a sender stalled for 15 cycles or more (this machine under load) can add 15s that only
    # the arrival times suggest: what the counters prove must equal what was injected
    for node, name, fid in (("plant", "ForceCommand", "0x101"),
                            ("controller", "SensorFrame", "0x100")):
        counts = m["link"][node]["received"][name]
        assert counts["lost"] - counts["lost_by_time"] == injected[fid], (name, why)
        assert counts["lost_by_time"] % 15 == 0, (name, why)
    # a hiccup in the last cycles can leave a node degraded with no frames left to recover on
    assert plant["fail_safe_engaged"] >= 2, why
    assert plant["fail_safe_released"] >= plant["fail_safe_engaged"] - 1, why
    assert ctrl["degraded_entered"] >= 1, why
    assert ctrl["recovered"] >= ctrl["degraded_entered"] - 1, why
    assert m["complete"]


def wait_for(predicate, timeout=60.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.1)
    return False


def start_rig(tmp_path, duration):
    out = tmp_path / "run"
    proc = subprocess.Popen(HIL + ["rig", "--quiet", "--scenario", str(scenario_file(tmp_path)),
                                   "--duration", str(duration), "--out", str(out)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    log = out / "can.log"
    assert wait_for(lambda: log.is_file() and log.stat().st_size > 20000), "rig never ran"
    return proc, out


def test_sigterm_mid_run_leaves_a_complete_readable_run_folder(tmp_path):
    proc, out = start_rig(tmp_path, 60)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    m = json.loads((out / "metrics.json").read_text())
    assert "SIGTERM" in m["failure"] and m["complete"] is False
    cycles = m["timing"]["plant_loop"]["cycles"]
    assert 0 < cycles < 60000
    trace = np.load(out / "traces.npz")
    assert len(trace["t"]) == cycles
    assert json.loads((out / "controller.json").read_text())["frames_answered"] > 0
    assert parse_log(out / "can.log")                        # whole lines, decodable
    assert (out / "report.md").read_text().startswith("# Rig run")


def test_a_dying_node_is_detected_and_the_other_stopped(tmp_path):
    proc, out = start_rig(tmp_path, 60)
    victim = next(pid for pid in os.listdir("/proc") if pid.isdigit()
                  and _cmdline(pid).count(str(out)) and "controller" in _cmdline(pid))
    os.kill(int(victim), signal.SIGKILL)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 1, err
    m = json.loads((out / "metrics.json").read_text())
    assert "controller node exited with code -9" in m["failure"]
    assert m["exit_codes"]["plant"] == 0                     # stopped cleanly by SIGTERM
    assert json.loads((out / "plant.json").read_text())["stopped_by"] == "signal"


def _cmdline(pid):
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


@pytest.mark.parametrize("content, field", [
    ("[plant]\nrate = 1000\n", "plant.rate"),                       # unknown key
    ('[plant]\nspeed_kmh = "50 km/h"\n', "plant.speed_kmh"),         # wrong unit
    ("[plant]\nroad = \"bump\"\n[wheels]\nn = 4\n", "wheels"),       # unknown section
    ("[timing]\noverrun = \"sometimes\"\n", "timing.overrun"),
    ("[link.bus]\ninterface = \"carrier-pigeon\"\n", "link.bus.interface"),
    ("[[faults]]\nkind = \"drop\"\nprobablity = 0.1\n", "faults[0].probablity"),
    ("[[faults]]\nkind = \"drop\"\nmax_frames = 2.5\n", "max_frames"),
    ("[link]\nstartup_timeout_s = 0\n", "startup_timeout_s"),
])
def test_bad_scenarios_are_rejected_before_any_process_starts(tmp_path, content, field):
    bad = tmp_path / "bad.toml"
    bad.write_text(content)
    r, out = rig(tmp_path, "--scenario", str(bad), timeout=60)
    assert r.returncode == 2 and field in r.stderr, r.stderr
    assert not out.exists()


def test_unreadable_files_and_a_faults_file_without_faults_are_rejected(tmp_path):
    r, out = rig(tmp_path, "--scenario", str(tmp_path / "missing.toml"), timeout=60)
    assert r.returncode == 2 and "scenario" in r.stderr and "cannot be read" in r.stderr
    empty = tmp_path / "faults.toml"
    empty.write_text("[plant]\nroad = \"bump\"\n")
    r, out = rig(tmp_path, "--faults", str(empty), timeout=60)
    assert r.returncode == 2 and "faults" in r.stderr and "[[faults]]" in r.stderr
    assert not out.exists()


def test_rig_benchmark_command_runs_and_reports(tmp_path):
    r = subprocess.run(HIL + ["bench", "--rig", "--rig-duration", "2", "--out",
                              str(tmp_path / "bench")], cwd=ROOT, capture_output=True,
                       text=True, timeout=180)
    assert r.returncode == 0, r.stderr
    assert "deadline misses" in r.stdout and "sensor -> command latency" in r.stdout
    m = json.loads((tmp_path / "bench/metrics.json").read_text())
    assert m["timing"]["plant_loop"]["cycles"] == 2000


def test_nodes_that_never_come_up_fail_the_start_and_name_the_setting(tmp_path):
    scenario = scenario_file(tmp_path, "[link]\nstartup_timeout_s = 0.001")
    r, out = rig(tmp_path, "--scenario", str(scenario))
    assert r.returncode == 1, r.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert "link.startup_timeout_s" in m["failure"] and m["complete"] is False
