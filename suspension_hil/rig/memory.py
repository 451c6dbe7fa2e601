"""The nodes' memory over a run, sampled by the launcher from /proc, so that a run can show that
it does not grow (the soak's question): resident set size every `every_s` seconds per node,
while the nodes' loops run (the launcher stops sampling once the plant says it stopped: writing
the traces afterwards is not growth), saved as `memory.csv` beside the summary."""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np


def rss_kib(pid: int) -> int | None:
    """VmRSS of a process in KiB, None once it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        return None
    return None


class MemorySampler:
    def __init__(self, pids: dict[str, int], every_s: float = 1.0):
        self.pids, self.every_s = pids, every_s
        self.samples: dict[str, list[tuple[float, int]]] = {name: [] for name in pids}
        self._t0 = time.monotonic()
        self._next = self._t0

    def poll(self) -> None:
        now = time.monotonic()
        if now < self._next:
            return
        self._next = now + self.every_s
        for name, pid in self.pids.items():
            rss = rss_kib(pid)
            if rss is not None:
                self.samples[name].append((round(now - self._t0, 1), rss))

    def write_csv(self, path: Path) -> Path:
        from suspension_hil.runtime.record import write_text
        rows = [f"{node},{t:.1f},{rss}" for node, samples in self.samples.items()
                for t, rss in samples]
        return write_text(path, "\n".join(["node,t_s,rss_kib", *rows]) + "\n")

    def summary(self, settle_s: float = 5.0, running_since: float | None = None) -> dict:
        """Per node: RSS at the first sample after `settle_s` (start-up done), at the last
        one, the largest, and the growth between, in MiB and MiB per hour; and the slope of a
        least-squares line through the steady samples (MiB per hour), which one late sample
        cannot move much. `running_since` (time.monotonic) is when the loops began (the first
        frame on the bus): start-up (a long run's records are allocated then) is not growth, so
        the steady samples begin `settle_s` after it."""
        out = {}
        start = settle_s + (running_since - self._t0 if running_since is not None else 0.0)
        for name, samples in self.samples.items():
            steady = [s for s in samples if s[0] >= start] or samples
            if not steady:
                out[name] = None
                continue
            (t0, first), (t1, last) = steady[0], steady[-1]
            growth = (last - first) / 1024
            out[name] = {"samples": len(samples), "first_mib": first / 1024,
                         "last_mib": last / 1024, "max_mib": max(r for _, r in samples) / 1024,
                         "growth_mib": growth,
                         "growth_mib_per_h": growth * 3600 / (t1 - t0) if t1 > t0 else None,
                         "slope_mib_per_h": _slope_per_h(steady),
                         "every_s": self.every_s}
        return out


def _slope_per_h(samples: list[tuple[float, int]]) -> float | None:
    if len(samples) < 3:
        return None
    t = np.array([s[0] for s in samples])
    rss_mib = np.array([s[1] for s in samples]) / 1024
    return float(np.polyfit(t, rss_mib, 1)[0] * 3600)
