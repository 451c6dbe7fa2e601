"""What the host does to the machine the rig runs on, as far as the machine can tell.

In a VM the hypervisor may take a vCPU away (a CPU quota, other guests): Linux counts that
time as *steal* in /proc/stat. A quota is enforced per period (100 ms is the usual one), so a
VM that uses all its CPUs, as the idle pollers make it (`timing.idle = "poll"`), is stopped
near the end of each period: a rig's deadline misses then come at that period, at one phase
(`miss_period`). Seen here: all 52 miss episodes of a run 100 ms apart with the pollers, none
periodic and a quarter of the misses without them.
"""
from __future__ import annotations

import os
from typing import Any

import numpy as np

_TICK_S = 1.0 / os.sysconf("SC_CLK_TCK")
CANDIDATE_PERIODS_S = (0.05, 0.1, 0.2, 0.25, 0.5, 1.0)   # scheduler and quota periods


def steal_s(path: str = "/proc/stat") -> float | None:
    """Seconds of steal summed over the CPUs since boot (None where the kernel does not say)."""
    try:
        with open(path) as f:
            fields = f.readline().split()
        return int(fields[8]) * _TICK_S if fields[0] == "cpu" and len(fields) > 8 else None
    except (OSError, ValueError, IndexError):
        return None


def miss_period(miss: Any, rate_hz: float, min_episodes: int = 10,
                share: float = 0.5) -> dict[str, Any] | None:
    """The period among CANDIDATE_PERIODS_S at which the episodes of missed deadlines (runs of
    consecutive misses) begin within one cycle of one phase, if at least `share` of
    `min_episodes` or more do: {period_s, episodes, at_phase, phase_cycle}, else None. Episodes
    at one phase of 100 ms are at one phase of 50 ms as well, and part of them at one of 200
    ms: the longest period that holds nearly as many (3/4) as the best is the one. By chance
    alone, 3 cycles of a period of 50 or more hold 6 % of the episodes or fewer."""
    miss = np.asarray(miss) > 0
    starts = np.flatnonzero(miss & ~np.r_[False, miss[:-1]])
    if starts.size < min_episodes:
        return None
    held = []
    for period_s in CANDIDATE_PERIODS_S:
        n = int(round(period_s * rate_hz))
        if n < 50 or n > miss.size // 2:
            continue
        counts = np.bincount(starts % n, minlength=n)
        near = counts + np.roll(counts, 1) + np.roll(counts, -1)   # within one cycle
        phase = int(np.argmax(near))
        held.append((period_s, int(near[phase]), phase))
    best = max((at for _, at, _ in held), default=0)
    if best < share * starts.size:
        return None
    period_s, at, phase = [h for h in held if h[1] >= 0.75 * best][-1]
    return {"period_s": period_s, "episodes": int(starts.size), "at_phase": at,
            "phase_cycle": phase}
