"""The plant emulator node: the time master of the rig.

Each cycle: take the newest valid force command (the command monitor decides), apply it through
the actuator, step the plant, send the sensor frame (every fourth cycle, with the preview sensor
on, the preview frame first). Between cycles the node waits on the bus,
so a command is judged the moment it arrives (its latency is measured from the send time of the
sensor frame whose counter it echoes). At the start of cycle k the command answering frame k-1
must be there, else it is a deadline miss and the last command is held; once the monitor times
out, the fail-safe (zero force) engages until valid commands return.

Lifecycle: configure -> wait -> active (degraded while the fail-safe is engaged) -> stopped.
In wait the plant sends, at the control rate, SensorFrames at rest marked with
SensorClipFlags bit 3 (`SENSOR_WAIT`: no run cycle) and PlantStatus (wait); its run starts
only once a valid ForceCommand has answered the latest of them, so a status frame alone (a
forged one, say) starts nothing, and any ECU that answers sensor frames is a peer. The frame
that started the run is recorded (`start_signal`). No force is applied before the command
monitor is valid the first time.
"""
from __future__ import annotations

import logging
import time
from typing import Any, Callable
from dataclasses import dataclass, field

import numpy as np

from plant_rt.plant import Plant, PlantConfig, PlantSample
from plant_rt.run import PlantRun
from suspension_hil import kernel
from suspension_hil.can.codec import Decoded
from suspension_hil.can.faults import FaultBus
from suspension_hil.fmu.model import FmuStepError
from suspension_hil.can.link import Link
from suspension_hil.can.settings import LinkConfig
from suspension_hil.can.preview import HEIGHTS, SAMPLES, preview_values, speed_values
from suspension_hil.runtime.cycle import PeriodicLoop, TimingConfig, percentiles_us
from suspension_hil.runtime.lifecycle import SENSOR_WAIT, Mode, StopReason
from suspension_hil.runtime.record import Columns
from suspension_hil.signals import MEASURED_COLUMNS, STATE_COLUMNS, TRUE_OUTPUT_COLUMNS, rerun_signals

log = logging.getLogger(__name__)

TRACE_COLUMNS = ("t", "road", *STATE_COLUMNS, *TRUE_OUTPUT_COLUMNS, *MEASURED_COLUMNS,
                 "force_used", "force", "fail_safe", "deadline_miss", "latency_us",
                 "command_interval_us",
                 "tyre_load_ratio", "sensor_flags", "mode", "wall_time")
SENSOR_SIGNALS = ("BodyAcc", "SuspTravel", "TyreDefl")   # SensorFrame, in the order of y


@dataclass
class PlantEvents:
    fail_safe_engaged: int = 0
    fail_safe_released: int = 0
    deadline_misses: int = 0
    commands_applied: int = 0
    link_clamped: int = 0                       # sensor frames with a value beyond the DBC
    log: list[Any] = field(default_factory=list)     # (cycle, what)


class PlantNode(PlantRun):
    def __init__(self, config: PlantConfig, link_config: LinkConfig, timing: TimingConfig,
                 link: Link, seed: int, steps: int, clock: Callable[[], float] = time.perf_counter,
                 faults: FaultBus | None = None) -> None:
        self.config, self.link_config, self.timing = config, link_config, timing
        self.link, self.clock, self.steps = link, clock, steps
        self.faults = faults                       # the FaultBus under `link`, if any
        self.period = 1.0 / config.rate_hz
        self.plant = Plant(config, seed, steps)
        self.compiled_code = kernel.warm_plant()   # loaded now, not in the loop
        self.mode = Mode.CONFIGURE
        self.events = PlantEvents()
        self.trace = Columns(steps, TRACE_COLUMNS)
        self.latency_us = np.full(steps, np.nan)
        self._latencies = 0
        self._sent_at: dict[int, float] = {}       # sensor counter -> send time
        self._last_sensor_counter: int | None = None   # of the frame the command must echo
        self._command = 0.0
        self._command_echo: int | None = None
        self._ever_valid = False
        self._run_answered = False                 # a command came in the run (not the wait)
        self.fail_safe = False
        self.compromised = False                   # a second sender of a frame it receives
        self._peer_compromised = False             # the controller said it found one
        self._saw_foreign = False                  # ... and the plant's own monitors did
        self.saturated = False                     # the last applied force at the limit
        self.peer_seen = False                     # a ControllerStatus heard (informative)
        self.peer_answered = False                 # a command answered the latest wait frame
        self._wait_counter: int | None = None      # counter of the latest wait SensorFrame
        self.wait_frames_sent = 0                  # SensorFrames of the wait phase (SENSOR_WAIT)
        self.wait_answers = 0                      # commands the monitor took in the wait phase
        self.start_signal: dict[str, Any] | None = None      # the frame that started the run
        self.fmu_report: dict[str, Any] | None = None        # a vehicle FMU's, kept when it is freed
        self.discarded_before_ready = 0            # frames that waited before the run loop
        self.loop = PeriodicLoop(self.period, timing, steps, wait=self.handle, clock=clock)
        self._last_latency_us = float("nan")
        self._link_ranges = [link.codec.signal_range("SensorFrame", s) for s in SENSOR_SIGNALS]
        self._preview_range = link.codec.signal_range("PreviewFrame", HEIGHTS[0])
        self._command_intervals = link.monitor("ForceCommand").interval
        self._monitors = tuple(link.receiver.monitors.items())
        self._poll_s = timing.poll_us * 1e-6
        self._awaiting_answer = False
        self._next_status = 0.0
        self.rt_report: dict[str, Any] = {}
        self.stopped_by: StopReason | None = None
        self.stop_detail = ""

    # frames ----------------------------------------------------------------------------
    def handle(self, timeout: float) -> bool:
        """Receive and act on at most one frame within `timeout` (the loop's wait); right after
        a sensor frame went out, poll for its answer for up to `timing.poll_us` first."""
        poll = self._poll_s if self._awaiting_answer else 0.0
        came, frame = self.link.receive(timeout, self.clock, poll)
        if frame is None:
            return came
        if frame.name == "ForceCommand" and self.mode == Mode.WAIT:
            self._on_wait_answer(frame)
        elif frame.name == "ForceCommand":
            self._run_answered = True
            now = self.clock()
            v = frame.values
            self._command, self._command_echo = float(v["Force"]), int(v["CmdEchoCounter"])  # type: ignore[index]
            self._awaiting_answer = False
            sent = self._sent_at.get(self._command_echo)
            if sent is not None and self._latencies < self.latency_us.size:
                self._last_latency_us = (now - sent) * 1e6
                self.latency_us[self._latencies] = self._last_latency_us
                self._latencies += 1
        elif frame.name == "ControllerStatus":
            self.peer_seen = True
            self._peer_compromised |= bool(frame.values["CtrlLinkCompromised"])  # type: ignore[index]
        return True

    def _on_wait_answer(self, frame: Decoded) -> None:
        """A command in the wait phase starts the run if the monitor takes it and it echoes
        the latest wait frame (so the peer has that frame, and the run's first is next)."""
        echo = int(frame.values["CmdEchoCounter"])  # type: ignore[index]  # a taken frame
        self.wait_answers += 1
        if self.peer_answered or echo != self._wait_counter \
                or not self.link.monitor("ForceCommand").valid:
            return
        self.peer_answered = True
        self.start_signal = {"frame": frame.name, "id": f"0x{frame.frame_id:X}",
                             "data": frame.data.hex().upper(), "counter": frame.counter,
                             "echo": echo, "at_monotonic_s": time.monotonic()}

    def quiet_s(self) -> float:
        """Seconds the loop stays idle from now: until its spin before the next due time, once
        this cycle's command has come (0 while it is awaited or the loop works)."""
        if self._awaiting_answer:
            return 0.0
        return max(self.loop.next_due - self.loop.spin - time.perf_counter(), 0.0)

    def drain(self) -> None:
        """Everything already waiting on the bus (used when stepping without a loop)."""
        while self.handle(0.0):
            pass

    # one cycle -------------------------------------------------------------------------
    def cycle(self, k: int, _due: float = 0.0) -> None:
        now = self.clock()
        if not self._saw_foreign:
            self._check_senders(k)
        valid, miss = self._judge_command(k, now)
        self.events.deadline_misses += miss
        force_cmd = self._command if valid else 0.0
        self.events.commands_applied += valid
        self.mode = Mode.DEGRADED if self.fail_safe else Mode.ACTIVE
        try:
            sample = self.plant.cycle(force_cmd)
        except FmuStepError as err:            # the vehicle FMU failed: safe state, then stop
            self._model_failed(k, str(err))
            return
        self.saturated = abs(sample.force) >= self.config.actuator.force_limit_n
        flags = sample.clip_flags | self._beyond_link(sample.measured)
        self._send_frames(k, sample, flags)
        self._record(k, force_cmd, sample, flags, miss)
        self.status(now)

    def _check_senders(self, k: int) -> None:
        """A second sender on any message the plant receives holds the fail-safe for the rest
        of the run. What the plant saw itself is said even when the controller said it first."""
        for name, m in self._monitors:
            if m.foreign:
                self.compromised = self._saw_foreign = True
                self.events.log.append((k, f"{m.foreign_word} of {name}: fail-safe held"))
                log.warning("plant: %s of %s; fail-safe for the rest", m.foreign_word, name)
                return
        if self._peer_compromised and not self.compromised:   # the controller found it first
            self.compromised = True
            self.events.log.append((k, "the controller found the link compromised: fail-safe "
                                       "held"))
            log.warning("plant: the controller found the link compromised; fail-safe for the "
                        "rest")

    def _judge_command(self, k: int, now: float) -> tuple[bool, bool]:
        """(the command is valid and applied, this cycle missed its deadline); engages or
        releases the fail-safe. The run's own commands count, not the wait phase's answers: a
        controller slow over its first run frames (a start-up stall) is not yet late."""
        valid = self.link.monitor("ForceCommand").poll(now) and not self.compromised \
            and self._run_answered
        miss = False
        if valid:
            self._ever_valid = True
            if self.fail_safe:
                self.fail_safe = False
                self.events.fail_safe_released += 1
                self.events.log.append((k, "fail-safe released"))
            if k > 0 and self._command_echo != self._last_sensor_counter:
                miss = True
        elif (self._ever_valid or self.compromised) and not self.fail_safe:
            self.fail_safe = True                  # compromised: safe even before a command
            self.events.fail_safe_engaged += 1
            self.events.log.append((k, "fail-safe engaged"))
        if self._ever_valid and not valid:
            miss = True
        return valid, miss

    def _send_frames(self, k: int, sample: PlantSample, flags: int) -> None:
        """PreviewFrame and VehicleSpeed where due, then SensorFrame k; a frame the bus refused
        cannot be answered: the next command is a miss whatever it echoes."""
        if self.plant.preview is not None and k % SAMPLES == 0:
            # the readings of cycles k..k+3, ahead of SensorFrame k (the DBC's PreviewFrame)
            readings = self.plant.preview[k:k + SAMPLES].tolist()
            self.link.send("PreviewFrame", preview_values(readings, self._preview_range))
        if self.plant.speed_period and k % self.plant.speed_period == 0:
            # the speed of cycle k, ahead of SensorFrame k (the DBC's VehicleSpeed)
            self.link.send("VehicleSpeed", speed_values(sample.speed))
        sent = self.link.send("SensorFrame", {"BodyAcc": sample.measured[0],
                                              "SuspTravel": sample.measured[1],
                                              "TyreDefl": sample.measured[2],
                                              "SensorClipFlags": flags})
        if sent is not None:
            self.events.link_clamped += bool(sent.clamped)
            self._sent_at[sent.counter] = self.clock()  # type: ignore[index]  # protected
        self._last_sensor_counter = None if sent is None else sent.counter
        self._awaiting_answer = sent is not None

    def _model_failed(self, k: int, why: str) -> None:
        """No vehicle to step: the fail-safe is engaged and said on the bus, and the run ends
        here, named; the files are written as after any stop."""
        if not self.fail_safe:
            self.fail_safe = True
            self.events.fail_safe_engaged += 1
        self.events.log.append((k, f"fail-safe engaged: {why}"))
        self.mode = Mode.DEGRADED
        self.status(self.clock(), Mode.DEGRADED)
        log.error("plant: %s", why)
        self.stop(StopReason.MODEL_FAILED, why)

    def _beyond_link(self, measured: tuple[float, ...]) -> int:
        """SensorClipFlags bits of the values the link's range clamps (DBC: "clipped by the ADC
        or the link range")."""
        flags = 0
        for i, (v, (lo, hi)) in enumerate(zip(measured, self._link_ranges)):
            if not lo <= v <= hi:
                flags |= 1 << i
        return flags

    def _record(self, k: int, force_used: float, s: PlantSample, flags: int,
                miss: bool) -> None:
        tr = self.trace
        tr.put(k, (k * self.period, self.plant.road[k], *s.state, *s.y_true, *s.measured,
                   force_used, s.force, self.fail_safe, miss, self._last_latency_us,
                   self._command_intervals.last * 1e6, s.tyre_load_ratio, flags,
                   int(self.mode), time.time()))               # TRACE_COLUMNS' order
        tr.rows = k + 1

    def trace_rows(self) -> int:
        """Rows complete in every traced array (the loop's statistics come last)."""
        return min(self.trace.rows, self.loop.stats.cycles)

    def trace_signals(self) -> dict[str, Any]:
        """Entity -> {series -> per-cycle array}, for runtime.trace.TraceRecorder."""
        stats = self.loop.stats
        columns = {**self.trace.arrays, "lateness_us": stats.lateness_us,
                   "compute_us": stats.compute_us, "cpu_work_us": stats.cpu_work_us}
        return rerun_signals(columns, "plant")

    def status(self, now: float, mode: Mode | None = None) -> None:
        if now < self._next_status and mode is None:
            return
        self._next_status = now + self.link_config.status_period_s
        stats = self.loop.stats if self.loop.stats.cycles else None
        invalid = self.link.monitor("ForceCommand").invalid_frames
        self.link.send("PlantStatus", {
            "PlantMode": int(mode if mode is not None else self.mode),
            "PlantFailSafe": int(self.fail_safe),
            "PlantActuatorSaturated": int(self.saturated),
            "PlantLinkCompromised": int(self.compromised),
            # counts saturate at their signal's maximum (the codec clamps and says so)
            "PlantOverruns": stats.overruns if stats else 0,
            "PlantDeadlineMisses": self.events.deadline_misses,
            "PlantInvalidFrames": invalid})

    # the run ---------------------------------------------------------------------------
    def wait_step(self) -> None:
        """One cycle of the wait phase: PlantStatus (wait) when due, and a SensorFrame at rest
        marked `SENSOR_WAIT`, whose answer starts the run (the fault bus injects nothing
        before its `start`, so faults act on the run alone)."""
        self.mode = Mode.WAIT
        self.status(self.clock())
        sent = self.link.send("SensorFrame", {"BodyAcc": 0.0, "SuspTravel": 0.0,
                                              "TyreDefl": 0.0, "SensorClipFlags": SENSOR_WAIT})
        self._wait_counter = None if sent is None else sent.counter
        self.wait_frames_sent += sent is not None

    def wait_for_peer(self) -> bool:
        """Wait phase at the control rate until a command answers, the node is stopped or
        `peer_timeout_s` runs out."""
        start = self.clock()
        while not self.peer_answered and self.clock() - start < self.link_config.peer_timeout_s:
            if self.stopped_by is not None:
                return False
            self.wait_step()
            due = self.clock() + self.period
            while not self.peer_answered and (left := due - self.clock()) > 0:
                self.handle(left)
        return self.peer_answered

    def run(self) -> dict[str, Any]:
        self.get_ready()
        if not self.wait_for_peer():
            self.stop(StopReason.PEER_NEVER_APPEARED, "the controller never appeared")
            return self.finish()
        if self.stopped_by is not None:
            return self.finish()
        return self.timed_run()

    def finish(self) -> dict[str, Any]:
        self.mode = Mode.STOPPED
        close = getattr(self.plant.car, "close", None)
        if close is not None:                      # a vehicle FMU: terminated, freed
            self.fmu_report = self.plant.car.model.report()
            close()
        for _ in range(3):
            self.status(self.clock(), Mode.STOPPED)
        return self.report()

    def report(self) -> dict[str, Any]:
        e = self.events
        loop = self.loop.stats.summary()
        return {"node": "plant", "cycles": self.trace.rows, "steps_planned": self.steps,
                "stopped_by": (self.stopped_by or StopReason.END_OF_RUN).value,
                "stop_detail": self.stop_detail, "realtime": self.rt_report,
                "compiled_code": self.compiled_code,
                "start_signal": self.start_signal, "run_started_at": self.run_started_at,
                "discarded_before_ready": self.discarded_before_ready,
                "wait_frames_sent": self.wait_frames_sent, "wait_answers": self.wait_answers,
                "run_ended_at": self.run_ended_at, "stopped_at": self.stopped_at,
                "host_steal_s": self.host_steal_s, "loop": loop,
                "latency_us": percentiles_us(self.latency_us[:self._latencies]),
                "deadline_misses": e.deadline_misses, "fail_safe_engaged": e.fail_safe_engaged,
                "fail_safe_released": e.fail_safe_released,
                "commands_applied": e.commands_applied, "link_clamped": e.link_clamped,
                "events": e.log,
                "sensor_clipped": self.plant.sensors.clipped.tolist(),
                "link": self.link.report(),
                "faults": self.faults.report() if self.faults is not None else {},
                "fmu": self.fmu_report if self.fmu_report is not None else (
                    self.plant.car.model.report() if self.plant.config_fmu else None)}
