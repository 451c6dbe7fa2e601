"""What a node does with the bus: send typed frames, receive and judge them, keep counts.

`Link` holds a node's bus, its codec and its receiver (the monitors of the messages it listens
to) and counts what it sent per message. The lifecycle modes every node reports are here too,
and the stop handler that turns SIGINT/SIGTERM into a clean end of the loop.
"""
from __future__ import annotations

import signal
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Callable

import can

from suspension_hil.can.bus import BusConfig
from suspension_hil.can.busload import DEFAULT_BITRATE
from suspension_hil.can.codec import Codec, Decoded
from suspension_hil.config import finite, require
from suspension_hil.can.monitor import MonitorConfig, Receiver


class Mode(IntEnum):
    """Lifecycle of a node, sent in its frames (CmdMode, PlantMode, CtrlMode)."""
    CONFIGURE = 0
    WAIT = 1
    ACTIVE = 2
    DEGRADED = 3
    STOPPED = 4


@dataclass(frozen=True)
class LinkConfig:
    bus: BusConfig = field(default_factory=BusConfig)
    monitor: MonitorConfig = field(default_factory=MonitorConfig)
    nominal_bitrate: int = DEFAULT_BITRATE   # for the bus load figure; vcan has none
    status_period_s: float = 0.1             # PlantStatus / ControllerStatus
    peer_timeout_s: float = 15.0             # waiting for the other node to appear
    lost_peer_s: float = 2.0                 # silence after which a node ends its run
    startup_timeout_s: float = 60.0          # launch to a node's first frame (imports, design)

    def __post_init__(self):
        require(self.nominal_bitrate > 0, "nominal_bitrate", self.nominal_bitrate, "must be > 0")
        for name in ("status_period_s", "peer_timeout_s", "lost_peer_s", "startup_timeout_s"):
            finite(name, getattr(self, name), positive=True)


class Link:
    def __init__(self, bus: can.BusABC, codec: Codec, listens: dict[str, float],
                 monitor: MonitorConfig, frame_timestamps: bool = True):
        self.bus = bus
        self.codec = codec
        self.receiver = Receiver(self.codec, listens, monitor, frame_timestamps)
        self.sent: dict[str, int] = {}
        self.send_errors = 0

    def send(self, name: str, values: dict) -> tuple[int, ...] | None:
        """Encode and send; returns the clamped signals, None if the bus refused the frame."""
        enc = self.codec.encode(name, values)
        try:
            self.bus.send(can.Message(arbitration_id=enc.frame_id, data=enc.data,
                                      is_extended_id=False))
        except can.CanError:
            self.send_errors += 1              # a full queue or a gone bus degrades, never kills
            return None
        self.sent[name] = self.sent.get(name, 0) + 1
        return enc.clamped

    def receive(self, timeout: float, now: Callable[[], float]) -> tuple[bool, Decoded | None]:
        """One frame from the bus within `timeout`: (whether one came, the frame if usable)."""
        try:
            msg = self.bus.recv(timeout)
        except can.CanError:
            self.receiver.counts["malformed"] += 1
            return True, None
        if msg is None:
            return False, None
        return True, self.receiver.receive(msg, now())

    def monitor(self, name: str):
        return self.receiver.monitors[name]

    def report(self) -> dict:
        return {"sent": dict(self.sent), "send_errors": self.send_errors,
                "received": self.receiver.report()}


def on_stop_signals(stop: Callable[[], None]) -> None:
    """SIGINT and SIGTERM call `stop` (the loop then ends and the node writes its files)."""
    def handler(signum, _frame):
        stop()
    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
