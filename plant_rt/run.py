"""What both plant nodes share once their peer has answered: the timed run, the stop and the
files (plant_rt.node for the quarter-car contract, plant_rt.mapped for a user's)."""
from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any, Callable

from suspension_hil.can.faults import FaultBus
from suspension_hil.can.link import Link
from suspension_hil.runtime.cycle import PeriodicLoop, TimingConfig
from suspension_hil.runtime.host import steal_s
from suspension_hil.runtime.lifecycle import StopReason
from suspension_hil.runtime.record import Columns
from suspension_hil.runtime.realtime import poll_within_share, realtime_setup
from suspension_hil.runtime.record import write_json

log = logging.getLogger(__name__)


class PlantRun:
    """Needs `loop`, `faults`, `link`, `timing`, `cycle`, `finish`, `report`, `trace`; sets the
    run's times."""

    # what the node classes give it (plant_rt.node, plant_rt.mapped)
    loop: PeriodicLoop
    faults: FaultBus | None
    link: Link
    timing: TimingConfig
    trace: Columns
    rt_report: dict[str, Any]
    discarded_before_ready: int
    cycle: Callable[[int, float], None]
    finish: Callable[[], dict[str, Any]]
    report: Callable[[], dict[str, Any]]
    period: float
    _poll_s = 0.0                            # how long to busy-poll for an answer (the native node)

    stopped_by: StopReason | None = None
    stop_detail = ""
    stopped_at: float | None = None          # time.monotonic(), the clock the host's nodes share
    run_started_at: float | None = None
    run_ended_at: float | None = None
    host_steal_s: float | None = None        # CPU the hypervisor took from the VM in the run

    def get_ready(self) -> None:
        """The OS's real-time settings, then drop unjudged what queued on the bus while the
        node started (an ECU already sending: a backlog its socket overflowed on is no loss)."""
        t = self.timing
        self.rt_report = realtime_setup("plant", t.plant, mlockall=t.mlockall,
                                        timer_slack_ns=t.timer_slack_ns, gc_freeze=t.gc_freeze,
                                        idle=t.idle)
        self._poll_s = poll_within_share(self._poll_s, self.period, self.rt_report)
        self.discarded_before_ready = self.link.discard_waiting()

    def timed_run(self) -> dict[str, Any]:
        if self.faults is not None:
            self.faults.start()                    # fault windows count from cycle 0
        self.run_started_at = time.monotonic()
        stolen = steal_s()
        self.loop.run(self.cycle)
        self.run_ended_at = time.monotonic()
        after = steal_s()
        self.host_steal_s = None if stolen is None or after is None else after - stolen
        if self.loop.stats.halted:
            self.stop(StopReason.HALTED, self.loop.stats.halted)
        return self.finish()

    def stop(self, why: StopReason = StopReason.SIGNAL, detail: str = "") -> None:
        """End the run (the first reason given is the one reported)."""
        if self.stopped_by is None:
            self.stopped_by, self.stop_detail = why, detail or why.value
            self.stopped_at = time.monotonic()
            log.info("plant stopping: %s", self.stop_detail)
        self.loop.stop()

    def save(self, out: Path) -> None:
        stats = self.loop.stats                 # the loop's own per-cycle figures beside the trace
        for name in ("lateness_us", "compute_us", "cpu_work_us", "cpu_wait_us"):
            self.trace.arrays[f"loop_{name}"] = getattr(stats, name)
        self.trace.save(out / "plant_trace.npz")
        report = self.report()
        write_json(out / "plant.json", report)
        if report.get("fmu"):                   # what repeats the run: file, hash, start values
            write_json(out / "fmu.json", report["fmu"])
