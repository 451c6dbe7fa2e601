"""`hil replay LOG`: a recorded drive fed into a controller, its commands against the recorded.

The plant's frames of a recorded run (SensorFrame, PreviewFrame, VehicleSpeed, PlantStatus:
what the controller received) go, with their recorded timestamps, into the controller node
itself (`controller_rt.node`, on python-can's virtual bus), as fast as possible or at the
recorded pace. The node's clock is set to when the recorded controller handled each frame (its
answer's stamp: a controller that fell behind, went degraded and recovered does so again in the
replay), and its timers tick every period between frames. Its answers are compared with the
recorded ForceCommands frame by frame: the same controller gives the recorded commands back
exactly; a changed one shows where and by how much it differs. A controller change can so be
checked against a recorded drive without a plant.

LOG is a candump `-l` file (`can.log` of a run folder) or any file python-can reads (BLF, ASC,
TRC, MF4). A malformed line is a `ConfigError` naming the file and the line, except a last line
with no end (a log cut by a full disk or a kill): it is left out and said (`LogContents.cut`).
"""
from __future__ import annotations

import collections
import dataclasses
import math
import time
import uuid
from pathlib import Path
from typing import NamedTuple

import can
import numpy as np

from suspension_hil.can import e2e
from suspension_hil.can.codec import Codec, DecodeStatus
from suspension_hil.config import ConfigError
from suspension_hil.can.secoc import AUTHENTIC_BYTES, SECURED_BYTES
from suspension_hil.dbc import SUSPENSION_DBC
from suspension_hil.runtime.lifecycle import Mode

# SensorFrame, PreviewFrame, VehicleSpeed, PlantStatus: what the plant sends
PLANT_IDS = (0x100, 0x102, 0x103, 0x200)
SENSOR_ID = 0x100
COMMAND_ID = 0x101


class LogContents(NamedTuple):
    frames: list[can.Message]
    lines: int = 0                 # whole lines read (candump logs)
    cut: str = ""                  # the cut last line left out, if any

    def summary(self, path) -> str:
        return (f"read {len(self.frames)} frames from {path}"
                + (f" ({self.lines} lines; the last line, cut short, left out: {self.cut!r})"
                   if self.cut else ""))


def read_log(path: Path) -> LogContents:
    """Every frame of a recorded log, in order, with its timestamp."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError("log", str(path), "no such file" if not path.exists()
                          else "not a regular file")
    if path.suffix.lower() == ".log":
        return _read_candump(path)
    try:
        return LogContents(list(can.LogReader(str(path))))
    except (ValueError, OSError, ImportError) as err:
        raise ConfigError("log", str(path), f"python-can cannot read it: {err}") from None


def _read_candump(path: Path) -> LogContents:
    frames = []
    try:
        text = path.read_text()
    except UnicodeDecodeError as err:
        raise ConfigError("log", str(path), f"not a text file ({err})") from None
    end = text.rfind("\n") + 1
    text, cut = text[:end], text[end:]
    lines = text.splitlines()
    for number, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            stamp, _channel, frame = line.split()[:3]
            fid, data = frame.split("#", 1)
            fd = data.startswith("#")             # ID##<flags><data>: a CAN FD frame
            flags = int(data[1], 16) if fd else 0
            data = data[2:] if fd else data
            msg = can.Message(timestamp=float(stamp.strip("()")), arbitration_id=int(fid, 16),
                              is_extended_id=len(fid) > 3, is_remote_frame=data == "R",
                              data=b"" if data == "R" else bytes.fromhex(data), is_fd=fd,
                              bitrate_switch=bool(flags & 1),
                              error_state_indicator=bool(flags & 2))
        except ValueError as err:
            raise ConfigError("log", f"{path}:{number}", f"not a candump -l line "
                              f"'(seconds) CHANNEL ID#DATA': {line[:80]!r} ({err})") from None
        frames.append(msg)
    return LogContents(frames, len(lines), cut[:80])


@dataclasses.dataclass
class Commands:
    """A controller's run commands (CmdMode not WAIT): its answers, by the plant frame each
    answers (its place among the plant's frames of the log), as (force, echo, mode); and how
    many it sent on its own timer (zero force while degraded, no frame to answer)."""
    answers: dict[int, tuple[float, int, int]]
    timer_sends: int = 0
    # a recording's plant frames before its last command: one after that has its answer,
    # if any, beyond the log's end
    until: int | None = None

    @property
    def force(self) -> list[float]:
        return [a[0] for _, a in sorted(self.answers.items())]


class _Timeline(NamedTuple):
    plant: list[can.Message]       # the plant's frames, in the order they came
    handled_at: list[float]        # when the recorded controller handled each
    counters: list[int | None]     # each SensorFrame's E2E counter (None: another frame, a
                                   # broken or repeated one: no answer is its)
    recorded: Commands


def _run_command(msg: can.Message, codec: Codec) -> tuple[float, int, int] | None:
    """(force, echo, mode) of an intact ForceCommand, else None."""
    if msg.arbitration_id != COMMAND_ID or msg.is_extended_id:
        return None
    d = codec.decode(msg.arbitration_id, bytes(msg.data))
    if d.status is not DecodeStatus.OK:
        return None
    return d.values["Force"], int(d.values["CmdEchoCounter"]), int(d.values["CmdMode"])


def timeline(frames: list[can.Message], codec: Codec) -> _Timeline:
    """The log in the order of its stamps (a logger on several sockets writes each sender's
    frames as it takes them), and each plant frame's handling by the recorded controller: a
    SensorFrame's answer is the first command after it that echoes its counter; the frame was
    handled when that answer came (a controller that fell behind handled its frames late, and
    its timers ran meanwhile: the replay does the same then). A frame without an answer, and
    every other plant frame, was handled when it came. A command that answers no waiting frame
    came from the controller's timer. The answers to the plant's wait frames are not the run's
    (and the recorded controller may have come up after the first of them)."""
    ordered = sorted((_authentic(m) for m in frames), key=lambda m: m.timestamp)
    plant, handled_at, counters = [], [], []
    # the last 15 sensor frames not yet answered (their places): their counters are distinct,
    # so an echo names one
    waiting: collections.deque = collections.deque(maxlen=e2e.COUNTER_MODULO)
    recorded = Commands({})
    previous = None
    for msg in ordered:
        if msg.arbitration_id in PLANT_IDS and not msg.is_extended_id:
            counter = _sensor_counter(msg, codec)
            if counter is not None:
                # the previous frame's counter again: a repeat (duplicated, frozen), which a
                # monitor never takes as new, so it has no answer (a degraded controller's
                # timer sends echo that counter meanwhile)
                counter, previous = (None if counter == previous else counter), counter
            if counter is not None:
                waiting.append(len(plant))
            counters.append(counter)
            plant.append(msg)
            handled_at.append(msg.timestamp)
            continue
        command = _run_command(msg, codec)
        if command is None:
            continue
        recorded.until = len(plant)
        _, echo, mode = command
        answered = next((i for i, p in enumerate(waiting) if counters[p] == echo), None)
        if answered is None:
            recorded.timer_sends += mode != Mode.WAIT
            continue
        for _ in range(answered):
            waiting.popleft()
        place = waiting.popleft()
        handled_at[place] = msg.timestamp
        if mode != Mode.WAIT:
            recorded.answers[place] = command
    return _Timeline(plant, handled_at, counters, recorded)


def _sensor_counter(msg: can.Message, codec: Codec) -> int | None:
    if msg.arbitration_id != SENSOR_ID:
        return None
    d = codec.decode(msg.arbitration_id, bytes(msg.data))
    return d.counter if d.status is DecodeStatus.OK else None


class _Clock:
    t = 0.0

    def __call__(self) -> float:
        return self.t


def replay(frames: list[can.Message], scenario, pace: str = "fast") -> dict:
    """Feed the plant's frames to a controller node of `scenario`, each when the recorded
    controller handled it; compare its answers with the recorded ones, frame by frame."""
    from suspension_hil.sim.linked import build_controller_node
    codec = Codec.from_file(SUSPENSION_DBC, observer=True)
    line = timeline(frames, codec)
    if not line.plant:
        raise ConfigError("log", "", "holds no frame the plant sends (0x100, 0x200)")
    channel, clock = uuid.uuid4().hex, _Clock()
    # the frames keep their recorded stamps (the virtual bus stamps anew with the wall clock
    # unless told not to, and a replay pausing 15 ms then looked like the plant stalling)
    feed = can.Bus(interface="virtual", channel=channel, receive_own_messages=False,
                   preserve_timestamps=True)
    node_bus = can.Bus(interface="virtual", channel=channel)
    listen = can.Bus(interface="virtual", channel=channel)
    replayed = Commands({})
    try:
        node = build_controller_node(scenario, node_bus, clock, frame_timestamps=True)
        node.mode = Mode.WAIT
        period = node.period
        start_wall, start_t = time.perf_counter(), line.handled_at[0]
        clock.t = start_t
        for place, (msg, at) in enumerate(zip(line.plant, line.handled_at)):
            while clock.t + period < at:        # the node's own timers between frames
                clock.t += period
                node.service(0)
            replayed.timer_sends += len(_run_commands(_drain(listen), codec))
            clock.t = max(clock.t, at)
            if pace == "recorded":
                ahead = (clock.t - start_t) - (time.perf_counter() - start_wall)
                if ahead > 0:
                    time.sleep(ahead)
            feed.send(msg)
            while node.service(0):
                pass
            for command in _run_commands(_drain(listen), codec):   # its answer echoes it;
                if command[1] == line.counters[place] and place not in replayed.answers:
                    replayed.answers[place] = command
                else:                                               # else: its timer
                    replayed.timer_sends += 1
            if node.stopped_by is not None:
                break
    finally:
        for bus in (feed, node_bus, listen):
            bus.shutdown()
    return compare(line.recorded, replayed) | {"law": scenario.controller.law,
                                               "plant_frames": len(line.plant),
                                               "recorded_force": line.recorded.force,
                                               "replayed_force": replayed.force}


def _run_commands(sent: list[can.Message], codec: Codec) -> list[tuple[float, int, int]]:
    """The run commands (not WAIT) among frames the node sent, as _run_command gives them."""
    return [c for m in sent if (c := _run_command(m, codec)) is not None and c[2] != Mode.WAIT]


def _authentic(msg: can.Message) -> can.Message:
    """A secured PDU's contract frame (its first 8 bytes, classic CAN); others as they are."""
    if len(msg.data) != SECURED_BYTES:
        return msg
    return can.Message(timestamp=msg.timestamp, arbitration_id=msg.arbitration_id,
                       is_extended_id=msg.is_extended_id, data=bytes(msg.data[:AUTHENTIC_BYTES]))


def _drain(bus) -> list[can.Message]:
    out = []
    while (msg := bus.recv(0)) is not None:
        out.append(msg)
    return out


def compare(recorded: Commands, replayed: Commands) -> dict:
    """The answers frame by frame: identical where force, echo and mode are; the frames that
    only one side answered; how far the forces differ. The timer sends are counted, not
    compared: when a degraded controller's timer fired between two frames is the machine's
    timing, which the log tells only to within the logger's own latency."""
    both = sorted(recorded.answers.keys() & replayed.answers.keys())
    a = np.array([recorded.answers[p][0] for p in both])
    b = np.array([replayed.answers[p][0] for p in both])
    diff = np.abs(a - b)
    same = {p for p in both if recorded.answers[p] == replayed.answers[p]}
    order = sorted(recorded.answers)
    first = next((i for i, p in enumerate(order) if p not in same), None)
    only_recorded = len(recorded.answers.keys() - replayed.answers.keys())
    extra = replayed.answers.keys() - recorded.answers.keys()
    end = math.inf if recorded.until is None else recorded.until
    after_log = sum(1 for p in extra if p >= end)         # answers the log ended before
    only_replayed = len(extra) - after_log
    n = len(both)
    return {"recorded": len(recorded.answers), "replayed": len(replayed.answers), "compared": n,
            "only_recorded": only_recorded, "only_replayed": only_replayed,
            "identical": len(same), "max_abs_diff_n": float(diff.max()) if n else None,
            "rms_diff_n": float(np.sqrt(np.mean(diff ** 2))) if n else None,
            "first_difference": first,          # of the recorded answers, in order
            "timer_sends": {"recorded": recorded.timer_sends, "replayed": replayed.timer_sends},
            "after_log_end": after_log,
            "same": bool(n and len(same) == n and not only_recorded and not only_replayed)}


def replay_line(law: str, summary: dict) -> str:
    """hil replay's verdict in one line."""
    only = [f"{summary[k]} answered only {side}" for k, side in
            (("only_recorded", "in the recording"), ("only_replayed", "in the replay"),
             ("after_log_end", "in the replay, after the log's last command (not compared)"))
            if summary[k]]
    timers = summary["timer_sends"]
    return (f"{law}: {summary['identical']} of {summary['recorded']} recorded commands identical "
            f"({summary['replayed']} replayed"
            + "".join(f"; {o}" for o in only) + ")"
            + (f"; max |dF| {summary['max_abs_diff_n']:.6g} N, rms {summary['rms_diff_n']:.6g} N"
               if summary["compared"] else "; no frame answered by both")
            + (f"; timer sends while degraded, not compared: {timers['recorded']} recorded, "
               f"{timers['replayed']} replayed" if timers["recorded"] or timers["replayed"]
               else ""))
