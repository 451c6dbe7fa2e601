"""`hil rig` with two real processes over the loopback multicast bus (the default transport
here): physics against `hil sim`, the CAN log, fault counts, bad input (attacks, signals,
kills and a full disk are in test_rig_reliability.py).
Nothing here asserts a time; counts and agreement only."""
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

from collections import Counter

import numpy as np
import pytest

from suspension_hil.dbc import SUSPENSION_DBC
from suspension_hil.runtime.lifecycle import SENSOR_WAIT, Mode
from suspension_hil.signals import MEASURED_COLUMNS, STATE_COLUMNS

from tests.helpers.rig import HIL, PORT, ROOT, parse_log, quiet_run, rig, scenario_file

pytestmark = pytest.mark.rig

TOLERANCE = 0.10          # a quiet run agrees within this (relative), whatever the machine
EARLY = 2                 # cycles a frame may come early (suspension_hil.can.monitor._EARLY)


@pytest.fixture(scope="module")
def clean_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("rig")
    r, out = rig(tmp, "--scenario", str(scenario_file(tmp)))
    assert r.returncode == 0, r.stderr
    return out, json.loads((out / "metrics.json").read_text())


def load_scenario(out):
    from suspension_hil.config import load_toml
    from suspension_hil.scenario import resolve
    return resolve(load_toml(out / "scenario.toml"))


def test_the_rig_runs_on_the_bus_auto_picks_here(clean_run):
    from suspension_hil.can.bus import BusConfig, resolve as resolve_bus
    _, m = clean_run
    assert m["complete"] and m["exit_codes"] == {"controller": 0, "plant": 0}
    expected = resolve_bus(BusConfig(port=PORT))          # socketcan:vcan0 where it exists
    assert m["transport"] == {k: str(v) for k, v in expected.items()}


def test_the_plant_replayed_offline_with_its_applied_commands_gives_its_states_exactly(clean_run):
    """Whatever the scheduler did, the plant's physics are the offline plant's: the commands it
    used, fed to a Plant of the same scenario and seed, give its recorded trace bit for bit."""
    from plant_rt.plant import Plant
    out, _ = clean_run
    s = load_scenario(out)
    rec = np.load(out / "plant_trace.npz")
    plant = Plant(s.plant, s.run.seed, s.steps)
    samples = [plant.cycle(f) for f in rec["force_used"]]
    np.testing.assert_array_equal([x.state for x in samples],
                                  np.column_stack([rec[c] for c in STATE_COLUMNS]))
    np.testing.assert_array_equal([x.measured for x in samples],
                                  np.column_stack([rec[c] for c in MEASURED_COLUMNS]))
    np.testing.assert_array_equal([x.force for x in samples], rec["force"])
    np.testing.assert_array_equal([x.tyre_load_ratio for x in samples], rec["tyre_load_ratio"])


def test_the_controller_replayed_offline_with_its_frames_gives_its_commands_exactly(clean_run):
    """The controller's received frames (values as decoded, lost ones as gaps), fed to a
    Controller of the same scenario, give every command it sent while active."""
    from controller_rt.controller import build_controller
    out, _ = clean_run
    s = load_scenario(out)
    rec = np.load(out / "controller_trace.npz")
    report = json.loads((out / "controller.json").read_text())
    recovered_at = {index for index, what in report["events"] if what == "recovered"}
    ctrl = build_controller(s.controller)
    last, commands = None, []
    for row in range(len(rec["index"])):
        index = int(rec["index"][row])
        skipped = 0 if last is None else index - last - 1
        if index in recovered_at or skipped >= 14:    # where the node restarts its estimator
            ctrl.reset()
            skipped = 0
        for _ in range(skipped):
            ctrl.step(None)                      # the node predicts across lost frames
        last = index
        step = ctrl.step(tuple(rec[c][row] for c in MEASURED_COLUMNS))
        commands.append(step.force if rec["mode"][row] == Mode.ACTIVE else 0.0)
    np.testing.assert_array_equal(commands, rec["force_cmd"])
    assert len(commands) == report["frames_answered"] > 2900


def test_rig_physics_match_hil_sim_on_a_run_with_few_misses(clean_run, tmp_path):
    """On a quiet run: fewer misses than MISS_BOUND and none in a row of more than
    MISS_STREAK (a stall of a few tens of ms while the 0.18-s bump passes changes the force's
    RMS by tens of per cent; seen once in CI at 0.2 % misses). A shared machine has loaded
    minutes: the clean run, then up to QUIET_TRIES - 1 more, until one is quiet; the test says
    if none was."""
    def run_once(k):
        if k == 0:
            out, m = clean_run
            return m, out
        r, out = rig(tmp_path, "--scenario", str(scenario_file(tmp_path)), "--no-trace",
                     name=f"try{k}")
        assert r.returncode == 0, r.stderr
        return json.loads((out / "metrics.json").read_text()), out
    m, _, calm, tries = quiet_run(run_once)
    assert calm, ("; ".join(tries) + f" in {len(tries)} runs: this machine is too loaded to "
                  f"compare the rig with hil sim (the replay tests above hold whatever the load)",
                  m["timing"])
    for key, diff in m["rig_vs_sim"].items():
        assert abs(diff) <= TOLERANCE, (key, diff, m["timing"])


def test_the_preview_law_over_the_bus_is_within_5_percent_of_its_lockstep_result(tmp_path):
    """fapismc-preview on ISO C with the preview sensor's frame on the bus (the preview issue's
    target): on a quiet run, as above, Wk and force RMS within 5 % of hil sim's; the plant
    sent a PreviewFrame every fourth cycle and VehicleSpeed every tenth, and the controller
    took them all. 4 s runs: on this shared host 10-ms stalls came a few times in every 8 s
    (seen in CI, five 8-s runs in a row with streaks of 9-13 missed cycles)."""
    path = tmp_path / "preview.toml"
    path.write_text((ROOT / "scenarios" / "preview_iso_c.toml").read_text()
                    + f"\n[link.bus]\nport = {PORT + 5}\n")
    def run_once(k):
        r, out = rig(tmp_path, "--scenario", str(path), "--no-trace", "--duration", "4",
                     name=f"try{k}")
        assert r.returncode == 0, r.stderr
        return json.loads((out / "metrics.json").read_text()), out
    m, out, calm, tries = quiet_run(run_once)
    assert calm, tries
    assert m["controller"] == "fapismc-preview" and m["link_verdict"]["verdict"] == "clean"
    for key in ("body_acc_wk_rms", "force_rms"):
        assert abs(m["rig_vs_sim"][key]) <= 0.05, (key, m["rig_vs_sim"], m["timing"])
    assert m["bus"]["frames"]["PreviewFrame"]["rate_hz"] == 250.0 and m["bus"]["load"] <= 0.70
    ctrl = json.loads((out / "controller.json").read_text())
    frames = m["link"]["controller"]["received"]["PreviewFrame"]
    assert frames["accepted"] == 1000 and frames["lost"] == 0
    assert ctrl["preview"]["frames"] >= 995 and ctrl["preview"]["lost"] == 0
    assert m["lifecycle"]["controller"]["preview"] == ctrl["preview"]
    speed = m["link"]["controller"]["received"]["VehicleSpeed"]
    assert speed["accepted"] == 400 and speed["lost"] == 0
    assert m["bus"]["frames"]["VehicleSpeed"]["rate_hz"] == 100.0
    assert ctrl["speed"]["frames"] >= 395 and ctrl["speed"]["losses"] == 0
    assert m["lifecycle"]["controller"]["speed"] == ctrl["speed"]
    report = (out / "report.md").read_text()
    assert "Preview: " in report and "Vehicle speed: " in report


def check_time_only_losses(counts):
    """Losses only the clock saw (beyond the counter's range) must be what the elapsed time
    between the two accepted frames allows: whole laps of 15 within the cycles that passed."""
    for _, gap, lost, elapsed in counts["losses"]:
        proven = gap - 1 if gap else 14
        assert (lost - proven) % 15 == 0 and elapsed + EARLY >= lost + 1, counts


def test_run_folder_holds_timing_link_faults_and_bus(clean_run):
    out, m = clean_run
    t = m["timing"]
    assert t["plant_loop"]["cycles"] == 3000
    link = m["link"]
    commands = link["plant"]["received"]["ForceCommand"]
    plant = json.loads((out / "plant.json").read_text())
    # a latency for every accepted command of the run (degraded ones sent on the controller's
    # own clock too; not the wait phase's answers), as many as the run has cycles to hold them
    assert t["sensor_to_command_us"]["n"] == min(commands["accepted"] - plant["wait_answers"],
                                                 3000)
    assert t["sensor_to_command_us"]["p50"] > 0
    for key in ("p50", "p99", "p99.9", "max"):
        assert key in t["plant_loop"]["lateness_us"] and key in t["controller_compute_us"]
    ctrl = json.loads((out / "controller.json").read_text())
    # the wait phase's SensorFrames (SENSOR_WAIT) come before the run's 3000
    assert link["plant"]["sent"]["SensorFrame"] == 3000 + plant["wait_frames_sent"]
    sensors = link["controller"]["received"]["SensorFrame"]
    assert sensors["accepted"] + sensors["lost"] == 3000 + ctrl["wait_frames_answered"]
    for counts in (commands, sensors):
        # no fault injected: nothing the counter proves lost; a sender stall of 15+ cycles can
        # read as a lap of 15 by time alone, and then only within the time that passed
        assert counts["lost"] == counts["lost_by_time"], counts
        check_time_only_losses(counts)
    assert m["faults"] == {} and m["bus"]["load"] == pytest.approx(0.5454, abs=1e-3)
    frames = parse_log(out / "can.log")
    assert m["bus"]["observed_frames"] == {f"{fid:03X}": n for fid, n in
                                           Counter(f for f, _ in frames).items()}


def test_every_receiver_reports_arrival_intervals_against_the_dbc_cycle(clean_run):
    out, m = clean_run
    for node, name, cycle_ms in (("plant", "ForceCommand", 1.0), ("controller", "SensorFrame", 1.0),
                                 ("plant", "ControllerStatus", 100.0)):
        c = m["link"][node]["received"][name]["cycle"]
        assert c["cycle_ms"] == cycle_ms and c["intervals"] == m["link"][node]["received"][name]["accepted"] - 1
        assert c["mean_ms"] == pytest.approx(cycle_ms, rel=0.05) and c["max_ms"] >= c["mean_ms"]
    assert "> 1.5 cycles" in (out / "report.md").read_text()
    trace = np.load(out / "plant_trace.npz")
    assert np.nanmedian(trace["command_interval_us"]) == pytest.approx(1000, rel=0.1)


def test_python_cans_own_logger_joins_a_rig_run_through_the_plugin(tmp_path):
    """`python -m can.logger -i hil_udp` finds the lean transport by its entry point; its log of
    a rig run decodes with cantools."""
    from suspension_hil.can.bus import BusConfig, resolve as resolve_bus
    if resolve_bus(BusConfig())["interface"] != "hil_udp":
        pytest.fail("this host has vcan0: the lean transport is not the default here")
    log = tmp_path / "python-can.log"
    logger = subprocess.Popen([sys.executable, "-m", "can.logger", "-i", "hil_udp", "-c",
                               "ff11:7079:7468:6f6e:6465:6d6f:6d63:6173", "--bus-kwargs",
                               f"port={PORT + 7}", "-f", str(log)],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        time.sleep(2.0)                                  # python-can's start, the join
        r, _ = rig(tmp_path, "--scenario", str(scenario_file(tmp_path, port=PORT + 7)),
                   "--duration", "1", "--no-trace")
        assert r.returncode == 0, r.stderr
    finally:
        logger.send_signal(signal.SIGINT)
        logger.communicate(timeout=30)
    d = subprocess.run([sys.executable, "-m", "cantools", "decode", "--single-line",
                        str(SUSPENSION_DBC)], stdin=log.open(), capture_output=True, text=True,
                       timeout=120)
    assert d.returncode == 0, d.stderr
    assert d.stdout.count("SensorFrame(") >= 1000 and d.stdout.count("ForceCommand(") >= 990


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


def test_every_status_signal_carries_what_the_node_counted(clean_run):
    """Every status frame of the run, decoded: counters only grow and end at the node's own
    final counts; CmdFlags and SensorClipFlags match what each node recorded, frame by frame."""
    from suspension_hil.can.codec import Codec
    out, _ = clean_run
    codec = Codec.from_file(SUSPENSION_DBC)
    decoded = {}
    for fid, data in parse_log(out / "can.log"):
        frame = codec.decode(fid, data)
        decoded.setdefault(frame.name, []).append(frame.values)
    plant = json.loads((out / "plant.json").read_text())
    ctrl = json.loads((out / "controller.json").read_text())
    ptrace, ctrace = np.load(out / "plant_trace.npz"), np.load(out / "controller_trace.npz")
    invalid = lambda c: c["bad_crc"] + c["bad_length"] + c["undecodable"]    # noqa: E731
    finals = {"PlantStatus": {"PlantMode": Mode.STOPPED, "PlantLinkCompromised": 0,
                              "PlantFailSafe": int(ptrace["fail_safe"][-1]),
                              "PlantOverruns": plant["loop"]["overruns"],
                              "PlantDeadlineMisses": plant["deadline_misses"],
                              "PlantInvalidFrames": invalid(plant["link"]["received"]["ForceCommand"])},
              "ControllerStatus": {"CtrlMode": Mode.STOPPED, "CtrlDegraded": 0,
                                   "CtrlLinkCompromised": 0, "CtrlPreviewValid": 0,
                                   "CtrlEstimatorValid": 1, "CtrlOverruns": ctrl["overruns"],
                                   "CtrlDeadlineMisses": ctrl["deadline_misses"],
                                   "CtrlInvalidFrames": invalid(ctrl["link"]["received"]["SensorFrame"])}}
    for name, final in finals.items():
        frames = decoded[name]
        assert frames[-1] == {**frames[-1], **final}, (name, frames[-1], final)
        for key in final:
            if key.endswith(("Overruns", "Misses", "Frames")):
                series = [f[key] for f in frames]
                assert series == sorted(series), (name, key)
    k_hat = ctrace["k_hat"][-1]
    assert decoded["ControllerStatus"][-1]["CtrlAdaptiveGainLog"] == pytest.approx(
        np.log10(k_hat), abs=0.051)
    for name, counter in (("PlantStatus", "PlantStatusCounter"),
                          ("ControllerStatus", "CtrlStatusCounter")):     # E2E like the rest
        assert np.all(np.diff([f[counter] for f in decoded[name]]) % 15 == 1), name
    # the flags, frame by frame: SensorClipFlags as the plant recorded them, CmdFlags as the
    # controller did (bit 0 clamped: some, since the limit is 2.4 kN; bit 1 estimator ready)
    # (the wait phase's frames, SENSOR_WAIT, and their answers in mode wait are no run cycle)
    clip = [f["SensorClipFlags"] for f in decoded["SensorFrame"]
            if not f["SensorClipFlags"] & SENSOR_WAIT]
    assert clip == ptrace["sensor_flags"].astype(int).tolist()
    commands = [f for f in decoded["ForceCommand"] if f["CmdMode"] != Mode.WAIT]
    flags = [f["CmdFlags"] for f in commands]
    assert sum(f & 1 for f in flags) == ctrl["commands_clamped"] == \
        int(np.sum(ctrace["cmd_flags"].astype(int) & 1)) > 0
    assert all(abs(f["Force"]) == 2400.0 for f in commands if f["CmdFlags"] & 1)
    assert all(f & 2 for f in flags)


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
        check_time_only_losses(counts)
    # each engagement is released unless the run ended inside one (a hiccup in the last cycles
    # can leave a node degraded with no frames left to recover on): the trace says which
    last_event = lambda node: node["events"][-1][1] if node["events"] else ""  # noqa: E731
    still_engaged = int(last_event(plant) == "fail-safe engaged")
    assert plant["fail_safe_engaged"] >= 2, why
    assert plant["fail_safe_released"] == plant["fail_safe_engaged"] - still_engaged, why
    still_degraded = int(last_event(ctrl).startswith("degraded"))
    assert ctrl["degraded_entered"] >= 1, why
    assert ctrl["recovered"] == ctrl["degraded_entered"] - still_degraded, why
    assert m["complete"]
    assert m["link_verdict"]["verdict"] == "degraded by injected faults", m["link_verdict"]


def test_a_clean_run_says_so_and_lists_its_files(clean_run):
    _, m = clean_run
    v = m["link_verdict"]
    assert v["verdict"] == "clean" and v["failure"] is None, v
    assert all(state.startswith(("present", "written")) for state in m["files"].values())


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


def test_rig_benchmark_runs_the_floor_and_both_transports_interleaved(tmp_path):
    r = subprocess.run(HIL + ["bench", "--rig", "--rig-duration", "2", "--rounds", "1", "--out",
                              str(tmp_path / "bench")], cwd=ROOT, capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    b = json.loads((tmp_path / "bench/rig_bench.json").read_text())
    assert b["floor"]["cyclic"][0]["cycles"] == 2000
    assert b["floor"]["pingpong"][0]["rtt_us"]["n"] > 1900
    for t, interface in (("hil_udp", "hil_udp"), ("udp_multicast", "udp_multicast"),
                         ("hil_udp, FMU plant", "hil_udp")):
        (run,) = b["rig"][t]
        m = json.loads((Path(run["folder"]) / "metrics.json").read_text())
        assert m["transport"]["interface"] == interface
        assert m["timing"]["plant_loop"]["cycles"] == 2000
        assert run["plant_cpu_work_us"] > 0 and run["controller_cpu_work_us"] > 0
        assert run["host_steal_ms"] is None or run["host_steal_ms"] >= 0    # from /proc/stat
        assert run["miss_period_s"] == (m["timing"]["miss_period"] or {}).get("period_s")
    for mode in ("poll", "shallow", "os"):
        (run,) = b["floor"]["cyclic_by_idle"][mode]
        assert run["cycles"] == 2000 and run["realtime"]["idle"]["mode"] in (mode, "os")
    (pair,) = b["floor"]["pingpong_idle_os"]
    assert pair["rtt_us"]["n"] > 1900 and pair["realtime"]["idle"] == {"mode": "os"}
    assert pair["peer"]["realtime"]["idle"] == {"mode": "os"}
    for t in ("hil_udp, CPUs halt when idle", "hil_udp, FMU plant, CPUs halt when idle"):
        (run,) = b["rig"][t]
        m = json.loads((Path(run["folder"]) / "metrics.json").read_text())
        assert m["timing"]["plant_realtime"]["idle"] == {"mode": "os"}
        assert m["timing"]["controller_realtime"]["idle"] == {"mode": "os"}
    fmu_os = json.loads((Path(b["rig"]["hil_udp, FMU plant, CPUs halt when idle"][0]["folder"])
                         / "fmu.json").read_text())
    assert fmu_os["cycles"] == 2000
    (run,) = b["rig"]["hil_udp"]
    m = json.loads((Path(run["folder"]) / "metrics.json").read_text())
    assert m["timing"]["plant_realtime"]["idle"]["mode"] == "poll"
    fmu = json.loads((Path(b["rig"]["hil_udp, FMU plant"][0]["folder"]) / "fmu.json").read_text())
    assert fmu["fmi_version"] == "2.0" and fmu["cycles"] == 2000
    (run,) = b["rig"]["hil_udp, SecOC"]
    m = json.loads((Path(run["folder"]) / "metrics.json").read_text())
    assert m["link"]["plant"]["secoc"]["peer_trips"] and m["link_verdict"]["verdict"] != \
        "compromised: second sender" and m["timing"]["plant_loop"]["cycles"] == 2000
    md = (tmp_path / "bench/rig_bench.md").read_text()
    for needle in ("ping-pong", "hil_udp", "udp_multicast", "controller CPU work p50 <= 80 us",
                   'idle = "shallow"', "CPUs halt when idle",
                   "FMU plant: miss rate <= 2x the floor pair's",
                   "SecOC: miss rate <= 2x the floor pair's", "steal ms (runs missing at a period)",
                   "FMU plant, CPUs halting: miss rate <= 2x the floor pair's",
                   "the same pair, CPUs left to halt"):
        assert needle in md, needle


def test_nodes_that_never_come_up_fail_the_start_and_name_the_setting(tmp_path):
    scenario = scenario_file(tmp_path, "[link]\nstartup_timeout_s = 0.001")
    r, out = rig(tmp_path, "--scenario", str(scenario))
    assert r.returncode == 1, r.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert "link.startup_timeout_s" in m["failure"] and m["complete"] is False


def test_a_first_rig_on_an_empty_numba_cache_readies_it_before_the_nodes_start(tmp_path):
    """The first `hil rig` after setup, or after an edit of the kernel, used to fail: each node
    compiled its kernel while it got ready (the controller ~18 s, the plant ~4 s), and the
    plant stopped waiting (link.peer_timeout_s) before its controller was on the bus. Now the
    launcher has a new process fill the cache first (kernel.ensure_cached): the run passes, it
    says it compiled, and both nodes only loaded. A second run reads only the stamp; a stamp
    that names something else (here another numba) has the cache loaded again, not compiled."""
    import os
    cache = tmp_path / "numba-cache"
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache))
    r, out = rig(tmp_path, "--scenario", str(scenario_file(tmp_path, port=PORT + 127)),
                 "--no-trace", "--duration", "1", env=env)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "hil rig: compiled the kernel for this machine" in r.stderr, r.stderr[-3000:]
    for node in ("plant", "controller"):
        code = json.loads((out / f"{node}.json").read_text())["compiled_code"]
        assert code["compiled"] == 0 and code["loaded"] > 0, (node, code)
    probe = ("from suspension_hil import kernel; print(kernel.ensure_cached())")

    def ensure():
        p = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                           timeout=600, cwd=ROOT, env=env)
        assert p.returncode == 0, p.stderr
        return p.stdout.strip()
    assert ensure() == "None"                     # the stamp holds: nothing loaded
    stamp = cache / "kernel.stamp"
    stamp.write_text(stamp.read_text().replace('"numba"', '"numba-was"'))
    again = ensure()
    assert "'compiled': 0" in again and "'loaded': 0" not in again, again
