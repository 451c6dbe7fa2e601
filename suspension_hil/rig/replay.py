"""`hil replay LOG`: a recorded drive fed into a controller, its commands against the recorded.

The plant's frames of a recorded run (SensorFrame, PreviewFrame, VehicleSpeed, PlantStatus:
what the controller received) go, with their recorded timestamps, into the controller node
itself (`controller_rt.node`, on python-can's virtual bus, its clock set to each frame's time,
its timers ticked every period between frames), as fast as possible or at the recorded pace. The commands it sends are
compared one by one with the ForceCommands of the log: the same controller gives the recorded
commands back exactly; a changed one shows where and by how much it differs. A controller
change can so be checked against a recorded drive without a plant.

LOG is a candump `-l` file (`can.log` of a run folder) or any file python-can reads (BLF, ASC,
TRC, MF4). A malformed line is a `ConfigError` naming the file and the line, except a last line
with no end (a log cut by a full disk or a kill): it is left out and said (`LogContents.cut`).
"""
from __future__ import annotations

import dataclasses
import time
import uuid
from pathlib import Path
from typing import NamedTuple

import can
import numpy as np

from suspension_hil.can.codec import Codec, DecodeStatus
from suspension_hil.config import ConfigError
from suspension_hil.can.secoc import AUTHENTIC_BYTES, SECURED_BYTES
from suspension_hil.dbc import SUSPENSION_DBC
from suspension_hil.runtime.lifecycle import Mode

# SensorFrame, PreviewFrame, VehicleSpeed, PlantStatus: what the plant sends
PLANT_IDS = (0x100, 0x102, 0x103, 0x200)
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
    force: list
    echo: list
    mode: list

    @classmethod
    def of(cls, frames, codec: Codec) -> "Commands":
        out = cls([], [], [])
        for msg in frames:
            if msg.arbitration_id != COMMAND_ID or msg.is_extended_id:
                continue
            d = codec.decode(msg.arbitration_id, bytes(msg.data))
            # the answers to the plant's wait frames are not the run's (and the recorded
            # controller may have come up after the first of them)
            if d.status is DecodeStatus.OK and int(d.values["CmdMode"]) != Mode.WAIT:
                out.force.append(d.values["Force"])
                out.echo.append(int(d.values["CmdEchoCounter"]))
                out.mode.append(int(d.values["CmdMode"]))
        return out


class _Clock:
    t = 0.0

    def __call__(self) -> float:
        return self.t


def replay(frames: list[can.Message], scenario, pace: str = "fast") -> dict:
    """Feed the plant's frames to a controller node of `scenario`; compare its commands."""
    from suspension_hil.sim.linked import build_controller_node
    codec = Codec.from_file(SUSPENSION_DBC, observer=True)
    recorded = Commands.of(frames, codec)
    plant_frames = [_authentic(m) for m in frames
                    if m.arbitration_id in PLANT_IDS and not m.is_extended_id]
    if not plant_frames:
        raise ConfigError("log", "", "holds no frame the plant sends (0x100, 0x200)")
    channel, clock = uuid.uuid4().hex, _Clock()
    # the frames keep their recorded stamps (the virtual bus stamps anew with the wall clock
    # unless told not to, and a replay pausing 15 ms then looked like the plant stalling)
    feed = can.Bus(interface="virtual", channel=channel, receive_own_messages=False,
                   preserve_timestamps=True)
    node_bus = can.Bus(interface="virtual", channel=channel)
    listen = can.Bus(interface="virtual", channel=channel)
    sent = []
    try:
        node = build_controller_node(scenario, node_bus, clock, frame_timestamps=True)
        node.mode = Mode.WAIT
        period = node.period
        start_wall, start_t = time.perf_counter(), plant_frames[0].timestamp
        clock.t = start_t
        for msg in plant_frames:
            while clock.t + period < msg.timestamp:     # the node's own timers between frames
                clock.t += period
                node.service(0)
            clock.t = msg.timestamp
            if pace == "recorded":
                ahead = (msg.timestamp - start_t) - (time.perf_counter() - start_wall)
                if ahead > 0:
                    time.sleep(ahead)
            feed.send(msg)
            while node.service(0):
                pass
            sent += _drain(listen)
            if node.stopped_by is not None:
                break
        sent += _drain(listen)
    finally:
        for bus in (feed, node_bus, listen):
            bus.shutdown()
    replayed = Commands.of(sent, codec)
    return compare(recorded, replayed) | {"law": scenario.controller.law,
                                          "plant_frames": len(plant_frames),
                                          "recorded_force": recorded.force,
                                          "replayed_force": replayed.force}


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
    n = min(len(recorded.force), len(replayed.force))
    a, b = np.array(recorded.force[:n]), np.array(replayed.force[:n])
    diff = np.abs(a - b)
    same = (diff == 0) & (np.array(recorded.echo[:n]) == np.array(replayed.echo[:n])) \
        & (np.array(recorded.mode[:n]) == np.array(replayed.mode[:n]))
    first = int(np.argmin(same)) if n and not same.all() else None
    return {"recorded": len(recorded.force), "replayed": len(replayed.force), "compared": n,
            "shifted": _shift(recorded, replayed) if first is not None else 0,
            "identical": int(same.sum()), "max_abs_diff_n": float(diff.max()) if n else None,
            "rms_diff_n": float(np.sqrt(np.mean(diff ** 2))) if n else None,
            "first_difference": first,
            "same": bool(n and same.all() and len(recorded.force) == len(replayed.force))}


def _shift(recorded: Commands, replayed: Commands) -> int:
    """k where the replayed commands are the recorded ones from the (k+1)-th on (the replay
    missed the first k), -k where it made k more first; 0 if neither (k = 1 or 2): a
    difference of where the run's commands begin, not of what they are."""
    def rows(c: Commands, skip: int) -> list[tuple[float, int, int]]:
        return list(zip(c.force, c.echo, c.mode))[skip:]
    for k in (1, 2):
        for sign, (a, b) in ((k, (rows(recorded, k), rows(replayed, 0))),
                             (-k, (rows(recorded, 0), rows(replayed, k)))):
            n = min(len(a), len(b))
            if n > 2 * k and a[:n] == b[:n]:
                return sign
    return 0
