"""What the launcher hears on the bus: the live status line and the hang detector.

Every frame comes from the launcher's logging socket and is read through the codec (never by
hand), so a frame of any shape is just data: counted, and used only when it decodes. To stay
cheap at 2000 frames/s, the live latency samples one command in `SAMPLE`, and a sensor frame is
only checked for its CRC and counter; status frames are decoded whole.
"""
from __future__ import annotations

import threading
import time
from collections import deque

import can

from suspension_hil.can.codec import Codec, DecodeStatus
from suspension_hil.dbc import SUSPENSION_DBC
from suspension_hil.runtime.lifecycle import Mode


SAMPLE = 8


class BusWatcher(can.Listener):
    """The live latency is the median, over the last 1000 commands, of bus time from a sensor
    frame to the command echoing its counter (the run's figures come from the plant's clock)."""

    def __init__(self, rate_hz: float):
        self.rate_hz = rate_hz
        self.sensor_frames = 0
        self.frames = 0
        self.undecoded = 0
        self._sensor_at: dict[int, float] = {}      # sensor counter -> bus timestamp
        self.latencies_us: deque[float] = deque(maxlen=1000)
        self.last_frame = time.monotonic()
        self.first_frame: float | None = None       # when the first node was heard
        self.status: dict[str, dict] = {}
        self.codec = Codec.from_file(SUSPENSION_DBC, observer=True)
        self._sensor_id = self.codec.message("SensorFrame").frame_id
        self._command_id = self.codec.message("ForceCommand").frame_id
        self._commands = 0
        self._lock = threading.Lock()

    def on_message_received(self, msg: can.Message) -> None:
        self.frames += 1
        self.last_frame = time.monotonic()
        if self.first_frame is None:
            self.first_frame = self.last_frame
        fid, data = msg.arbitration_id, bytes(msg.data)
        if fid == self._sensor_id:
            counter = self.codec.checked_counter(fid, data, msg.is_extended_id)
            if counter is None:
                self.undecoded += 1
            else:
                self.sensor_frames += 1
                self._sensor_at[counter] = msg.timestamp
            return
        if fid == self._command_id:
            self._commands += 1
            if self._commands % SAMPLE:
                return
        frame = self.codec.decode(fid, data, msg.is_extended_id)
        if frame.status is not DecodeStatus.OK:
            self.undecoded += 1
        elif frame.name == "ForceCommand":
            sent = self._sensor_at.get(int(frame.values["CmdEchoCounter"]))
            if sent is not None:
                self.latencies_us.append((msg.timestamp - sent) * 1e6)
        elif frame.name != "SensorFrame":
            with self._lock:
                self.status[frame.name] = frame.values

    @property
    def plant_stopped(self) -> bool:
        """The plant has said it stopped: from here on the nodes write their files, and a
        silent bus is the end of the run, not a hang."""
        with self._lock:
            mode = self.status.get("PlantStatus", {}).get("PlantMode")
        return mode == Mode.STOPPED

    def line(self, duration: float) -> str:
        with self._lock:
            p = self.status.get("PlantStatus", {})
            c = self.status.get("ControllerStatus", {})
        lat = sorted(self.latencies_us)
        latency = f"{lat[len(lat) // 2]:5.0f} µs" if lat else "    - µs"
        return (f"t {self.sensor_frames / self.rate_hz:6.2f}/{duration:.2f} s  latency {latency}  "
                f"plant {_mode(p, 'PlantMode'):8s} misses {int(p.get('PlantDeadlineMisses', 0)):5d} "
                f"fail-safe {int(p.get('PlantFailSafe', 0))}  controller {_mode(c, 'CtrlMode'):8s} "
                f"misses {int(c.get('CtrlDeadlineMisses', 0)):5d}")


def _mode(values: dict, key: str) -> str:
    try:
        return Mode(int(values[key])).name.lower()
    except (KeyError, ValueError):
        return "-"
