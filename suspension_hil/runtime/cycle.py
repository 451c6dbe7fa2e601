"""The periodic loop of a node: absolute deadlines, sleep-then-spin, overrun policy, statistics.

Deadlines are absolute (`due += period`, as python-can's broadcast manager does), so timing
errors never accumulate. Waiting is done by a callable the node gives (`wait(timeout_s)`, e.g.
receiving from the bus until then, so frames are handled the moment they arrive), then a short
spin for the last `spin_s`. A cycle whose work ends past the next due time is an overrun:
`catch_up` runs the cycles it is behind back to back (up to `catch_up_max`, skipping the rest),
so simulated time stays on the wall clock and a receiver sees the sender catch up; `skip` drops
them and realigns to the grid. After `halt_after` overruns in a row (0 = never) the loop stops
and says why.

Statistics go into preallocated arrays (no allocation in the loop): wake-up lateness (start of
the cycle after its due time) and compute time, in µs, and the loop thread's CPU time per cycle
(`time.thread_time`): in the work, in the wait before it (receiving frames) and in the spin,
summarised as percentiles at the end. The CPU clock is a system call (1.7-3 µs on the VMs
here, against 0.07 µs for perf_counter, and three a cycle), so it is read on every
`cpu_sample_every`-th cycle (and at the end of the one before, for the wait); the other
cycles' CPU figures are NaN, and the percentiles are those of the sampled cycles.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from suspension_hil.config import finite, require
from suspension_hil.runtime.realtime import IDLE_MODES, NodeRealtime

OVERRUN_POLICIES = ("skip", "catch_up")


@dataclass(frozen=True)
class TimingConfig:
    spin_us: float = 50.0             # busy-wait this long before each due time
    poll_us: float = 300.0            # busy-poll the bus this long where a frame is due
    overrun: str = "catch_up"         # catch_up | skip
    catch_up_max: int = 50            # catch_up: at most this many cycles behind, skip the rest
    halt_after: int = 0               # overruns in a row that stop the node; 0: never
    gc_freeze: bool = True            # freeze the heap and disable the collector in the loop
    deadline_fraction: float = 0.8    # controller: answer within this share of the period
    mlockall: bool = True             # lock every page in memory (no page fault in the loop)
    timer_slack_ns: int = 1           # the loop thread's timer slack (Linux default 50 000)
    idle: str = "poll"                # the node's CPUs between cycles: poll | shallow | os
    cpu_sample_every: int = 10        # read the thread CPU clock (a system call) every Nth cycle
    plant: NodeRealtime = field(default_factory=lambda: NodeRealtime(rt_priority=50))
    controller: NodeRealtime = field(default_factory=lambda: NodeRealtime(rt_priority=49))

    def __post_init__(self) -> None:
        finite("spin_us", self.spin_us, nonneg=True)
        finite("poll_us", self.poll_us, nonneg=True)
        require(self.overrun in OVERRUN_POLICIES, "overrun", self.overrun,
                f"must be one of {OVERRUN_POLICIES}")
        require(self.halt_after >= 0, "halt_after", self.halt_after, "must be >= 0")
        require(self.catch_up_max >= 1, "catch_up_max", self.catch_up_max, "must be >= 1")
        require(self.timer_slack_ns >= 0, "timer_slack_ns", self.timer_slack_ns,
                "must be >= 0 (0: leave it)")
        require(self.idle in IDLE_MODES, "idle", self.idle, f"must be one of {IDLE_MODES}")
        require(isinstance(self.cpu_sample_every, int) and self.cpu_sample_every >= 1,
                "cpu_sample_every", self.cpu_sample_every, "must be an integer >= 1 (1: every cycle)")
        finite("deadline_fraction", self.deadline_fraction, positive=True)
        require(self.deadline_fraction <= 1, "deadline_fraction", self.deadline_fraction,
                "must be at most 1")


def sampled_us(samples: Any) -> dict[str, float]:
    """Mean and percentiles_us of the sampled entries (the finite ones) of a per-cycle CPU
    figure, with how many cycles those were."""
    samples = np.asarray(samples, float)
    kept = samples[np.isfinite(samples)]
    return {"mean": float(kept.mean()) if kept.size else float("nan"), **percentiles_us(kept),
            "cycles": int(samples.size)}


def percentiles_us(samples: Any) -> dict[str, float]:
    """n, p50, p99, p99.9 and max of a sequence of µs figures (NaN when empty)."""
    samples = np.asarray(samples, float)
    if samples.size == 0:
        return {"n": 0, "p50": float("nan"), "p99": float("nan"), "p99.9": float("nan"),
                "max": float("nan")}
    p50, p99, p999 = np.percentile(samples, [50, 99, 99.9])
    return {"n": int(samples.size), "p50": float(p50), "p99": float(p99),
            "p99.9": float(p999), "max": float(samples.max())}


@dataclass
class LoopStats:
    capacity: int
    lateness_us: np.ndarray = field(init=False)
    compute_us: np.ndarray = field(init=False)
    cpu_work_us: np.ndarray = field(init=False)     # thread CPU time in work(k)
    cpu_wait_us: np.ndarray = field(init=False)     # ... waiting (receiving) before it
    cpu_spin_us: np.ndarray = field(init=False)     # ... in the deliberate spin
    cycles: int = 0
    overruns: int = 0
    skipped: int = 0
    halted: str = ""

    def __post_init__(self) -> None:
        for name in ("lateness_us", "compute_us", "cpu_work_us", "cpu_wait_us", "cpu_spin_us"):
            setattr(self, name, np.full(self.capacity, 0.0))    # touched now, not in the loop

    def summary(self) -> dict[str, Any]:
        n = min(self.cycles, self.capacity)
        cpu = {name: sampled_us(a[:n]) for name, a in (("work", self.cpu_work_us),
                                                      ("wait", self.cpu_wait_us),
                                                      ("spin", self.cpu_spin_us))}
        return {"cycles": self.cycles, "overruns": self.overruns, "skipped_cycles": self.skipped,
                "halted": self.halted, "lateness_us": percentiles_us(self.lateness_us[:n]),
                "compute_us": percentiles_us(self.compute_us[:n]), "cpu_us": cpu}


class PeriodicLoop:
    """Runs `work(k, due_s)` once per period for `cycles` cycles or until `stop()`."""

    def __init__(self, period_s: float, config: TimingConfig, cycles: int,
                 wait: Callable[[float], object] | None = None,
                 clock: Callable[[], float] = time.perf_counter):
        require(period_s > 0, "period_s", period_s, "must be positive")
        self.period, self.config, self.cycles = period_s, config, cycles
        self.spin = config.spin_us * 1e-6
        self.wait = wait or time.sleep
        self.clock = clock
        self.stats = LoopStats(cycles)
        self.next_due = float("inf")      # the due time the loop waits for (others may read it)
        self._running = False

    def stop(self) -> None:
        self._running = False

    def run(self, work: Callable[[int, float], None]) -> LoopStats:
        clock, period, stats, cpu = self.clock, self.period, self.stats, time.thread_time
        every = self.config.cpu_sample_every
        due = clock() + period
        k, in_a_row = 0, 0
        self._running = True
        cpu_end = cpu()
        while self._running and k < self.cycles:
            self.next_due = due
            remaining = due - clock() - self.spin
            while remaining > 0 and self._running:
                self.wait(remaining)
                remaining = due - clock() - self.spin
            sampled = k % every == 0
            if sampled:
                cpu_spin = cpu()
            while clock() < due:
                pass
            if sampled:
                cpu_start = cpu()
            start = clock()
            work(k, due)
            end = clock()
            if sampled or (k + 1) % every == 0:    # the next cycle's wait counts from here
                cpu_end_prev, cpu_end = cpu_end, cpu()
            if k < stats.capacity:
                stats.lateness_us[k] = (start - due) * 1e6
                stats.compute_us[k] = (end - start) * 1e6
                if sampled:
                    stats.cpu_work_us[k] = (cpu_end - cpu_start) * 1e6
                    stats.cpu_wait_us[k] = (cpu_spin - cpu_end_prev) * 1e6
                    stats.cpu_spin_us[k] = (cpu_start - cpu_spin) * 1e6
                else:
                    stats.cpu_work_us[k] = stats.cpu_wait_us[k] = stats.cpu_spin_us[k] = math.nan
            stats.cycles = k + 1
            k += 1
            due += period
            if end > due:
                stats.overruns += 1
                in_a_row += 1
                if self.config.halt_after and in_a_row >= self.config.halt_after:
                    stats.halted = f"{in_a_row} overruns in a row"
                    break
                behind = int((end - due) // period) + 1
                keep = 0 if self.config.overrun == "skip" else self.config.catch_up_max
                if behind > keep:
                    stats.skipped += behind - keep
                    due += (behind - keep) * period
            else:
                in_a_row = 0
        self._running = False
        return stats
