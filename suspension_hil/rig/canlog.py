"""The launcher's recording of the bus: `can.log` in candump `-l` format, and the bus watcher.

Receiving is apart from writing, so no writer can slow the socket's reader: one thread takes
every frame from the launcher's own socket (a large receive buffer), hands it to the watcher
and queues it; it wakes every `batch_s` (20 ms) and takes what has come since in one go (the
socket holds the frames with their kernel timestamps meanwhile). A second thread writes the
queued batches, to `can.log` and to the desk logs. What the kernel dropped for want of buffer
(where the socket says: hil_udp's SO_RXQ_OVFL) is counted, and so is every frame received but
not written; the run folder compares the log with what the nodes sent. `can.log` is written
whole lines at a time: a write that fails (a full disk) is cut back to the last whole line, so
the log stays readable to there. A line is
 `(seconds) CHANNEL ID#DATA`, with the logger's own
channel name (never one from the wire), 3 hex digits for standard IDs and 8 for extended ones,
`R` for remote frames, as `cantools decode` and `canplayer` read it. It measures its own thread
CPU time per frame, which the run folder reports. A frame of any shape is data; a receive or
write error is kept as the logger's failure, and the thread goes on watching.

Beside it, `hil rig --log FILE` writes the same frames in a format the desk tools read, through
python-can's own writers (`DESK_FORMATS`: Vector BLF and ASC, PEAK TRC, ASAM MF4 with the
`logs` extra), with the logger's channel too.
"""
from __future__ import annotations

import logging
import os
import queue
import threading
import time
from pathlib import Path

import can

from suspension_hil import mf4
from suspension_hil.can.link import RECEIVE_ERRORS

log = logging.getLogger(__name__)
CAN_ERR_FLAG = 0x20000000


def candump_line(msg: can.Message, channel: str) -> str:
    if msg.is_error_frame:
        fid = f"{CAN_ERR_FLAG | msg.arbitration_id:08X}"
    elif msg.is_extended_id:
        fid = f"{msg.arbitration_id:08X}"
    else:
        fid = f"{msg.arbitration_id:03X}"
    data = "R" if msg.is_remote_frame else msg.data.hex().upper()
    if msg.is_fd:                      # candump's CAN FD form: ID##<flags: 1 BRS, 2 ESI><data>
        flags = (1 if msg.bitrate_switch else 0) | (2 if msg.error_state_indicator else 0)
        return f"({msg.timestamp or time.time():.6f}) {channel} {fid}##{flags:X}{data}\n"
    return f"({msg.timestamp or time.time():.6f}) {channel} {fid}#{data}\n"


DESK_FORMATS = (".blf", ".asc", ".trc", ".mf4")


def check_desk_log(path: Path) -> Path:
    """A `--log` file python-can can write here, or a ConfigError naming it."""
    from suspension_hil.config import ConfigError
    path = Path(path)
    if path.suffix.lower() not in DESK_FORMATS:
        raise ConfigError("--log", str(path), f"the format goes by the suffix: one of "
                          f"{', '.join(DESK_FORMATS)} (can.log is always written)")
    if path.suffix.lower() == ".mf4":
        try:
            mf4.require()
        except ImportError:
            raise ConfigError("--log", str(path), "MF4 needs asammdf: pip install "
                              "'suspension-hil[logs]' (python-can[mf4])") from None
    return path


class CanLog:
    """Records `bus` into `path` from a thread; `watcher.on_message_received` sees each frame;
    `desk` are more files (DESK_FORMATS) written by python-can's writers from the same frames."""

    def __init__(self, bus: can.BusABC, path: Path, channel: str, watcher, batch_s: float = 0.02,
                 desk: tuple[Path, ...] = ()):
        self.bus, self.path, self.channel, self.watcher = bus, Path(path), channel, watcher
        self.desk_paths = tuple(Path(p) for p in desk)
        self.desk = [can.Logger(str(p)) for p in desk]
        self.desk_written = [0] * len(self.desk)
        self.batch_s = batch_s
        self.frames = 0               # received
        self.written = 0              # lines in can.log
        self.undecodable = 0          # what the transport could not even make a frame of
        self.cpu_s = 0.0              # both threads
        self.queue_max = 0            # batches waiting for the writer, at most
        self.failure = ""
        self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._whole = 0               # bytes of can.log up to its last whole line
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._stop = threading.Event()
        self._threads = (threading.Thread(target=self._receive, name="can-log-rx", daemon=True),
                         threading.Thread(target=self._write, name="can-log-write", daemon=True))

    def start(self) -> "CanLog":
        for t in self._threads:
            t.start()
        return self

    def _receive(self) -> None:
        cpu0 = time.thread_time()
        drain = getattr(self.bus, "drain", None) or self._drain    # hil_udp has its own
        stopping = False
        while not stopping:
            stopping = self._stop.wait(self.batch_s)      # one last batch after stop()
            try:
                batch = drain()
            except can.CanError as err:
                self._fail(f"receive failed: {err}")
                continue
            if not batch:
                continue
            self.frames += len(batch)
            watch = self.watcher.on_message_received
            for msg in batch:
                watch(msg)
            self._queue.put(batch)
            self.queue_max = max(self.queue_max, self._queue.qsize())
        self._queue.put(None)
        self.cpu_s += time.thread_time() - cpu0

    def _write(self) -> None:
        cpu0 = time.thread_time()
        channel = self.channel
        while (batch := self._queue.get()) is not None:
            if not self.failure:
                self._append("".join([candump_line(msg, channel) for msg in batch]), len(batch))
            for i, writer in enumerate(self.desk):
                try:
                    for msg in batch:
                        msg.channel = channel       # the logger's, never the wire's
                        writer.on_message_received(msg)
                    self.desk_written[i] += len(batch)
                except OSError as err:
                    self._fail(f"writing {self.desk_paths[i]} failed: {err}")
        self.cpu_s += time.thread_time() - cpu0

    def _append(self, text: str, lines: int) -> None:
        """Whole lines to can.log; a failed write is cut back to the last whole line."""
        raw = text.encode()
        data = memoryview(raw)
        try:
            while data:
                data = data[os.write(self._fd, data):]
        except OSError as err:
            self._fail(f"writing {self.path} failed: {err}")
            try:
                os.ftruncate(self._fd, self._whole)
                os.lseek(self._fd, self._whole, os.SEEK_SET)
            except OSError:
                pass
            return
        self._whole += len(raw)
        self.written += lines

    def _drain(self) -> list[can.Message]:
        batch = []
        while True:
            try:
                msg = self.bus.recv(0)
            except RECEIVE_ERRORS:            # a datagram the transport could not unpack
                self.undecodable += 1
                continue
            if msg is None:
                return batch
            batch.append(msg)

    def _fail(self, why: str) -> None:
        if not self.failure:
            self.failure = why
            log.error("CAN log: %s", why)

    def stop(self) -> dict:
        """Stop, flush and close; returns the logger's figures for the run folder."""
        self._stop.set()
        for t in self._threads:
            t.join(30.0)
        for closing in [lambda: os.close(self._fd)] + [w.stop for w in self.desk]:
            try:
                closing()
            except (OSError, ValueError) as err:
                self._fail(f"closing a log in {self.path.parent} failed: {err}")
        drops = getattr(self.bus, "kernel_drops", None)
        return {"frames": self.frames, "written": self.written,
                "not_written": self.frames - self.written,
                "desk_written": {p.name: n for p, n in zip(self.desk_paths, self.desk_written)},
                "kernel_drops": drops, "queue_max_batches": self.queue_max,
                "cpu_s": self.cpu_s, "undecodable": self.undecodable,
                "cpu_us_per_frame": self.cpu_s * 1e6 / self.frames if self.frames else None,
                "failure": self.failure or None}
