"""The launcher's recording of the bus: `can.log` in candump `-l` format, and the bus watcher.

One thread receives every frame from the launcher's own socket, hands it to the watcher and
appends a candump line to a buffered file. It wakes every `batch_s` (20 ms) and takes what has
come since in one go: the socket holds the frames with their kernel timestamps meanwhile, and a
wake-up per batch instead of per frame is most of what a frame costs. A line is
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
import threading
import time
from pathlib import Path

import can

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
            import asammdf  # noqa: F401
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
        self.desk = [can.Logger(str(p)) for p in desk]
        self.batch_s = batch_s
        self.frames = 0
        self.undecodable = 0          # what the transport could not even make a frame of
        self.cpu_s = 0.0
        self.failure = ""
        self._file = open(self.path, "w", buffering=1 << 16)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="can-log", daemon=True)

    def start(self) -> "CanLog":
        self._thread.start()
        return self

    def _run(self) -> None:
        cpu0 = time.thread_time()
        write, channel = self._file.write, self.channel
        drain = getattr(self.bus, "drain", None) or self._drain    # hil_udp has its own
        stopping = False
        while not stopping:
            stopping = self._stop.wait(self.batch_s)      # one last batch after stop()
            try:
                batch = drain()
            except can.CanError as err:
                self._fail(f"receive failed: {err}")
                continue
            self.frames += len(batch)
            watch = self.watcher.on_message_received
            for msg in batch:
                watch(msg)
            if batch and not self.failure:
                try:
                    write("".join([candump_line(msg, channel) for msg in batch]))
                except OSError as err:
                    self._fail(f"writing {self.path} failed: {err}")
                for writer in self.desk:
                    try:
                        for msg in batch:
                            msg.channel = channel       # the logger's, never the wire's
                            writer.on_message_received(msg)
                    except OSError as err:
                        self._fail(f"writing {writer.file.name} failed: {err}")
        self.cpu_s = time.thread_time() - cpu0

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
        self._thread.join(5.0)
        for closing in [self._file.close] + [w.stop for w in self.desk]:
            try:
                closing()
            except OSError as err:
                self._fail(f"closing a log in {self.path.parent} failed: {err}")
        return {"frames": self.frames, "cpu_s": self.cpu_s, "undecodable": self.undecodable,
                "cpu_us_per_frame": self.cpu_s * 1e6 / self.frames if self.frames else None,
                "failure": self.failure or None}
