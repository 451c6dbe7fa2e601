"""Road preview over the link: the PreviewFrame round-trips through the codec and the monitor,
the controller takes one reading per sensor frame, the preview laws through the rig's link (both
nodes in lockstep) match the plain lockstep, and a preview lost on the bus makes the law its
feedback law, says so in ControllerStatus, and returns without a step in force."""
import math

import can
import numpy as np
import pytest

from suspension_hil.can.codec import Codec
from suspension_hil.can.monitor import Receiver
from suspension_hil.can.preview import HEIGHTS, SAMPLES, PreviewQueue, preview_readings, preview_values
from suspension_hil.dbc import SUSPENSION_DBC
from suspension_hil.scenario import resolve
from suspension_hil.sim.linked import lockstep, merged_trace, rows
from suspension_hil.sim.lockstep import simulate
from suspension_hil.sim.metrics import physical_metrics

pytestmark = pytest.mark.unit
PREVIEW_ID = 0x102


def scenario(law="fapismc-preview", duration=4.0, faults=(), **plant_preview):
    return resolve({"run": {"duration_s": duration, "seed": 2},
                    "plant": {"road": "iso8608:C", "preview": {"enabled": True, **plant_preview}},
                    "controller": {"law": law}, "faults": list(faults)})


def test_the_preview_frame_round_trips_through_the_codec_and_the_monitor():
    codec, rx_codec = Codec.from_file(SUSPENSION_DBC), Codec.from_file(SUSPENSION_DBC)
    height_range = codec.signal_range("PreviewFrame", HEIGHTS[0])
    assert codec.protected("PreviewFrame") and len(HEIGHTS) == SAMPLES == 4
    assert codec.message("PreviewFrame").cycle_time == 4       # every fourth 1-ms cycle
    readings = [0.0123, math.nan, -0.2048, 0.31]               # a dropout, the edge, beyond it
    values = preview_values(readings, height_range)
    assert values["PreviewValid"] == 0b0101                     # beyond the range: not valid
    receiver = Receiver(rx_codec, {"PreviewFrame": 0.004})
    got = []
    for k in range(30):
        enc = codec.encode("PreviewFrame", preview_values([r + 1e-4 * k for r in readings],
                                                          height_range))
        if k == 10:
            continue                                            # one lost on the way
        data = enc.data if k != 20 else bytes([enc.data[0] ^ 1]) + enc.data[1:]   # bad CRC
        frame = receiver.receive(can.Message(arbitration_id=enc.frame_id, data=data,
                                             is_extended_id=False), 0.004 * k)
        if frame is not None:
            got.append((k, preview_readings(frame.values)))
    counts = receiver.monitors["PreviewFrame"].counts
    assert counts["lost"] == 1 and counts["bad_crc"] == 1 and counts["accepted"] == 28
    for k, r in got:
        assert r[0] == pytest.approx(0.0123 + 1e-4 * k, abs=1e-12)
        assert math.isnan(r[1]) and math.isnan(r[3])
    assert got[0][1][2] == -0.2048


def test_the_queue_hands_out_one_reading_per_sensor_frame_then_nan():
    q = PreviewQueue()
    assert math.isnan(q.take()) and q.readings_missing == 1
    q.put([1.0, 2.0, math.nan, 4.0])
    assert [q.take() for _ in range(3)][:2] == [1.0, 2.0]
    q.put([5.0, 6.0, 7.0, 8.0])                     # a new frame replaces what was left
    assert [q.take() for _ in range(5)][:4] == [5.0, 6.0, 7.0, 8.0]
    assert q.frames == 2 and q.readings_missing == 3


def test_the_preview_law_through_the_link_matches_the_plain_lockstep():
    """The same readings reach the law one per cycle as offline (the frame's 0.1 mm is the
    sensor's resolution), so what differs is the sensor frames' quantization alone."""
    s = scenario()
    plant, ctrl = lockstep(s)
    linked = physical_metrics(merged_trace(rows(plant), rows(ctrl)), 1000.0, 50.0)
    plain = physical_metrics(simulate(s), 1000.0, 50.0)
    for key in ("body_acc_wk_rms", "tyre_load_ratio_rms", "force_rms"):
        assert linked[key] == pytest.approx(plain[key], rel=0.02), key
    report = ctrl.report()
    assert report["preview"]["frames"] >= s.steps // SAMPLES - 3 and report["preview"]["lost"] == 0
    assert report["preview"]["tyre_guard_cycles"] == ctrl.controller.law.guard.active >= 0
    # the readings it used are the plant's, cycle by cycle, apart from the first frames (before
    # the preview monitor was valid)
    used, sensed = rows(ctrl)["preview"], np.asarray(plant.plant.preview)
    idx = rows(ctrl)["index"].astype(int)
    both = ~np.isnan(used)
    np.testing.assert_array_equal(used[both], sensed[idx[both]])
    assert both.sum() >= 0.85 * len(used)                     # 10 % dropouts, the start
    assert rows(ctrl)["preview_valid"][100:].all()


def test_a_preview_lost_on_the_bus_falls_back_to_feedback_and_says_so_smoothly():
    drop = {"kind": "drop", "ids": [PREVIEW_ID], "start_s": 1.0, "stop_s": 2.0}
    s = scenario(duration=3.5, faults=[drop], dropout_rate=0.0)
    statuses = []

    def listen(k, bus, plant, ctrl):
        while (msg := bus.recv(0)) is not None:
            if msg.arbitration_id == 0x201:                 # ControllerStatus
                statuses.append(k)
                statuses.append(ctrl.link.codec.decode(0x201, bytes(msg.data)).values[
                    "CtrlPreviewValid"])

    plant, ctrl = lockstep(s, inject=listen)
    report = ctrl.report()
    assert report["preview"]["lost"] == 1
    events = [what for _, what in report["events"]]
    assert events.count("preview lost (no preview reading ahead of the wheel): feedback only") \
        == 1 and "preview back" in events
    said = dict(zip(statuses[::2], statuses[1::2]))
    assert said and all(v == 1 for k, v in said.items() if 50 < k < 1000)
    assert any(v == 0 for k, v in said.items() if 1300 < k < 2000)
    assert all(v == 1 for k, v in said.items() if k > 2400)
    tr = rows(ctrl)
    lost = tr["preview_valid"] == 0
    assert 1250 < np.flatnonzero(lost[500:])[0] + 500 < 1300  # after the ~0.25 s it holds
    rate_step = s.plant.actuator.rate_limit_n_per_s / s.plant.rate_hz
    assert np.abs(np.diff(tr["force_cmd"][10:])).max() <= rate_step + 1e-9


def test_the_estimator_restarting_after_lost_sensor_frames_keeps_the_road_ahead():
    """20 sensor frames lost: the controller degrades, recovers and restarts its estimator, but
    the preview readings kept coming, so the preview law keeps its buffer (no fallback)."""
    drop = {"kind": "drop", "ids": [0x100], "start_s": 1.0, "stop_s": 1.02}
    plant, ctrl = lockstep(scenario(duration=2.0, faults=[drop]))
    report = ctrl.report()
    assert report["recovered"] == 1 and report["degraded_entered"] == 1
    assert report["preview"]["lost"] == 0
    assert rows(ctrl)["preview_valid"][100:].all()


def test_the_speed_frame_round_trips_through_the_codec_and_the_monitor():
    from suspension_hil.can.preview import SpeedReading, speed_values
    codec, rx_codec = Codec.from_file(SUSPENSION_DBC), Codec.from_file(SUSPENSION_DBC)
    assert codec.protected("VehicleSpeed") and codec.message("VehicleSpeed").cycle_time == 10
    receiver = Receiver(rx_codec, {"VehicleSpeed": 0.01})
    taken = SpeedReading()
    for k in range(20):
        enc = codec.encode("VehicleSpeed", speed_values(math.nan if k == 5 else 50.0 + 0.017 * k))
        if k == 12:
            continue                                            # lost on the way
        frame = receiver.receive(can.Message(arbitration_id=enc.frame_id, data=enc.data,
                                             is_extended_id=False), 0.01 * k)
        taken.put(frame.values)
        got = taken.take()
        if k == 5:
            assert math.isnan(got)                              # the sensor had none
        else:
            assert got == pytest.approx(50.0 + 0.017 * k, abs=0.005)   # 0.01 km/h
        assert math.isnan(taken.take())                         # one cycle's reading, once
    counts = receiver.monitors["VehicleSpeed"].counts
    assert counts["lost"] == 1 and counts["accepted"] == 19
    assert taken.frames == 19 and taken.invalid == 1
    assert not receiver.monitors["VehicleSpeed"].poll(0.25)     # timed out: no speed


def test_a_speed_lost_on_the_bus_falls_back_to_feedback_and_says_why():
    speed_id = Codec.from_file(SUSPENSION_DBC).message("VehicleSpeed").frame_id
    drop = {"kind": "drop", "ids": [speed_id], "start_s": 1.0, "stop_s": 1.5}
    plant, ctrl = lockstep(scenario(duration=2.5, faults=[drop], dropout_rate=0.0))
    report = ctrl.report()
    assert report["speed"]["frames"] >= 190 and report["speed"]["losses"] == 1
    events = [what for _, what in report["events"]]
    assert "preview lost (no valid vehicle speed): feedback only" in events
    assert "preview back" in events
    valid = rows(ctrl)["preview_valid"]
    assert not valid[1100:1450].any() and valid[1700:].all() and valid[100:1000].all()
