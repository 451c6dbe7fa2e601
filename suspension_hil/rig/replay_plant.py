"""`hil replay LOG` on a user's contract: a recorded drive's ECU frames fed into the mapped
plant, its frames against the recorded ones. The mirror of `rig.replay` (which feeds a
recorded plant into our controller): there the controller is ours, here the plant is, so a
changed FMU, mapping or plant can be checked against a recorded drive without the ECU.

The log is read in the order of its timestamps (a logger on several sockets writes each
sender's frames as it takes them, not merged in time). The plant's own frames give its cycles: in the run it sends, each
cycle k, every mapped message whose cycle time is due (`k % every == 0`, in the mapping's
order), so the last frames of the log that follow that pattern for the run's cycles are the
run; the ones before are its wait phase. The replayed plant (on python-can's virtual bus, its
clock set to each frame's recorded time) receives the ECU's frames where the log has them,
sends its wait frames where the recorded one did, and runs cycle k where the recorded cycle k
began; its frames are compared with the recorded ones message by message, payload for payload
(E2E counters and CRCs included) and signal by signal.
"""
from __future__ import annotations

import bisect
import uuid

import can

from suspension_hil.can.codec import Codec, DecodeStatus
from suspension_hil.config import ConfigError
from suspension_hil.rig.replay import _Clock, _drain    # the controller replay's own
from suspension_hil.runtime.lifecycle import Mode


def _key(msg: can.Message) -> tuple[int, bool]:
    return msg.arbitration_id, bool(msg.is_extended_id)


def run_pattern(mapping, every: dict, cycles: int) -> list[tuple[int, str]]:
    """(cycle, message) of every frame the plant sends in a run of `cycles` cycles."""
    return [(k, name) for k in range(cycles) for name in mapping.sent if k % every[name] == 0]


def replay_plant(frames: list[can.Message], scenario, cycles: int,
                 taken: dict | None = None) -> dict:
    """Feed the ECU's frames of a recorded run of `cycles` plant cycles into the mapped plant
    of `scenario`; compare the frames it sends with the recorded ones. `taken` (the recorded
    plant trace's `MESSAGE.frame` columns: the CRC-32 of the newest frame of each message the
    plant had at each cycle) places every cycle exactly; without it, the log's timestamps do."""
    from suspension_hil.sim.linked import build_mapped_plant, load_mapping
    mapping = load_mapping(scenario)
    frames = sorted(frames, key=lambda m: m.timestamp)       # stable: ties keep the log's order
    codec = Codec.from_file(mapping.dbc, protected=mapping.protected())
    sent_ids = {(codec.message(n).frame_id, codec.extended(n)): n for n in mapping.sent}
    received_ids = {(codec.message(n).frame_id, codec.extended(n)) for n in mapping.received}
    plant_at = [i for i, m in enumerate(frames) if _key(m) in sent_ids]
    channel, clock = uuid.uuid4().hex, _Clock()
    feed = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    node_bus = can.Bus(interface="virtual", channel=channel)
    listen = can.Bus(interface="virtual", channel=channel)
    try:
        node = build_mapped_plant(scenario, node_bus, clock, frame_timestamps=False)
        pattern = run_pattern(mapping, node._every, cycles)
        run_at = _run_frames(frames, plant_at, pattern, sent_ids, mapping, cycles)
        # the plant's cycle k began at its due time, start + k * period (an absolute grid; its
        # frames are stamped later by its lateness and its work before sending): the lower
        # envelope of the run frames' stamps. An ECU frame stamped before cycle k's due time
        # was the plant's at cycle k; one that came while it was late or working, at k + 1.
        period = 1.0 / scenario.plant.rate_hz
        start = min(frames[i].timestamp - k * period for (k, _), i in zip(pattern, run_at))
        due = [start + k * period for k in range(cycles)]
        wait_frames = set(plant_at[:len(plant_at) - len(pattern)])
        if taken:
            first = max(wait_frames, default=-1) + 1
            starts = _starts_by_taken(frames, mapping, codec, taken["frames"], cycles, first)
            node.recorded_valid = taken["valid"]
        else:
            starts = _cycle_starts(frames, run_at, pattern, due, received_ids)
        replayed = _drive(node, frames, starts, due, wait_frames, sent_ids, received_ids,
                          clock, feed, listen)
    finally:
        for bus in (feed, node_bus, listen):
            bus.shutdown()
    recorded = [frames[i] for i in run_at]
    replayed_run = [m for m in replayed if _key(m) in sent_ids][len(wait_frames):]
    return compare(recorded, replayed_run, codec, sent_ids) | {
        "cycles": cycles, "wait_frames": len(wait_frames),
        "placed_by": "the plant trace's taken frames" if taken else "the log's timestamps",
        "plant": mapping.fmu or "the native quarter car"}


def _run_frames(frames, plant_at, pattern, sent_ids, mapping, cycles) -> list[int]:
    """Where in the log the run's plant frames are: the last ones, which must follow the
    pattern a run of `cycles` cycles sends; else the log is not that run (ConfigError)."""
    if len(plant_at) < len(pattern):
        raise ConfigError("log", "", f"holds {len(plant_at)} frames the plant sends "
                                     f"({', '.join(mapping.sent)}); a run of {cycles} cycles "
                                     f"sends {len(pattern)}: the log is not complete")
    run_at = plant_at[len(plant_at) - len(pattern):]
    names = [sent_ids[_key(frames[i])] for i in run_at]
    if names != [n for _, n in pattern]:
        first = next(j for j, (a, (_, b)) in enumerate(zip(names, pattern)) if a != b)
        raise ConfigError("log", "", f"its last {len(pattern)} plant frames are not a run of "
                                     f"{cycles} cycles: frame {first} of the run is "
                                     f"{names[first]}, the run sends {pattern[first][1]}")
    return run_at


def _drive(node, frames, starts, due, wait_frames, sent_ids, received_ids, clock, feed,
           listen) -> list[can.Message]:
    """Run the replayed plant through the log: its cycles where they began, its wait frames
    where the recorded ones were sent, the ECU's frames fed in; returns what it sent."""
    replayed: list[can.Message] = []
    node.mode = Mode.WAIT
    node.model.read()
    for i, msg in enumerate([*frames, None]):
        for k in starts.get(i, ()):
            clock.t = due[k]
            node.mode = Mode.DEGRADED if node.fail_safe else Mode.ACTIVE
            node.cycle(k)
        if node.stopped_by is not None or msg is None:
            break
        if i in wait_frames:
            clock.t = msg.timestamp
            node._send(sent_ids[_key(msg)], node.model.values_out)
        elif _key(msg) in received_ids:
            clock.t = msg.timestamp
            feed.send(msg)
            while node.handle(0):
                pass
        replayed += _drain(listen)
    replayed += _drain(listen)
    node.model.close()
    return replayed


def _cycle_starts(frames, run_at, pattern, due, received_ids) -> dict[int, list[int]]:
    """Log index -> the cycles that begin just before it: before the first ECU frame stamped
    at or after the cycle's due time, and never after the cycle's own first frame."""
    first_of = {}
    for (k, _), i in zip(pattern, run_at):
        first_of.setdefault(k, i)
    ecu_at = [i for i, m in enumerate(frames) if _key(m) in received_ids]
    stamps = [frames[i].timestamp for i in ecu_at]
    starts: dict[int, int] = {}
    for k, own in first_of.items():
        j = bisect.bisect_left(stamps, due[k])
        at = min(own, ecu_at[j]) if j < len(ecu_at) else own
        starts.setdefault(at, []).append(k)   # cycles in order, each before frame `at`
    return starts


def _starts_by_taken(frames, mapping, codec, taken: dict, cycles: int,
                     first: int) -> dict[int, list[int]]:
    """Log index -> the cycles that begin just before it, each just after the newest frame of
    every received message that the recorded plant had taken by then (matched by CRC-32,
    forward through each message's frames in the log's order)."""
    import zlib
    of: dict = {}
    for name in mapping.received:
        key = (codec.message(name).frame_id, codec.extended(name))
        at = [i for i, m in enumerate(frames) if _key(m) == key]
        of[name] = (at, [float(zlib.crc32(bytes(frames[i].data))) for i in at], [0])
    starts: dict[int, list[int]] = {}
    place = first
    for k in range(cycles):
        for name, (at, crcs, pointer) in of.items():
            want = taken[name][k] if k < len(taken[name]) else float("nan")
            if want != want:                     # NaN: no frame of it taken yet
                continue
            j = pointer[0]
            while j < len(crcs) and crcs[j] != want:
                j += 1
            if j < len(crcs):
                pointer[0] = j
                place = max(place, at[j] + 1)
        starts.setdefault(min(place, len(frames)), []).append(k)
    return starts


def compare(recorded, replayed, codec: Codec, sent_ids: dict) -> dict:
    """Per message: frames, identical payloads, the first that differs, and per signal the
    largest difference of the decoded values."""
    per: dict = {}
    for name in dict.fromkeys(sent_ids.values()):
        rec = [m for m in recorded if sent_ids[_key(m)] == name]
        rep = [m for m in replayed if sent_ids[_key(m)] == name]
        n = min(len(rec), len(rep))
        same = [bytes(rec[j].data) == bytes(rep[j].data) for j in range(n)]
        diffs = _signal_diffs(rec, rep, same, codec)
        per[name] = {"recorded": len(rec), "replayed": len(rep), "identical": int(sum(same)),
                     "first_difference": same.index(False) if False in same else None,
                     "max_abs_diff": {k: v for k, v in diffs.items() if v > 0}}
    recorded_n = sum(p["recorded"] for p in per.values())
    identical = sum(p["identical"] for p in per.values())
    worst = max((v for p in per.values() for v in p["max_abs_diff"].values()), default=0.0)
    return {"recorded": recorded_n, "replayed": sum(p["replayed"] for p in per.values()),
            "identical": identical, "max_abs_diff": float(worst), "messages": per,
            "same": identical == recorded_n and all(p["recorded"] == p["replayed"]
                                                    for p in per.values())}


def _signal_diffs(rec, rep, same, codec: Codec) -> dict:
    """Per signal, the largest difference of the decoded values where payloads differ;
    "(frame)" where either side does not decode."""
    diffs: dict = {}
    for j, equal in enumerate(same):
        if equal:
            continue
        a = codec.decode(rec[j].arbitration_id, bytes(rec[j].data), rec[j].is_extended_id)
        b = codec.decode(rep[j].arbitration_id, bytes(rep[j].data), rep[j].is_extended_id)
        if a.status is not DecodeStatus.OK or b.status is not DecodeStatus.OK:
            diffs.setdefault("(frame)", float("inf"))
            continue
        for sig, va in a.values.items():
            diffs[sig] = max(diffs.get(sig, 0.0), abs(float(va) - float(b.values[sig])))
    return diffs


def recorded_taken(log_dir, mapping) -> dict | None:
    """From the plant trace beside the log, if there is one: per received message, the frame
    taken (CRC-32) and whether it was valid (its first mapped signal not NaN) at each cycle."""
    import numpy as np
    path = log_dir / "plant_trace.npz"
    if not path.is_file():
        return None
    first = {}
    for m in mapping.inputs:
        if m.message:
            first.setdefault(m.message, f"{m.message}.{m.signal}")
    try:
        with np.load(path) as z:
            return {"frames": {n: z[f"{n}.frame"] for n in mapping.received},
                    "valid": {n: np.isfinite(z[first[n]]) for n in mapping.received}}
    except (KeyError, ValueError, OSError):
        return None


def contract_cycles(log_dir, scenario) -> int:
    """The recorded run's plant cycles: plant.json beside the log, else the scenario's."""
    import json
    path = log_dir / "plant.json"
    if path.is_file():
        try:
            return int(json.loads(path.read_text())["cycles"])
        except (ValueError, KeyError, TypeError):
            pass
    return scenario.steps

