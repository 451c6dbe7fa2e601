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
    """Exactly, a stall of the recorded controller included: the log's answer stamps tell when
    it handled each frame, and the replay handles them then."""
    r, result = _replay(str(recorded / "can.log"), "--out", str(recorded / "replay"))
    assert r.returncode == 0, r.stderr
    assert result["law"] == "fapismc-designed" and result["recorded"] >= 2990
    assert result["same"], result
    assert result["identical"] == result["recorded"] == result["replayed"]
    strict, _ = _replay(str(recorded / "can.log"), "--tolerance", "0")
    assert strict.returncode == 0
    assert (recorded / "replay" / "replay.json").is_file()


@pytest.mark.rig
def test_another_controller_replayed_shows_where_and_how_much_it_differs(recorded):
    r, result = _replay(str(recorded / "can.log"), "--controller", "lqr-comfort",
                        "--tolerance", "1.0")
    assert r.returncode == 1, r.stderr                    # commands differ by more than 1 N
    assert result["law"] == "lqr-comfort" and result["identical"] < result["recorded"] // 2
    assert result["max_abs_diff_n"] > 1.0 and result["first_difference"] is not None


@pytest.mark.unit
def test_a_log_cut_in_its_last_line_is_read_to_its_last_whole_line_and_says_so(tmp_path):
    log = tmp_path / "can.log"
    log.write_text("(1.000000) can0 100#0011223344556677\n(1.001000) can0 101#0011223344556677\n"
                   "(1.002000) can0 100#00112")
    contents = read_log(log)
    assert len(contents.frames) == 2 and contents.lines == 2
    assert contents.cut == "(1.002000) can0 100#00112"
    assert "cut short, left out" in contents.summary(log)
    from suspension_hil.rig.report import log_counts
    assert log_counts(log) == {"100": 1, "101": 1}


@pytest.mark.unit
def test_a_can_log_write_that_fails_is_cut_back_to_its_last_whole_line(tmp_path, monkeypatch):
    """The second batch's write gets half through and then the disk is full: can.log keeps
    the first batch whole, the logger says how many frames it received and did not write."""
    import errno
    import os
    import uuid

    import can

    from suspension_hil.rig import canlog
    from suspension_hil.rig.watcher import BusWatcher
    channel = uuid.uuid4().hex
    rx, tx = (can.Bus(interface="virtual", channel=channel) for _ in range(2))
    calls = []
    real_write = os.write

    def failing_write(fd, data):
        calls.append(len(data))
        if len(calls) == 2:
            real_write(fd, bytes(data[:len(data) // 2]))
            raise OSError(errno.ENOSPC, "No space left on device")
        return real_write(fd, data)
    monkeypatch.setattr(canlog.os, "write", failing_write)
    path = tmp_path / "can.log"
    log = canlog.CanLog(rx, path, "can0", BusWatcher(1000.0), batch_s=0.01)
    log._stop.set()                    # one batch per drain, driven here by hand
    for batch in range(3):
        for k in range(5):
            tx.send(can.Message(arbitration_id=0x100, data=bytes([batch, k]),
                                is_extended_id=False))
        log._queue.put(log._drain())
        log.frames += 5
    log._queue.put(None)
    log._write()
    log._threads = ()
    figures = log.stop()
    rx.shutdown()
    tx.shutdown()
    contents = read_log(path)
    assert len(contents.frames) == 5 and not contents.cut
    assert figures["written"] == 5 and figures["not_written"] == 10
    assert "No space left on device" in figures["failure"]


@pytest.mark.unit
def test_a_preview_law_replays_exactly_from_the_plants_frames_preview_and_speed_included():
    """The preview laws need the road ahead and the speed as the controller had them: the
    replay feeds PreviewFrame and VehicleSpeed too (it once fed SensorFrame and PlantStatus
    only, so a preview law replayed as its feedback law)."""
    from suspension_hil.rig.replay import replay
    s, log = _lockstep_log({"run": {"duration_s": 1.5, "seed": 3},
                            "plant": {"road": "iso8608:C", "preview": {"enabled": True}},
                            "controller": {"law": "lqr-preview"}})
    ids = {m.arbitration_id for m in log}
    assert {0x100, 0x101, 0x102, 0x103} <= ids
    result = replay(log, s)
    assert result["identical"] >= result["recorded"] - 2 and result["recorded"] >= 1400, \
        {k: v for k, v in result.items() if not k.endswith("force")}
    without = replay([m for m in log if m.arbitration_id not in (0x102, 0x103)], s)
    assert without["identical"] < without["recorded"] // 2         # the law ran blind


@pytest.mark.unit
def test_repeated_sensor_frames_have_no_answer_and_the_timer_sends_between_are_not_theirs():
    """Duplicated frames and a frozen counter: the controller takes none of the repeats (it
    went degraded on the frozen ones, its timer sending zero force with the last counter's
    echo) and the replay pairs no timer send with a repeat; every answer is the recorded one."""
    from suspension_hil.rig.replay import replay
    s, log = _lockstep_log({"run": {"duration_s": 0.6, "seed": 3},
                            "plant": {"road": "iso8608:C"},
                            "controller": {"law": "fapismc-designed"},
                            "faults": [{"kind": "duplicate", "ids": [0x100], "direction": "tx",
                                        "start_s": 0.1, "stop_s": 0.2, "probability": 0.1},
                                       {"kind": "freeze_counter", "ids": [0x100],
                                        "direction": "tx", "start_s": 0.3, "stop_s": 0.32}]})
    result = replay(log, s)
    assert result["timer_sends"]["recorded"] >= 5, result["timer_sends"]
    assert result["same"] and result["identical"] == result["recorded"] >= 560, \
        {k: v for k, v in result.items() if not k.endswith("force")}


@pytest.mark.unit
def test_a_replay_that_pauses_judges_the_frames_by_their_recorded_times(monkeypatch):
    """The node under replay sees each frame's recorded stamp: a pause of the replaying
    process (a lazy import, the collector, a loaded machine) is no stall of the plant. The
    virtual bus once stamped the frames anew, and a 30 ms pause degraded the replay."""
    import time

    from can.interfaces.virtual import VirtualBus

    from suspension_hil.rig.replay import replay
    s, log = _lockstep_log({"run": {"duration_s": 0.5, "seed": 3}, "plant": {"road": "iso8608:C"},
                            "controller": {"law": "fapismc-designed"}})
    send, calls = VirtualBus.send, []

    def pausing(self, msg, timeout=None):
        calls.append(1)
        if len(calls) == 200:
            time.sleep(0.03)
        return send(self, msg, timeout)
    monkeypatch.setattr(VirtualBus, "send", pausing)
    result = replay(log, s)
    assert len(calls) > 200
    assert result["identical"] >= result["recorded"] - 2 and result["recorded"] >= 480, \
        {k: v for k, v in result.items() if not k.endswith("force")}


def _lockstep_log(entries):
    """A scenario's lockstep run (both nodes on the virtual bus) as a CAN log: every frame,
    stamped with its cycle's time from 100 s."""
    import can

    from suspension_hil.scenario import resolve
    from suspension_hil.sim.linked import lockstep
    s = resolve(entries)
    log: list[can.Message] = []

    def listen(k, bus, plant, ctrl):
        while (msg := bus.recv(0)) is not None:
            msg.timestamp = 100.0 + k / s.plant.rate_hz
            log.append(msg)
    lockstep(s, inject=listen)
    return s, log


@pytest.mark.unit
def test_answers_are_compared_frame_by_frame_so_one_missing_is_one_difference():
    """A replay that did not answer one frame (or answered one more) differs there and only
    there: the rest pair up by the frame they answer, not by their place in the list."""
    from suspension_hil.rig.replay import Commands, compare
    rec = Commands({2 * k: (float(k), k % 15, 2) for k in range(20)})
    assert compare(rec, rec)["same"] and compare(rec, rec)["identical"] == 20
    missed = Commands({p: a for p, a in rec.answers.items() if p != 0})
    r = compare(rec, missed)
    assert (r["identical"], r["only_recorded"], r["only_replayed"], r["first_difference"],
            r["same"]) == (19, 1, 0, 0, False)
    more = Commands({**rec.answers, 1: (5.0, 1, 2)})
    r = compare(rec, more)
    assert (r["identical"], r["only_replayed"], r["same"]) == (20, 1, False)
    other = Commands({**rec.answers, 10: (99.0, 5, 2)})
    r = compare(rec, other)
    assert (r["identical"], r["first_difference"], r["max_abs_diff_n"]) == (19, 5, 94.0)


@pytest.mark.unit
def test_a_controller_that_fell_behind_is_replayed_exactly_degraded_episode_included():
    """The recorded controller handled ten sensor frames late, in one burst: its frames went
    stale on its own clock, it went degraded (zero force, its timer sending) and recovered
    (its estimator reset). The log shows when it handled each frame (its answer's stamp), and
    the replay handles them then: the same answers, the episode included (a replay on the
    frames' own stamps never went degraded and differed from the recovery on)."""
    import can

    from suspension_hil.rig.replay import replay
    from suspension_hil.runtime.lifecycle import Mode
    from suspension_hil.scenario import resolve
    from suspension_hil.sim.linked import FakeClock, build_controller_node, build_plant
    s = resolve({"run": {"duration_s": 0.6, "seed": 3}, "plant": {"road": "iso8608:C"},
                 "controller": {"law": "fapismc-designed"}})
    channel, clock, log = "stall-replay", FakeClock(), []
    buses = [can.Bus(interface="virtual", channel=channel) for _ in range(3)]
    plant = build_plant(s, buses[0], clock, frame_timestamps=False)
    ctrl = build_controller_node(s, buses[1], clock, frame_timestamps=False)
    ctrl.mode = Mode.WAIT

    def record():
        while (msg := buses[2].recv(0)) is not None:
            msg.timestamp = 100.0 + clock.t
            log.append(msg)
    dt = 1 / s.plant.rate_hz
    for k in range(-8, s.steps):           # the wait phase, then the run
        clock.t = k * dt
        plant.drain()
        plant.wait_step() if k < 0 and not plant.peer_answered else plant.cycle(max(k, 0))
        record()
        if not 300 <= k < 310:             # the controller stalls for ten cycles
            clock.t = (k + 0.5) * dt
            while ctrl.service(0):
                pass
            record()
    for bus in buses:
        bus.shutdown()
    assert ctrl.recovered == 1 and ctrl.estimator_resets == 0, ctrl.events
    result = replay(log, s)
    assert result["same"] and result["identical"] == result["recorded"] >= 550, \
        {k: v for k, v in result.items() if not k.endswith("force")}
