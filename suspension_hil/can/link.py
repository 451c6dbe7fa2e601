"""What a node does with the bus: send typed frames, receive and judge them, keep counts.

`Link` holds a node's bus, its codec and its receiver (the monitors of the messages it listens
to) and counts what it sent per message. `send` returns the frame it sent (with its E2E
counter), so a node never has to ask the codec what it is about to do.
"""
from __future__ import annotations

import logging
import math
import time
from typing import Any, Callable

import can

from suspension_hil.can.codec import Codec, Decoded, Encoded
from suspension_hil.can.monitor import MessageMonitor, Receiver
from suspension_hil.can.settings import MonitorConfig

log = logging.getLogger(__name__)
# What python-can transports raise on what came off the wire (udp_multicast's msgpack unpacking
# raises ValueError and TypeError kinds): counted as malformed frames, never fatal.
RECEIVE_ERRORS = (can.CanError, ValueError, TypeError, KeyError)


def _no_cpu() -> float:
    return math.nan


class Link:
    def __init__(self, bus: can.BusABC, codec: Codec, listens: dict[str, float],
                 monitor: MonitorConfig, frame_timestamps: bool = True,
                 static_payload: tuple[str, ...] = (),
                 identity: dict[str, tuple[str, int]] | None = None):
        self.bus = bus
        self.codec = codec
        self.receiver = Receiver(self.codec, listens, monitor, frame_timestamps, static_payload,
                                 identity)
        self.sent: dict[str, int] = {}
        self._extended = {m.name: True for m in codec.db.messages if m.is_extended_frame}
        self.send_errors = 0
        self.cpu_at_frame = math.nan

    def send(self, name: str, values: dict[str, Any]) -> Encoded | None:
        """Encode and send; returns the frame sent (ID, payload, clamped signals, E2E counter),
        None if the bus refused it (the counter moved on all the same, as a lost frame's)."""
        enc = self.codec.encode(name, values)
        fd = len(enc.data) > 8                 # a secured PDU: CAN FD, data phase switched
        try:
            self.bus.send(can.Message(arbitration_id=enc.frame_id, data=enc.data,
                                      is_extended_id=self._extended.get(name, False),
                                      is_fd=fd, bitrate_switch=fd))
        except can.CanError as err:
            self.send_errors += 1              # a full queue or a gone bus degrades, never kills
            if self.send_errors == 1:
                log.warning("send of %s refused by the bus: %s", name, err)
            return None
        self.sent[name] = self.sent.get(name, 0) + 1
        return enc

    def receive(self, timeout: float, now: Callable[[], float], poll_s: float = 0.0,
                cpu: bool = False) -> tuple[bool, Decoded | None]:
        """One frame from the bus within `timeout`: (whether one came, the frame if usable).

        With `poll_s`, the bus is first polled without blocking for up to that long (wall
        time): a busy wait that keeps the thread on its CPU, so a frame due any moment is taken
        without the cost of a wake-up. With `cpu`, `cpu_at_frame` is the thread CPU time just
        before the receive that returned the frame (a node's work on it counts from there);
        that clock is a system call (1.7-3 µs here, more than a poll's receive), so it is read
        only when asked."""
        try:
            msg = None
            if poll_s > 0 and timeout > 0:
                clock, recv = time.perf_counter, self.bus.recv
                cpu_now = time.thread_time if cpu else _no_cpu
                end = clock() + min(poll_s, timeout)
                while True:
                    self.cpu_at_frame = cpu_now()
                    msg = recv(0)
                    if msg is not None or clock() >= end:
                        break
                timeout = max(timeout - poll_s, 0.0)
            if msg is None:
                self.cpu_at_frame = time.thread_time() if cpu else math.nan
                msg = self.bus.recv(timeout)
        except RECEIVE_ERRORS:                 # a datagram the transport could not unpack
            self.receiver.counts["malformed"] += 1
            return True, None
        if msg is None:
            return False, None
        return True, self.receiver.receive(msg, now())

    def discard_waiting(self) -> int:
        """Drop, unjudged, what waited on the bus before the node was ready to serve it (a
        backlog its socket overflowed on is no loss of the link); returns how many."""
        n = 0
        while True:
            try:
                if self.bus.recv(0) is None:
                    return n
            except RECEIVE_ERRORS:
                pass
            n += 1

    def monitor(self, name: str) -> MessageMonitor:
        return self.receiver.monitors[name]

    def report(self) -> dict[str, Any]:
        bus = self.bus
        while not hasattr(bus, "garbage") and hasattr(bus, "bus"):   # under a fault bus
            bus = bus.bus
        return {"sent": dict(self.sent), "send_errors": self.send_errors,
                "received": self.receiver.report(),
                "transport": {"garbage": getattr(bus, "garbage", 0),
                              "foreign": getattr(bus, "foreign", 0)},
                **({"secoc": self.codec.secoc.report()} if self.codec.secoc else {})}
