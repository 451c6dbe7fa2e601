"""Both real-time nodes in one process on python-can's virtual bus, stepped in lockstep by a fake
clock: the node logic (lifecycle, monitors, fail-safe, degraded mode, counts) without the
scheduler's noise, and its physics against `hil sim` on the same scenario."""

import can
import numpy as np
import pytest

from tests.helpers.spoof import spoof_command

from suspension_hil.runtime.lifecycle import Mode
from suspension_hil.sim.metrics import physical_metrics, scenario_metrics
from suspension_hil.sim.linked import FakeClock, lockstep, merged_trace, rows  # noqa: F401
from suspension_hil.scenario import resolve
from suspension_hil.sim.lockstep import simulate

pytestmark = pytest.mark.unit


def metrics_of(plant, ctrl, scenario):
    return physical_metrics(merged_trace(rows(plant), rows(ctrl)), scenario.plant.rate_hz,
                            scenario.plant.speed_kmh)


@pytest.mark.parametrize("law, road", [("fapismc-designed", "bump"), ("lqr-comfort", "iso8608:C"),
                                       ("passive", "bump")])
def test_nodes_on_the_virtual_bus_match_hil_sim(law, road):
    s = resolve({"run": {"duration_s": 2.0}, "plant": {"road": road},
                 "controller": {"law": law}})
    plant, ctrl = lockstep(s)
    rig, sim = metrics_of(plant, ctrl, s), scenario_metrics(simulate(s), s)
    # differences: the link's quantization and the first frames before both monitors are valid
    for key in ("body_acc_rms", "body_acc_wk_rms", "susp_travel_max", "tyre_load_ratio_max"):
        assert rig[key] == pytest.approx(sim[key], rel=0.01), key
    assert plant.events.deadline_misses == 0 and ctrl.deadline_misses == 0
    assert plant.events.fail_safe_engaged == 0 and ctrl.degraded_entered == 0
    assert ctrl.mode == Mode.ACTIVE and plant.mode == Mode.ACTIVE


def test_each_trace_column_holds_its_own_quantity():
    """The nodes write a cycle's row in one call (runtime.record.Columns.put), in their
    TRACE_COLUMNS' order: each column is checked against what it must equal, so that a value
    in another's place fails (the travel and tyre deflection outputs are states x1 and x3;
    the controller reads what the plant measured, to the link's resolution)."""
    s = resolve({"run": {"duration_s": 0.5}, "plant": {"road": "iso8608:C"},
                 "controller": {"law": "lqr-comfort"}})
    plant, ctrl = lockstep(s)
    p, c = rows(plant), rows(ctrl)
    n, dt = len(p["t"]), 1.0 / s.plant.rate_hz
    np.testing.assert_allclose(p["t"], np.arange(n) * dt)
    np.testing.assert_array_equal(p["road"], plant.plant.road[:n])
    np.testing.assert_allclose(p["y_susp_travel"], p["x_susp_travel"], atol=1e-15)
    np.testing.assert_allclose(p["y_tyre_defl"], p["x_tyre_defl"], atol=1e-15)
    assert np.all(p["mode"] == int(Mode.ACTIVE)) and not p["fail_safe"].any()
    assert not p["deadline_miss"].any() and np.all(p["sensor_flags"] == 0)
    assert np.all(np.abs(p["force_used"]) <= s.plant.actuator.force_limit_n)
    assert np.all(np.diff(p["wall_time"]) >= 0) and np.all(np.isfinite(p["tyre_load_ratio"]))
    idx = c["index"].astype(int)
    np.testing.assert_allclose(c["t"], idx * dt)
    for name, lsb in (("meas_body_acc", 0.002), ("meas_susp_travel", 1e-5),
                      ("meas_tyre_defl", 5e-6)):
        assert np.max(np.abs(c[name] - p[name][idx])) <= lsb, name
    assert np.all(c["mode"] == int(Mode.ACTIVE)) and np.all(c["compute_us"] >= 0)
    np.testing.assert_allclose(c["sensor_interval_us"][1:], 1e6 * dt)     # the fake clock's
    cpu = c["cpu_work_us"]          # measured on every 10th frame (timing.cpu_sample_every)
    assert np.all(cpu[::10] >= 0) and np.isnan(np.delete(cpu, np.s_[::10])).all()
    assert np.all(np.isnan(c["preview"]))
    np.testing.assert_allclose(c["force_cmd"][:-1], p["force_used"][idx[:-1] + 1], atol=0.5)


def test_the_wait_phase_makes_both_monitors_valid_with_zero_force_before_the_run():
    """The plant's wait frames are answered with zero force until its command monitor is
    valid; then the run's first frame is answered at once, and its answer is the first force."""
    s = resolve({"run": {"duration_s": 0.05}, "plant": {"road": "step:0.05"},
                 "controller": {"law": "lqr"}})
    plant, ctrl = lockstep(s)
    recover = s.link.monitor.recover_frames
    assert ctrl.wait_frames == recover                # answered until the monitor took them
    assert plant.start_signal["frame"] == "ForceCommand"
    assert plant.trace["force_used"][0] == 0          # nothing answers frame 0 before cycle 0
    assert ctrl.trace["index"][0] == 0                # the run counts from its first frame
    assert plant.trace["force_used"][1] == pytest.approx(ctrl.trace["force_cmd"][0], abs=0.2)
    assert plant.events.deadline_misses == 0


def test_command_drops_engage_and_release_the_fail_safe_with_exact_counts():
    faults = [{"kind": "drop", "ids": [0x101], "direction": "rx", "start_s": 0.5, "stop_s": 0.55},
              {"kind": "drop", "ids": [0x101], "direction": "rx", "start_s": 1.2, "stop_s": 1.21}]
    s = resolve({"run": {"duration_s": 2.0}, "plant": {"road": "iso8608:C"},
                 "controller": {"law": "fapismc-designed"}, "faults": faults})
    plant, ctrl = lockstep(s)
    monitor = plant.link.monitor("ForceCommand")
    assert plant.faults.total("drop", 0x101) == 60
    assert monitor.counts["lost"] == 60 and monitor.counts["timeouts"] == 2
    assert plant.events.fail_safe_engaged == 2 and plant.events.fail_safe_released == 2
    fail_safe = plant.trace["fail_safe"][:plant.trace.rows].astype(bool)
    assert np.all(plant.trace["force_used"][fail_safe] == 0)
    # held while fresh, then fail-safe: misses cover every cycle without its command
    assert plant.events.deadline_misses >= 60
    assert ctrl.degraded_entered == 0                 # the controller saw every sensor frame


def test_sensor_drops_degrade_the_controller_and_it_recovers():
    faults = [{"kind": "drop", "ids": [0x100], "direction": "tx", "start_s": 0.8, "stop_s": 0.85}]
    s = resolve({"run": {"duration_s": 1.5}, "plant": {"road": "iso8608:C"},
                 "controller": {"law": "fapismc-designed"}, "faults": faults})
    plant, ctrl = lockstep(s)
    sensors = ctrl.link.monitor("SensorFrame")
    assert plant.faults.total("drop", 0x100) == 50 == sensors.counts["lost"]
    assert ctrl.degraded_entered == 1 and ctrl.recovered == 1
    assert ctrl.mode == Mode.ACTIVE
    modes = ctrl.trace["mode"][:ctrl.trace.rows]
    assert Mode.DEGRADED in modes
    # both sides time out after the same 3 cycles; the controller's own zero-force commands
    # then release the plant's fail-safe within a few cycles, long before the frames return
    assert plant.events.fail_safe_engaged == plant.events.fail_safe_released == 1
    assert plant.trace["fail_safe"][:plant.trace.rows].sum() < 10


def _on_the_wire(codec, force: float) -> float:
    """The force as the plant decodes it from a ForceCommand (the link's quantization)."""
    enc = codec.encode("ForceCommand", {"Force": force})
    return codec.decode(enc.frame_id, enc.data).values["Force"]


def _commands_by_frame(plant, ctrl) -> dict[int, float]:
    """The controller's command answering each sensor frame, as the plant decodes it."""
    c = rows(ctrl)
    codec = plant.link.codec
    return {int(i): _on_the_wire(codec, f) for i, f in zip(c["index"], c["force_cmd"])}


def test_a_corrupted_command_is_never_applied_and_the_last_good_one_is_held():
    faults = [{"kind": "corrupt", "ids": [0x101], "direction": "rx", "probability": 0.05}]
    s = resolve({"run": {"duration_s": 1.5}, "plant": {"road": "iso8608:C"},
                 "controller": {"law": "lqr-comfort"}, "faults": faults})
    plant, ctrl = lockstep(s)
    corrupted = plant.faults.total("corrupt", 0x101)
    assert plant.link.monitor("ForceCommand").counts["bad_crc"] == corrupted > 20
    p, answered = rows(plant), _commands_by_frame(plant, ctrl)
    start = s.link.monitor.recover_frames + 1
    misses = 0
    for k in range(start, len(p["t"])):
        if p["fail_safe"][k]:
            assert p["force_used"][k] == 0.0, k
        elif p["deadline_miss"][k]:     # frame k-1's answer was corrupted: the last good one holds
            misses += 1
            assert p["force_used"][k] == p["force_used"][k - 1], k
        else:                           # the answer to frame k-1, exactly as the controller sent it
            assert p["force_used"][k] == answered[k - 1], k
    assert misses >= corrupted - start and misses == plant.events.deadline_misses


def test_a_late_command_is_held_and_counted_then_applied_a_cycle_late():
    faults = [{"kind": "delay", "ids": [0x101], "direction": "rx", "start_s": 1.0, "stop_s": 1.1,
               "delay_s": 0.0008}]
    s = resolve({"run": {"duration_s": 1.5}, "plant": {"road": "iso8608:C"},
                 "controller": {"law": "lqr-comfort"}, "faults": faults})
    plant, ctrl = lockstep(s)
    delayed = plant.faults.total("delay", 0x101)
    assert delayed == 100
    p, answered = rows(plant), _commands_by_frame(plant, ctrl)
    late = np.flatnonzero(p["deadline_miss"])
    # each command of the window comes 0.3 cycles after the plant's next cycle: that cycle
    # misses and holds the previous answer, which is then one frame older than it should be
    assert len(late) == plant.events.deadline_misses == delayed
    assert not np.any(p["fail_safe"])                  # late, never lost: no timeout
    for k in late:
        assert p["force_used"][k] == answered[k - 2], k
    assert plant.link.monitor("ForceCommand").counts["lost"] == 0


def test_sensor_clip_flags_carry_the_adc_and_the_link_range():
    """A 0.25 m step: the tyre deflects beyond the link's ±0.164 m (its ADC reaches 0.3 m), and
    a 6 m/s² accelerometer clips: each sample's flags say which, as sent in the frame."""
    s = resolve({"run": {"duration_s": 0.8}, "plant": {"road": "step:0.25", "sensors": {
        "tyre_defl": {"full_scale": 0.3}, "body_acc": {"full_scale": 6.0}}},
        "controller": {"law": "passive"}})
    plant, ctrl = lockstep(s)
    p = rows(plant)
    lo, hi = plant.link.codec.signal_range("SensorFrame", "TyreDefl")
    beyond_link = (p["meas_tyre_defl"] < lo) | (p["meas_tyre_defl"] > hi)
    adc_clipped = np.abs(p["meas_body_acc"]) >= 6.0
    assert beyond_link.any() and adc_clipped.any()
    flags = p["sensor_flags"].astype(int)
    np.testing.assert_array_equal((flags >> 2) & 1, beyond_link)
    np.testing.assert_array_equal(flags & 1, adc_clipped)
    assert plant.events.link_clamped == int(beyond_link.sum())


def _status_frame(mode, counter=None, valid_crc=True):
    """A PlantStatus as a spoofer would make it with its own codec: the contract's layout, a CRC
    that checks (E2E has no secret) or not, and a counter of its choosing."""
    from suspension_hil.can import e2e
    from suspension_hil.can.codec import Codec
    from suspension_hil.dbc import SUSPENSION_DBC
    enc = Codec.from_file(SUSPENSION_DBC).encode("PlantStatus", {"PlantMode": mode})
    data = bytearray(enc.data)
    if counter is not None:
        e2e.protect(data, enc.frame_id, counter)
    if not valid_crc:
        data[0] ^= 0xFF
    return can.Message(arbitration_id=enc.frame_id, data=bytes(data), is_extended_id=False)


@pytest.mark.parametrize("valid_crc", [False, True])
def test_one_spoofed_stop_request_does_not_stop_the_controller(valid_crc):
    s = resolve({"run": {"duration_s": 1.5}, "plant": {"road": "iso8608:C"},
                 "controller": {"law": "lqr-comfort"}})

    def spoof(k, bus, plant, ctrl):      # the next counter the plant would send, or a bad CRC
        if k == 1000:
            bus.send(_status_frame(Mode.STOPPED, valid_crc=valid_crc,
                                   counter=plant.link.codec._by_name["PlantStatus"].counter))
    plant, ctrl = lockstep(s, inject=spoof)
    status = ctrl.link.monitor("PlantStatus")
    assert ctrl.stopped_by is None                     # the run went on to its end
    if valid_crc:   # the real plant's next status repeats the counter: a second sender, so the
        assert status.counts["second_sender"] + status.counts["frozen"] >= 1, status.counts
        assert ctrl.compromised and ctrl.mode == Mode.DEGRADED    # degraded, and says so
    else:
        assert status.counts["bad_crc"] == 1 and ctrl.mode == Mode.ACTIVE


def test_a_counter_following_spoofer_is_a_second_sender_and_the_plant_holds_its_fail_safe():
    """A spoofer sends a 3000 N command with the controller's next counter, echoing the right
    sensor frame, just before the real one: the spoof's CRC checks, but the real command then
    comes with the same counter within half a cycle, which no single sender does."""
    from suspension_hil.can.codec import Codec
    from suspension_hil.dbc import SUSPENSION_DBC
    s = resolve({"run": {"duration_s": 1.2}, "plant": {"road": "iso8608:C"},
                 "controller": {"law": "lqr-comfort"}})
    spoofer = Codec.from_file(SUSPENSION_DBC)

    def spoof(k, bus, plant, ctrl):
        if k == 800:
            spoof_command(spoofer, bus, plant, ctrl)
    plant, ctrl = lockstep(s, inject=spoof)
    p = rows(plant)
    assert plant.link.monitor("ForceCommand").counts["second_sender"] == 1
    assert plant.compromised and plant.events.fail_safe_engaged == 1
    assert plant.events.fail_safe_released == 0                 # held for the rest of the run
    assert np.all(p["force_used"][801:] == 0.0) and np.all(p["fail_safe"][801:] == 1)
    assert np.max(np.abs(p["force_used"])) < 3000.0             # the spoof never acted
