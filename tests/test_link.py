"""Receive monitors driven by the fault-injection bus over python-can's virtual bus.

Time is a fake clock advanced one cycle per frame, so every count is exact: each fault the bus
injects must be detected as its own kind, and no faulty frame may be accepted."""
import math
import uuid

import can
import numpy as np
import pytest

from suspension_hil.dbc import SUSPENSION_DBC
from suspension_hil.can.codec import Codec
from suspension_hil.config import ConfigError
from suspension_hil.can.faults import FaultBus
from suspension_hil.can.settings import FaultRule, parse_rules
from suspension_hil.can.monitor import FAULT_COUNTS, MonitorConfig, Receiver

pytestmark = pytest.mark.unit

CYCLE = 0.001
SENSOR = 0x100


class FakeClock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


class Link:
    """A sender with a fault bus, a receiver with a monitor, on one virtual channel."""

    def __init__(self, rules, seed=7, config=MonitorConfig()):
        channel = uuid.uuid4().hex
        self.clock = FakeClock()
        self.codec = Codec.from_file(SUSPENSION_DBC)
        self.rx_codec = Codec.from_file(SUSPENSION_DBC)
        self.faults = FaultBus(can.Bus(interface="virtual", channel=channel), rules, seed,
                               protected_ids=[SENSOR, 0x101], clock=self.clock)
        self.rx = can.Bus(interface="virtual", channel=channel)
        self.receiver = Receiver(self.rx_codec, {"SensorFrame": CYCLE}, config)
        self.accepted, self.sent_payloads = [], set()

    def run(self, frames):
        for k in range(frames):
            self.clock.t = k * CYCLE
            enc = self.codec.encode("SensorFrame", {"BodyAcc": math.sin(k / 7.0),
                                                    "SuspTravel": 1e-5 * k})   # unique
            self.sent_payloads.add(enc.data)
            self.faults.send(can.Message(arbitration_id=enc.frame_id, data=enc.data,
                                         is_extended_id=False))
            self.drain()
        self.faults.shutdown()                 # releases what is still held
        self.drain()
        self.rx.shutdown()
        return self

    def drain(self):
        while (msg := self.rx.recv(0)) is not None:
            frame = self.receiver.receive(msg, self.clock.t)
            if frame is not None:
                self.accepted.append(bytes(msg.data))
            self.receiver.poll(self.clock.t)

    @property
    def counts(self):
        return self.receiver.monitors["SensorFrame"].counts

    def injected(self, kind):
        return self.faults.total(kind, SENSOR)


def assert_only(counts, **expected):
    for kind in FAULT_COUNTS:
        if kind != "timeouts":
            assert counts[kind] == expected.get(kind, 0), (kind, counts)


def test_clean_link_accepts_every_frame_and_becomes_valid():
    link = Link([]).run(500)
    assert link.counts["accepted"] == 500 and link.counts["frames"] == 500
    assert_only(link.counts)
    assert link.counts["timeouts"] == 0
    assert link.receiver.monitors["SensorFrame"].valid


@pytest.mark.parametrize("rules, kind, detected", [
    ([FaultRule("drop", ids=(SENSOR,), probability=0.1)], "drop", "lost"),
    ([FaultRule("burst", ids=(SENSOR,), p_enter=0.01, p_exit=0.05)], "burst", "lost"),
    ([FaultRule("duplicate", probability=0.1)], "duplicate", "duplicated"),
    ([FaultRule("corrupt", probability=0.1, bits=1)], "corrupt", "bad_crc"),
    ([FaultRule("corrupt", probability=0.1, bits=2)], "corrupt", "bad_crc"),
    ([FaultRule("stale", probability=0.05, age_frames=3)], "stale", "stale"),
    ([FaultRule("reorder", probability=0.05)], "reorder", "out_of_order"),
    ([FaultRule("freeze_counter", ids=(SENSOR,), start_s=0.5, stop_s=0.537)],
     "freeze_counter", "frozen"),
    # 15 and 30 frames in the window: the counter comes out of it at the frozen value (CI saw
    # it when a loaded plant sent 15 frames in a 20-ms freeze: the rig called it a 2nd sender)
    ([FaultRule("freeze_counter", ids=(SENSOR,), start_s=0.5, stop_s=0.5145)],
     "freeze_counter", "frozen"),
    ([FaultRule("freeze_counter", ids=(SENSOR,), start_s=0.5, stop_s=0.5295)],
     "freeze_counter", "frozen"),
])
def test_every_injected_fault_is_detected_as_such(rules, kind, detected):
    link = Link(rules).run(3000)
    n = link.injected(kind)
    assert n > 5, "the rule must have fired for the test to mean anything"
    assert_only(link.counts, **{detected: n})
    # nothing faulty was accepted: every accepted payload is one the sender made, once each
    assert len(set(link.accepted)) == len(link.accepted)
    assert set(link.accepted) <= link.sent_payloads
    unusable = sum(link.counts[k] for k in ("lost", "frozen", "bad_crc", "out_of_order"))
    assert link.counts["accepted"] == 3000 - unusable


def test_long_bursts_beyond_the_counter_range_are_counted_exactly_and_time_out():
    rules = [FaultRule("drop", ids=(SENSOR,), start_s=0.2, stop_s=0.24),       # 40 frames
             FaultRule("drop", ids=(SENSOR,), start_s=0.5, stop_s=0.508)]      # 8 frames
    link = Link(rules).run(1000)
    assert link.injected("drop") == 48
    assert_only(link.counts, lost=48)
    assert link.counts["lost_by_time"] == 30     # 40 lost: the counter says 10 (mod 15)
    assert link.counts["timeouts"] == 2 and link.counts["invalid_episodes"] == 2
    assert link.receiver.monitors["SensorFrame"].valid      # recovered afterwards


def test_combined_faults_are_each_counted_as_their_own_kind():
    rules = parse_rules([
        {"kind": "drop", "probability": 0.02},
        {"kind": "burst", "p_enter": 0.005, "p_exit": 0.2},
        {"kind": "duplicate", "probability": 0.02},
        {"kind": "stale", "probability": 0.02},
        {"kind": "reorder", "probability": 0.02},
    ])
    link = Link(rules, seed=11).run(5000)
    assert all(link.injected(k) > 10 for k in ("drop", "burst", "duplicate", "stale", "reorder"))
    assert_only(link.counts, lost=link.injected("drop") + link.injected("burst"),
                duplicated=link.injected("duplicate"), stale=link.injected("stale"),
                out_of_order=link.injected("reorder"))


def test_same_seed_same_faults_other_seed_other_faults():
    rules = [FaultRule("drop", probability=0.1), FaultRule("corrupt", probability=0.1)]
    a, b, c = (Link(rules, seed=s).run(1000) for s in (3, 3, 4))
    assert a.faults.report() == b.faults.report() and a.accepted == b.accepted
    assert a.faults.report() != c.faults.report()


def test_time_windows_and_ids_limit_a_rule():
    link = Link([FaultRule("drop", start_s=0.1, stop_s=0.2),
                 FaultRule("corrupt", ids=(0x101,))]).run(400)
    assert link.injected("drop") == 100
    assert link.faults.total("corrupt") == 0              # no 0x101 frames on this link
    assert_only(link.counts, lost=100)


def test_validity_drops_on_errors_and_needs_good_frames_in_a_row_to_return():
    cfg = MonitorConfig(recover_frames=5, max_errors=3)
    history = []
    link2 = Link([FaultRule("corrupt", start_s=0.1, stop_s=0.104)], config=cfg)
    m2 = link2.receiver.monitors["SensorFrame"]
    orig_drain = link2.drain

    def drain():
        orig_drain()
        history.append(m2.valid)
    link2.drain = drain
    link2.run(200)
    assert m2.counts["bad_crc"] == 4 and m2.counts["invalid_episodes"] == 1
    # valid before the window, invalid from the third bad frame, valid again later
    assert history[99] and not history[103] and history[-1]
    back = next(i for i in range(104, 200) if history[i])
    assert back - 103 >= cfg.recover_frames


def test_delay_and_jitter_keep_order_and_add_latency():
    link = Link([FaultRule("delay", direction="tx", delay_s=0.0025, jitter_s=0.002)])
    arrivals = []
    orig = link.receiver.receive

    def receive(msg, now):
        arrivals.append(now)
        return orig(msg, now)
    link.receiver.receive = receive
    link.run(300)
    assert link.injected("delay") == 300
    assert link.counts["accepted"] == 300
    assert_only(link.counts)                                  # in order: nothing lost
    # frame k left at k ms and came at the first send at or after its due time
    lateness = [t - k * CYCLE for k, t in enumerate(arrivals[:290])]   # not those flushed
    assert min(lateness) >= 0.0025 - 1e-12


def test_rx_direction_faults_apply_on_receive():
    channel = uuid.uuid4().hex
    sender = can.Bus(interface="virtual", channel=channel)
    rx = FaultBus(can.Bus(interface="virtual", channel=channel),
                  [FaultRule("drop", direction="rx", probability=0.5)], seed=1)
    for k in range(200):
        sender.send(can.Message(arbitration_id=0x300, data=[k % 256], is_extended_id=False))
    got = []
    while (msg := rx.recv(0)) is not None:
        got.append(msg.data[0])
    assert len(got) == 200 - rx.total("drop") and 50 < len(got) < 150
    assert got == sorted(got)
    sender.shutdown()
    rx.shutdown()


@pytest.mark.parametrize("entry, field", [
    ({"kind": "explode"}, "faults[0].kind"),
    ({"kind": "drop", "probability": 1.5}, "faults[0].probability"),
    ({"kind": "drop", "start_s": 2.0, "stop_s": 1.0}, "faults[0].stop_s"),
    ({"kind": "drop", "when": 1}, "faults[0].when"),
    ({"kind": "delay", "delay_s": -1.0}, "faults[0].delay_s"),
    ({"kind": "corrupt", "bits": 0}, "faults[0].bits"),
])
def test_bad_fault_rules_are_rejected_with_the_field_named(entry, field):
    with pytest.raises(ConfigError) as err:
        parse_rules([entry])
    assert err.value.field == field


def test_freeze_counter_needs_protected_ids():
    with pytest.raises(ConfigError, match="protected"):
        FaultBus(can.Bus(interface="virtual", channel=uuid.uuid4().hex),
                 [FaultRule("freeze_counter", ids=(0x200,))], seed=1, protected_ids=[0x100])


def test_malformed_input_is_counted_and_ignored_never_raised():
    codec = Codec.from_file(SUSPENSION_DBC)
    receiver = Receiver(codec, {"SensorFrame": CYCLE})
    good = codec.encode("SensorFrame", {"BodyAcc": 1.0}).data
    std = {"is_extended_id": False}
    inputs = [
        can.Message(arbitration_id=0x7FF, data=good, **std),              # unknown ID
        can.Message(arbitration_id=SENSOR, data=good),                    # extended: another ID
        can.Message(arbitration_id=SENSOR, data=good[:5], **std),         # wrong DLC
        can.Message(arbitration_id=SENSOR, data=bytes(8), **std),         # garbage, bad CRC
        can.Message(arbitration_id=SENSOR, data=b"\xff" * 8, **std),
        can.Message(arbitration_id=SENSOR, is_remote_frame=True, dlc=8, **std),   # remote frame
        can.Message(is_error_frame=True),                                 # error frame
        can.Message(arbitration_id=0x101, data=bytes(8), **std),          # known, unmonitored
        "not a frame", None,
    ]
    for i, msg in enumerate(inputs):
        assert receiver.receive(msg, i * CYCLE) is None
    report = receiver.report()
    assert report["receiver"] == {"error_frames": 1, "remote_frames": 1, "unknown_id": 2,
                                  "unmonitored": 1, "malformed": 2}
    assert report["SensorFrame"]["bad_length"] == 1 and report["SensorFrame"]["bad_crc"] == 2
    assert report["SensorFrame"]["accepted"] == 0 and not report["SensorFrame"]["valid"]


def test_a_backlog_handled_late_is_not_mistaken_for_lost_frames():
    """A node that stalls 20 ms then drains its queue: the frames' own timestamps say they came
    1 ms apart, so none is counted lost, though each was handled long after the last."""
    codec = Codec.from_file(SUSPENSION_DBC)
    receiver = Receiver(Codec.from_file(SUSPENSION_DBC), {"SensorFrame": CYCLE},
                        frame_timestamps=True)
    frames = [can.Message(arbitration_id=SENSOR, timestamp=k * CYCLE, is_extended_id=False,
                          data=codec.encode("SensorFrame", {"SuspTravel": 1e-5 * k}).data)
              for k in range(60)]
    for msg in frames[:10]:
        receiver.receive(msg, msg.timestamp)
    for msg in frames[10:]:                      # handled in one go, 20 ms late
        receiver.receive(msg, 0.078)
    counts = receiver.monitors["SensorFrame"].counts
    assert counts["accepted"] == 60 and counts["lost"] == 0
    assert counts["timeouts"] == 1               # it was late, and freshness says so


def test_a_stalled_sender_is_not_mistaken_for_fifteen_lost_frames():
    """After a 12 ms stall of the sender the next frame has counter gap 1: late, not 16 ahead.
    A burst of 16 lost frames, whose next frame comes on schedule, is still counted as 16."""
    codec = Codec.from_file(SUSPENSION_DBC)
    receiver = Receiver(Codec.from_file(SUSPENSION_DBC), {"SensorFrame": CYCLE},
                        frame_timestamps=True)
    times = [k * CYCLE for k in range(10)] + [(k + 12) * CYCLE for k in range(10, 70)]
    frames = [can.Message(arbitration_id=SENSOR, timestamp=t, is_extended_id=False,
                          data=codec.encode("SensorFrame", {"SuspTravel": 1e-5 * k}).data)
              for k, t in enumerate(times)]
    sent = frames[:30] + frames[46:]             # then 16 lost, the rest on schedule
    for msg in sent:
        receiver.receive(msg, msg.timestamp)
    counts = receiver.monitors["SensorFrame"].counts
    assert counts["lost"] == 16 and counts["accepted"] == len(sent)


def test_validity_taken_by_losses_only_the_clock_suggests_is_the_machines_not_the_frames():
    """Receive timestamps 17 cycles apart with counter gap 1, while the node's own clock says
    one cycle passed (a jump of the wall clock the kernel stamps with, or a stall): the 15 lost
    frames and the validity they take away are counted by time, and the verdict does not hold
    them against the link. Six lost frames the counter proves (a timeout long enough not to
    fire first) spend the budget by errors."""
    from suspension_hil.rig.outcome import ControllerLife, Lifecycle, Link, PlantLife
    from suspension_hil.rig.verdict import link_verdict
    codec = Codec.from_file(SUSPENSION_DBC)
    frames = [codec.encode("SensorFrame", {"SuspTravel": 1e-5 * k}).data for k in range(40)]

    def run(stamps: dict):
        receiver = Receiver(Codec.from_file(SUSPENSION_DBC), {"SensorFrame": CYCLE},
                            MonitorConfig(timeout_cycles=20), frame_timestamps=True)
        for k, stamp in stamps.items():
            msg = can.Message(arbitration_id=SENSOR, timestamp=stamp, is_extended_id=False,
                              data=frames[k])
            receiver.receive(msg, k * CYCLE)
        return receiver.monitors["SensorFrame"].counts

    jumped = run({k: (k + 16 * (k >= 20)) * CYCLE for k in range(40)})
    assert jumped["lost"] == jumped["lost_by_time"] == 15 and jumped["stalls_reverted"] == 0
    assert jumped["invalid_by_time"] == 1 and jumped["invalid_by_errors"] == 0
    lifecycle = Lifecycle(PlantLife(), ControllerLife(degraded_entered=1))
    link = {"controller": {"received": {"SensorFrame": jumped, "receiver": {"unknown_id": 9}}}}
    v = link_verdict(Link.from_dict(link), {}, lifecycle, complete=True)
    assert v.seen["invalid_by_time"] == 1 and v.control_touched == [] and not v.failure
    burst = run({k: k * CYCLE for k in range(40) if not 20 <= k < 26})
    assert burst["lost"] == 6 and burst["lost_by_time"] == 0
    assert burst["invalid_by_errors"] == 1 and burst["invalid_by_time"] == 0
    link["controller"]["received"]["SensorFrame"] = burst
    assert link_verdict(Link.from_dict(link), {}, lifecycle, complete=True).control_touched


def test_a_sender_catching_up_after_a_stall_takes_the_loss_back():
    """Gap 1 after 16 ms looks like 15 lost frames, until the next frames come back to back:
    then it was the sender stalling and catching up, and nothing was lost."""
    codec = Codec.from_file(SUSPENSION_DBC)
    receiver = Receiver(Codec.from_file(SUSPENSION_DBC), {"SensorFrame": CYCLE},
                        frame_timestamps=True)
    times = [k * CYCLE for k in range(10)] + [0.025 + 0.0001 * j for j in range(16)] \
        + [(k + 16) * CYCLE for k in range(10, 30)]
    for k, t in enumerate(times):
        receiver.receive(can.Message(arbitration_id=SENSOR, timestamp=t, is_extended_id=False,
                                     data=codec.encode("SensorFrame", {"SuspTravel": 1e-5 * k}).data),
                         t)
    m = receiver.monitors["SensorFrame"]
    assert m.counts["lost"] == 0 and m.counts["stalls_reverted"] == 1
    assert m.index == len(times) - 1 and m.counts["accepted"] == len(times)


def test_frames_that_come_back_to_back_after_a_loss_are_not_taken_for_old_ones():
    """A sender catching up after a stall sends frames together: time alone would call the frame
    after a 10-frame loss 4 frames old (a replay). It is new, and the loss is counted."""
    codec, rx_codec = Codec.from_file(SUSPENSION_DBC), Codec.from_file(SUSPENSION_DBC)
    monitor = Receiver(rx_codec, {"SensorFrame": CYCLE}).monitors["SensorFrame"]
    accepted, sent = [], {}
    for k in range(40):
        enc = sent[k] = codec.encode("SensorFrame", {"BodyAcc": math.sin(k / 7.0)})
        if 20 <= k < 30:
            continue                                   # lost
        t = k * CYCLE if k < 18 else 18 * CYCLE + (k - 18) * 1e-5   # a backlog from 18 on
        frame = rx_codec.decode(enc.frame_id, enc.data)
        accepted.append(monitor.on_frame(frame, enc.data, t, arrival=t))
    assert all(accepted)
    assert_only(monitor.counts, lost=10)
    # a replay in the same backlog, of a frame accepted 4 frames back, is still told apart
    old = sent[35]
    t = 18 * CYCLE + 23 * 1e-5
    assert not monitor.on_frame(rx_codec.decode(old.frame_id, old.data), old.data, t, arrival=t)
    assert_only(monitor.counts, lost=10, stale=1)


def test_a_sender_whose_content_stands_still_is_not_taken_for_a_replay_after_losses():
    """A passive law's command: zero force, its flags toggling now and then. Its payload recurs
    every 15 frames, so after a loss the next frame equals one accepted 15 counts back; that is
    no replay. A frame whose content came only once, back out of turn, still is one."""
    codec, rx_codec = Codec.from_file(SUSPENSION_DBC), Codec.from_file(SUSPENSION_DBC)
    monitor = Receiver(rx_codec, {"ForceCommand": CYCLE}).monitors["ForceCommand"]
    rng = np.random.default_rng(5)
    sent = {}
    for k in range(600):
        enc = sent[k] = codec.encode("ForceCommand", {"Force": 0.0, "CmdEchoCounter": k % 15,
                                                      "CmdFlags": int(k // 40 % 2)})
        if rng.random() < 0.3:
            continue                                   # lost
        frame = rx_codec.decode(enc.frame_id, enc.data)
        monitor.on_frame(frame, enc.data, k * CYCLE)
    assert monitor.counts["second_sender"] == 0 and monitor.counts["lost"] > 100
    # a commanding law's frames have content of their own each: a replay is still told apart
    monitor = Receiver(rx_codec, {"ForceCommand": CYCLE}).monitors["ForceCommand"]
    for k in range(30):
        enc = sent[k] = codec.encode("ForceCommand", {"Force": 10.0 * k})
        if k != 27:
            monitor.on_frame(rx_codec.decode(enc.frame_id, enc.data), enc.data, k * CYCLE)
    old = sent[18]                                     # counter 18 % 15 = 27 % 15, lost slot 27
    assert not monitor.on_frame(rx_codec.decode(old.frame_id, old.data), old.data, 30 * CYCLE)
    assert monitor.counts["second_sender"] == 1


def test_a_command_back_at_the_same_force_after_15_frames_is_no_replay_after_a_corruption():
    """Seen in the shipped fault campaign: a commanding law's force came back to the same
    0.2 N 15 frames later, so that frame equalled the one accepted 15 counts back, counter and
    echo included; the frame before it was corrupted (a CRC error), so the counter moved by 2,
    and the monitor called a genuine command a replay: "compromised: second sender". It comes
    in turn (two cycles after the last accepted frame), so it is new; a replay right after a
    frame is still one."""
    codec, rx_codec = Codec.from_file(SUSPENSION_DBC), Codec.from_file(SUSPENSION_DBC)
    monitor = Receiver(rx_codec, {"ForceCommand": CYCLE}).monitors["ForceCommand"]
    sent = []
    for k in range(40):
        force = -117.4 if k in (20, 35) else 10.0 * k
        enc = codec.encode("ForceCommand", {"Force": force, "CmdEchoCounter": k % 15})
        sent.append(enc)
        data = enc.data if k != 34 else bytes([enc.data[0] ^ 0x10]) + enc.data[1:]   # bad CRC
        monitor.on_frame(rx_codec.decode(enc.frame_id, data), data, k * CYCLE)
    assert sent[35].data == sent[20].data                      # the same bytes, 15 counts on
    assert monitor.counts["second_sender"] == 0 and monitor.counts["bad_crc"] == 1
    assert monitor.counts["accepted"] == 39
    old = sent[38]                                             # a replay right after frame 39
    t = 39 * CYCLE + 1e-5
    assert not monitor.on_frame(rx_codec.decode(old.frame_id, old.data), old.data, t, arrival=t)
    assert monitor.counts["second_sender"] + monitor.counts["stale"] == 1


def test_max_frames_limits_a_rule_to_a_burst_of_that_many_frames():
    link = Link([FaultRule("drop", ids=(SENSOR,), start_s=0.1, stop_s=0.5, max_frames=12)]).run(600)
    assert link.injected("drop") == 12
    assert_only(link.counts, lost=12)
    with pytest.raises(ConfigError, match="max_frames"):
        parse_rules([{"kind": "drop", "max_frames": -1}])


def test_arrival_interval_statistics_count_what_came_late():
    from suspension_hil.can.monitor import CycleStats
    stats = CycleStats(0.001)
    intervals = [0.001] * 50 + [0.0016, 0.003, 0.0004]
    for dt in intervals:
        stats.add(dt)
    r = stats.report()
    assert r["intervals"] == 53 and r["over_1_5_cycles"] == 2
    assert r["mean_ms"] == pytest.approx(1e3 * sum(intervals) / 53)
    assert r["std_ms"] == pytest.approx(1e3 * float(np.std(intervals, ddof=1)))
    assert r["max_ms"] == pytest.approx(3.0)


def test_the_bus_watcher_knows_when_the_plant_has_stopped():
    """After the plant's stop, the nodes write their files (seconds for a long run): the
    launcher must not call that silence a hang."""
    from suspension_hil.rig.watcher import BusWatcher
    from suspension_hil.runtime.lifecycle import Mode
    codec = Codec.from_file(SUSPENSION_DBC)
    watcher = BusWatcher(1000.0)
    for mode, stopped in ((Mode.ACTIVE, False), (Mode.STOPPED, True)):
        enc = codec.encode("PlantStatus", {"PlantMode": int(mode)})
        watcher.on_message_received(can.Message(arbitration_id=enc.frame_id, data=enc.data,
                                                is_extended_id=False))
        assert watcher.plant_stopped is stopped


def test_the_verdict_holds_against_the_link_only_what_its_frames_did():
    """Stray frames beside a degradation that a timeout caused (a stalled machine) are a
    disturbance that did not touch control; the same with the error budget tripped fail."""
    from suspension_hil.rig.outcome import ControllerLife, Lifecycle, Link, PlantLife
    from suspension_hil.rig.verdict import link_verdict

    def link(by_errors):
        sensor = {"frames": 100, "accepted": 90, "bad_length": 10, "timeouts": 1,
                  "invalid_by_errors": by_errors}
        return {"plant": {"received": {"receiver": {"unknown_id": 6}}},
                "controller": {"received": {"SensorFrame": sensor}}}
    lifecycle = Lifecycle(PlantLife(fail_safe_engaged=1), ControllerLife(degraded_entered=1))
    stalled = link_verdict(Link.from_dict(link(0)), {}, lifecycle, complete=True)
    assert stalled.verdict == "disturbed by frames nobody injected"
    assert stalled.control_touched == [] and stalled.failure is None
    tripped = link_verdict(Link.from_dict(link(1)), {}, lifecycle, complete=True)
    assert tripped.control_touched == ["the controller degraded"]
    assert tripped.failure == "link disturbed by frames nobody injected and the controller degraded"


def test_an_unarmed_fault_bus_injects_nothing_until_its_run_starts():
    """The plant's fault bus is built unarmed: its wait phase draws nothing from the seeded
    rules, so a run's faults do not depend on how long the peer took to come up."""
    channel = uuid.uuid4().hex
    rules = parse_rules([{"kind": "drop", "ids": [0x100], "probability": 1.0}])
    tx = FaultBus(can.Bus(interface="virtual", channel=channel), rules, 1, armed=False)
    rx = can.Bus(interface="virtual", channel=channel)
    try:
        msg = can.Message(arbitration_id=0x100, data=b"\x01", is_extended_id=False)
        tx.send(msg)
        assert rx.recv(0.1) is not None and tx.total("drop") == 0
        tx.start()
        tx.send(msg)
        assert rx.recv(0.1) is None and tx.total("drop") == 1
    finally:
        tx.shutdown()
        rx.shutdown()


@pytest.mark.parametrize("lag", [0.05, 0.3, 0.45, 0.55, 0.7, 0.95])
def test_a_spoofer_trailing_the_genuine_frames_is_a_second_sender_by_its_second_frame(lag):
    """A spoofer that sends the next counter `lag` cycles after each genuine frame (rather
    than racing it): each genuine frame then repeats the counter the spoofer took, a new
    payload a cycle after the spoofer's. Before, the monitor took that for a stuck counter
    (`frozen`) for ever; the frame rate, twice one sender's, names the second sender."""
    codec, spoofer = Codec.from_file(SUSPENSION_DBC), Codec.from_file(SUSPENSION_DBC)
    rx_codec = Codec.from_file(SUSPENSION_DBC)
    monitor = Receiver(rx_codec, {"ForceCommand": CYCLE}).monitors["ForceCommand"]
    accepted_spoofs = 0
    for k in range(40):
        enc = codec.encode("ForceCommand", {"Force": 10.0 * k})
        monitor.on_frame(rx_codec.decode(enc.frame_id, enc.data), enc.data, k * CYCLE)
        if k >= 20 and not monitor.counts["second_sender"]:
            spoofer._by_name["ForceCommand"].counter = codec._by_name["ForceCommand"].counter
            fake = spoofer.encode("ForceCommand", {"Force": 3000.0})
            t = (k + lag) * CYCLE
            accepted_spoofs += monitor.on_frame(rx_codec.decode(fake.frame_id, fake.data),
                                                fake.data, t)
    assert monitor.counts["second_sender"] == 1, monitor.counts
    assert accepted_spoofs <= 2, accepted_spoofs


def test_a_stuck_counter_with_a_jittery_sender_is_frozen_never_a_second_sender():
    """One sender whose counter sticks for 20 frames, its frames up to 0.45 cycle early or
    late: one frame a cycle, so frozen frames, never a second sender (the fault campaign's
    freeze_counter); 200 seeded episodes."""
    rng = np.random.default_rng(11)
    codec, rx_codec = Codec.from_file(SUSPENSION_DBC), Codec.from_file(SUSPENSION_DBC)
    for episode in range(200):
        monitor = Receiver(rx_codec, {"ForceCommand": CYCLE}).monitors["ForceCommand"]
        for k in range(60):
            stuck = 20 <= k < 40
            if stuck:
                codec._by_name["ForceCommand"].counter = 19 % 15      # stays at frame 19's
            enc = codec.encode("ForceCommand", {"Force": 10.0 * k})
            t = (k + rng.uniform(-0.45, 0.45) * (rng.random() < 0.05)) * CYCLE
            monitor.on_frame(rx_codec.decode(enc.frame_id, enc.data), enc.data, t)
        assert monitor.counts["second_sender"] == 0, (episode, monitor.counts)
        assert monitor.counts["frozen"] >= 19
