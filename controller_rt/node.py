"""The controller ECU node: answers every sensor frame with a force command.

On a sensor frame: one Kalman prediction for each frame lost since the last (the filter carries
its prediction forward), then the update with the measurement, the law and the command, which
echoes the frame's counter. The time from the frame's arrival to the command's send is the
compute time, checked against `deadline_fraction` of the period. With the preview sensor on,
each sensor frame (lost ones too) takes one reading of the last PreviewFrame the monitor
vouched for, so a preview law sees the same reading per cycle as offline.

Lifecycle: configure -> wait (ControllerStatus; the plant's wait frames, SensorClipFlags
`SENSOR_WAIT`, are answered with zero force and nothing else, and the run's frames count from
the first without it) -> active -> degraded (sensor frames stale or invalid: zero force,
sent on the node's own clock when no frames come; the estimator restarts when they return) ->
stopped (the plant says so, or is silent for `lost_peer_s`, or a signal). A stop request it
acts on is recorded with the frames that carried it (`stop_request`), and the moment of the
stop (`stopped_at`, time.monotonic(), the clock every process of the host shares), so the rig
can tell a controller that stopped while the plant ran on.
"""
from __future__ import annotations

import logging
import math
import time
from pathlib import Path
from typing import Any, Callable

from controller_rt.controller import LAWS, ControllerConfig, ControlStep, build_controller
from suspension_hil import kernel
from suspension_hil.can import e2e
from suspension_hil.can.codec import Decoded
from suspension_hil.can.link import Link
from suspension_hil.can.settings import LinkConfig
from suspension_hil.can.preview import PreviewQueue, SpeedReading, preview_readings
from suspension_hil.runtime.cycle import TimingConfig, percentiles_us, sampled_us
from suspension_hil.runtime.realtime import poll_within_share, realtime_setup
from suspension_hil.runtime.lifecycle import SENSOR_WAIT, Mode, StopReason
from suspension_hil.runtime.record import Columns, write_json
from suspension_hil.signals import ESTIMATE_COLUMNS, MEASURED_COLUMNS, law_columns, rerun_signals

log = logging.getLogger(__name__)
PLUGIN_LAW_INDEX = 255              # CmdLaw of a plugin law (the DBC says so)

TRACE_COLUMNS = ("index", "t", "wall_time", "t_recv", *MEASURED_COLUMNS, *ESTIMATE_COLUMNS,
                 "sigma", "k_hat", "force_cmd", "cmd_flags", "mode", "compute_us",
                 "sensor_interval_us", "cpu_work_us", "preview", "preview_valid")
FLAG_CLAMPED = 1                 # CmdFlags bit 0: the force was clamped (limit or link range)
FLAG_ESTIMATOR_INITIALISED = 2   # CmdFlags bit 1: the estimator has a measurement since reset


class ControllerNode:
    def __init__(self, config: ControllerConfig, link_config: LinkConfig, timing: TimingConfig,
                 link: Link, capacity: int, clock: Callable[[], float] = time.perf_counter) -> None:
        self.config, self.link_config, self.timing = config, link_config, timing
        self.link, self.clock = link, clock
        self.period = 1.0 / config.rate_hz
        self.deadline_s = timing.deadline_fraction * self.period
        self.controller = build_controller(config)
        self.compiled_code = kernel.warm_controller()   # loaded now, not in the loop
        # a built-in law's index on the bus; 255 for a plugin law (its name is in the report)
        self.law_index = list(LAWS).index(config.law) if config.law in LAWS else PLUGIN_LAW_INDEX
        self.mode = Mode.CONFIGURE
        self._law_names = getattr(self.controller.law, "signal_names", ())
        self._law_columns = law_columns(self._law_names)      # a plugin law's own signals
        self.trace = Columns(capacity, TRACE_COLUMNS + self._law_columns)
        self.deadline_misses = 0
        self.overruns = 0                # frames whose handling took longer than a period
        self.clamped = 0                 # commands sent with CmdFlags' clamped bit
        self.predictions_only = 0
        self.degraded_entered = 0
        self.recovered = 0
        self.estimator_resets = 0
        self.events: list[tuple[int | None, str]] = []
        self._last_index: int | None = None
        self._last_frame_at: float | None = None
        self._last_echo = 0
        self._estimator_ready = False
        self.compromised = False                 # a second sender of a frame it receives seen
        self._saw_foreign = False                # ... by its own monitors (not the plant's word)
        self._run_id = link_config.run_id         # this run's identity, in every command
        self._poll_s = timing.poll_us * 1e-6
        self._cpu_every = timing.cpu_sample_every   # frames whose CPU work is measured: 1 in N
        self._sensor_frames = 0
        self._stop_requests: list[dict[str, Any]] = []   # the PlantStatus frames saying stopped, in a row
        self.stop_request: list[dict[str, Any]] | None = None   # those it stopped on
        self._run_base = 0               # the monitor's index of the run's first sensor frame
        self.wait_frames = 0             # the plant's wait frames answered
        self.discarded_before_ready = 0  # frames that waited on the bus before the run loop
        self.stopped_at: float | None = None
        self._force_range = link.codec.signal_range("ForceCommand", "Force")
        self._next_status = 0.0
        self._next_degraded_send = 0.0
        self._running = False
        self._cpu_at_start = self._cpu_total_s = 0.0
        self.stopped_by: StopReason | None = None
        self.stop_detail = ""
        self.rt_report: dict[str, Any] = {}
        # the preview frame's readings, one per sensor frame, when the link monitors it
        self.preview = PreviewQueue() if "PreviewFrame" in link.receiver.monitors else None
        self.speed = SpeedReading() if "VehicleSpeed" in link.receiver.monitors else None
        self.preview_lost = 0            # times a preview law fell back to its feedback law
        self._preview_valid = False

    def service(self, timeout: float) -> bool:
        """Handle at most one frame (waiting up to `timeout`), then the node's own timers;
        True if a frame came. The thread CPU time from the receive that took the frame to the
        command sent is a frame's CPU work, measured on every `cpu_sample_every`-th sensor
        frame (the clock is a system call; NaN on the others)."""
        timeout, poll = self._wait_plan(timeout)
        came, frame = self.link.receive(timeout, self.clock, poll,
                                        cpu=self._sensor_frames % self._cpu_every == 0)
        now = self.clock()
        if frame is not None:
            if frame.name == "SensorFrame":
                self._on_sensor(frame, now, self.link.cpu_at_frame)
            elif frame.name == "PreviewFrame":
                self._on_preview(frame)
            elif frame.name == "VehicleSpeed":
                if self.link.monitor("VehicleSpeed").valid:
                    self.speed.put(frame.values)  # type: ignore[union-attr, arg-type]
            elif frame.name == "PlantStatus":
                self._on_plant_status(frame)
        self._check_second_sender(now)
        sensors = self.link.monitor("SensorFrame")
        if not sensors.poll(now) and self.mode == Mode.ACTIVE:
            self._enter_degraded(now, "sensor frames stale")
        if self.mode == Mode.DEGRADED and now >= self._next_degraded_send \
                and (self._last_frame_at is None or now - self._last_frame_at > self.period):
            self._send_command(0.0, False)
            self._next_degraded_send = now + self.period
        if self._last_frame_at is not None and now - self._last_frame_at > self.link_config.lost_peer_s:
            self.stop(StopReason.PEER_SILENT, "the plant went silent")
        self.status(now)
        return came

    def _check_second_sender(self, now: float) -> None:
        """A second sender of anything the controller receives: degraded for the rest of the run
        (zero force), and CtrlLinkCompromised says so on the bus. What it saw itself is said
        even when the plant said it first."""
        if self._saw_foreign:
            return
        for name, monitor in self.link.receiver.monitors.items():
            if monitor.foreign:
                self._saw_foreign = True
                if self.compromised:          # degraded already, on the plant's word
                    self.events.append((self._last_index, f"{monitor.foreign_word} of {name}"))
                else:
                    self.compromised = True
                    self._enter_degraded(now, f"{monitor.foreign_word} of {name}")
                log.warning("controller: %s of %s; degraded for the rest", monitor.foreign_word,
                            name)
                return

    def _on_plant_status(self, frame: Decoded) -> None:
        """The contract's stop request: PlantMode = stopped in two accepted PlantStatus frames in
        a row (the plant sends three) while that message's monitor is valid; a single frame,
        spoofed or not, stops nothing. The frames it stops on are kept in the report. A plant
        that found the link compromised (a second sender, another rig) says so; the controller
        then holds its degraded state as well, as if it had found it itself."""
        if frame.values["PlantLinkCompromised"] and not self.compromised:  # type: ignore[index]
            self.compromised = True
            self._enter_degraded(self.clock(), "the plant found the link compromised")
            log.warning("controller: the plant found the link compromised; degraded for the rest")
        if frame.values["PlantMode"] != Mode.STOPPED:  # type: ignore[index]
            self._stop_requests.clear()
            return
        self._stop_requests.append({"id": f"0x{frame.frame_id:X}", "data": frame.data.hex().upper(),
                                    "counter": frame.counter, "at_monotonic_s": time.monotonic(),
                                    "last_sensor_index": self._last_index})
        if len(self._stop_requests) >= 2 and self.link.monitor("PlantStatus").valid:
            if self.stopped_by is None:
                self.stop_request = self._stop_requests[-2:]
            self.stop(StopReason.PEER_STOPPED, "the plant stopped")

    def quiet_s(self) -> float:
        """Seconds the node stays idle from now: until it starts polling for the next frame."""
        if self._last_frame_at is None:
            return 1.0
        return max(self._last_frame_at + self.period - self._poll_s - time.perf_counter(), 0.0)

    def _wait_plan(self, timeout: float) -> tuple[float, float]:
        """(timeout, poll): block until `poll_us` before the next sensor frame is due (one
        period after the last), then busy-poll for it, so it is taken without a wake-up."""
        if not self._poll_s or self._last_frame_at is None or timeout <= 0:
            return timeout, 0.0
        until_poll = self._last_frame_at + self.period - self._poll_s - self.clock()
        if until_poll > 0:
            return min(timeout, until_poll), 0.0
        return timeout, min(timeout, 2 * self._poll_s)

    def _on_preview(self, frame: Decoded) -> None:
        """Readings for the next four sensor frames, if the preview monitor vouches for them."""
        if self.link.monitor("PreviewFrame").valid:
            self.preview.put(preview_readings(frame.values))  # type: ignore[union-attr, arg-type]
        else:
            self.preview.clear()  # type: ignore[union-attr]

    def _reading(self) -> float:
        return self.preview.take() if self.preview is not None else math.nan

    def _speed(self) -> float:
        return self.speed.take() if self.speed is not None else math.nan

    def _on_wait_frame(self, frame: Decoded, now: float) -> None:
        """The plant waits for an answer to start its run: zero force, echoing the frame; the
        run's frames count from the next one. Outside the wait, such a frame is ignored."""
        if self.mode not in (Mode.CONFIGURE, Mode.WAIT):
            return
        self._run_base = self.link.monitor("SensorFrame").index + 1
        self._last_frame_at = now
        self._last_echo = frame.counter  # type: ignore[assignment]  # protected
        self.wait_frames += 1
        self._send_command(0.0, False)

    def _on_sensor(self, frame: Decoded, now: float, cpu_at_receive: float) -> None:
        if int(frame.values["SensorClipFlags"]) & SENSOR_WAIT:  # type: ignore[index]
            self._on_wait_frame(frame, now)
            return
        monitor = self.link.monitor("SensorFrame")
        index = monitor.index - self._run_base
        skipped = 0 if self._last_index is None else max(index - self._last_index - 1, 0)
        self._last_index, self._last_frame_at = index, now
        ctrl = self.controller
        self._check_second_sender(now)
        lost = skipped
        if self.mode == Mode.DEGRADED and monitor.valid and not self.compromised:
            self.mode = Mode.ACTIVE
            self.recovered += 1
            self.events.append((index, "recovered"))
            ctrl.reset()
            skipped = 0
        if skipped >= e2e.COUNTER_MODULO - 1:  # beyond what the counter proves: start afresh
            ctrl.reset()
            self.estimator_resets += 1
            skipped = 0
        for _ in range(lost - skipped):        # the lost frames' readings, not stepped
            ctrl.pass_preview(self._reading(), self._speed())
        for _ in range(skipped):               # carry the prediction across lost frames
            ctrl.step(None, self._reading(), self._speed())
        self.predictions_only += skipped
        v = frame.values
        y = (v["BodyAcc"], v["SuspTravel"], v["TyreDefl"])  # type: ignore[index]
        reading = self._reading()
        step = ctrl.step(y, reading, self._speed())
        self._note_preview(index, getattr(ctrl.law, "preview_valid", False))
        self._estimator_ready = True
        if self.mode in (Mode.CONFIGURE, Mode.WAIT) and monitor.valid:
            self.mode = Mode.ACTIVE
            self.events.append((index, "active"))
        elif self.mode == Mode.ACTIVE and not monitor.valid:
            self._enter_degraded(now, "sensor frames invalid")
        active = self.mode == Mode.ACTIVE
        self._last_echo = frame.counter  # type: ignore[assignment]  # protected
        flags = self._send_command(step.force if active else 0.0, active and step.clamped)
        compute = self.clock() - now
        self.deadline_misses += compute > self.deadline_s
        self.overruns += compute > self.period
        cpu = math.nan if math.isnan(cpu_at_receive) else time.thread_time() - cpu_at_receive
        self._sensor_frames += 1
        self._record(index, now, y, step, flags, compute, cpu, reading)

    def _note_preview(self, index: int, valid: bool) -> None:
        """A preview law that loses its preview runs as its feedback law: counted, logged as an
        event, and said in ControllerStatus (CtrlPreviewValid)."""
        if self._preview_valid and not valid:
            self.preview_lost += 1
            self.events.append((index, f"preview lost ({self.controller.law.preview_why_not()}):"
                                       " feedback only"))
        elif valid and not self._preview_valid and self.preview_lost:
            self.events.append((index, "preview back"))
        self._preview_valid = valid

    def _enter_degraded(self, now: float, why: str) -> None:
        self.mode = Mode.DEGRADED
        self.degraded_entered += 1
        self.events.append((self._last_index, f"degraded: {why}"))
        self._next_degraded_send = now

    def _send_command(self, force: float, clamped: bool) -> int:
        """Send the command; returns its CmdFlags."""
        lo, hi = self._force_range
        clamped = clamped or not lo <= force <= hi
        flags = (FLAG_CLAMPED if clamped else 0) | (
            FLAG_ESTIMATOR_INITIALISED if self._estimator_ready else 0)
        self.clamped += clamped
        self.link.send("ForceCommand", {"Force": force, "CmdEchoCounter": self._last_echo,
                                        "CmdMode": int(self.mode), "CmdFlags": flags,
                                        "CmdLaw": self.law_index, "CmdRunId": self._run_id})
        return flags

    def _record(self, index: int, now: float, y: Any, step: ControlStep, flags: int,
                compute: float, cpu: float, reading: float) -> None:
        tr = self.trace
        r = tr.rows
        if r >= tr.capacity:
            return
        tr.put(r, (index, index * self.period, time.time(), now, y[0], y[1], y[2],
                   *step.estimate, step.sigma, step.k_hat,
                   step.force if self.mode == Mode.ACTIVE else 0.0, flags, int(self.mode),
                   compute * 1e6, self.link.monitor("SensorFrame").interval.last * 1e6,
                   cpu * 1e6, reading, self._preview_valid))       # TRACE_COLUMNS' order
        if self._law_columns:
            for column, value in zip(self._law_columns, self.controller.law.signal_values()):
                tr[column][r] = value
        tr.rows = r + 1

    def trace_rows(self) -> int:
        return self.trace.rows

    def trace_signals(self) -> dict[str, Any]:
        """Entity -> {series -> per-frame array}, for runtime.trace.TraceRecorder."""
        return rerun_signals(self.trace.arrays, "controller")

    def status(self, now: float, force: bool = False) -> None:
        if now < self._next_status and not force:
            return
        self._next_status = now + self.link_config.status_period_s
        invalid = self.link.monitor("SensorFrame").invalid_frames
        k_hat = self.controller.law.k_hat
        self.link.send("ControllerStatus", {
            "CtrlMode": int(self.mode), "CtrlDegraded": int(self.mode == Mode.DEGRADED),
            "CtrlEstimatorValid": int(self._estimator_ready),
            "CtrlLinkCompromised": int(self.compromised),
            "CtrlPreviewValid": int(self._preview_valid),
            # counts saturate at their signal's maximum (the codec clamps and says so)
            "CtrlOverruns": self.overruns,
            "CtrlDeadlineMisses": self.deadline_misses,
            "CtrlInvalidFrames": invalid,
            "CtrlAdaptiveGainLog": math.log10(k_hat) if k_hat == k_hat and k_hat > 0 else -12.8})

    def run(self) -> dict[str, Any]:
        t = self.timing
        self.rt_report = realtime_setup("controller", t.controller, mlockall=t.mlockall,
                                        timer_slack_ns=t.timer_slack_ns, gc_freeze=t.gc_freeze,
                                        idle=t.idle)
        self._poll_s = poll_within_share(self._poll_s, self.period, self.rt_report)
        self.mode = Mode.WAIT
        self._running = self.stopped_by is None      # a stop before the run is kept
        self.discarded_before_ready = self.link.discard_waiting()
        start = self.clock()
        self._cpu_at_start = time.thread_time()
        while self._running:
            self.service(min(self.period, self.link_config.status_period_s))
            if self._last_frame_at is None and self.clock() - start > self.link_config.peer_timeout_s:
                self.stop(StopReason.PEER_NEVER_APPEARED, "the plant never appeared")
        self.mode = Mode.STOPPED
        self._cpu_total_s = time.thread_time() - self._cpu_at_start
        for _ in range(3):
            self.status(self.clock(), force=True)
        return self.report()

    def stop(self, why: StopReason = StopReason.SIGNAL, detail: str = "") -> None:
        """End the run (the first reason given is the one reported)."""
        if self.stopped_by is None:
            self.stopped_by, self.stop_detail = why, detail or why.value
            self.stopped_at = time.monotonic()
            log.info("controller stopping: %s", self.stop_detail)
        self._running = False

    def report(self) -> dict[str, Any]:
        n = self.trace.rows
        return {"node": "controller", "law": self.config.law, "frames_answered": n,
                "stopped_by": (self.stopped_by or StopReason.END_OF_RUN).value,
                "stop_detail": self.stop_detail, "stopped_at": self.stopped_at,
                "compiled_code": self.compiled_code,
                "stop_request": self.stop_request, "last_sensor_index": self._last_index,
                "wait_frames_answered": self.wait_frames,
                "discarded_before_ready": self.discarded_before_ready, "realtime": self.rt_report,
                "compute_us": percentiles_us(self.trace["compute_us"][:n]),
                "cpu_us": {"work": sampled_us(self.trace["cpu_work_us"][:n]),
                           "total_per_frame_mean": self._cpu_total_s * 1e6 / max(n, 1)},
                "deadline_s": self.deadline_s, "deadline_misses": self.deadline_misses,
                "overruns": self.overruns, "commands_clamped": self.clamped,
                "predictions_only": self.predictions_only,
                "estimator_resets": self.estimator_resets,
                "degraded_entered": self.degraded_entered, "recovered": self.recovered,
                "preview": None if self.preview is None else {
                    "frames": self.preview.frames,
                    "readings_missing": self.preview.readings_missing,
                    "lost": self.preview_lost,
                    "tyre_guard_cycles": getattr(getattr(self.controller.law, "guard", None),
                                                 "active", None)},
                "speed": None if self.speed is None else {
                    "frames": self.speed.frames, "invalid": self.speed.invalid,
                    "losses": getattr(getattr(self.controller.law, "buffer", None),
                                      "speed_losses", 0)},
                "events": self.events, "link": self.link.report()}

    def save(self, out: Path) -> None:
        self.trace.save(out / "controller_trace.npz")
        write_json(out / "controller.json", self.report())
