import os
import time

import pytest

from suspension_hil.scenario import resolve


@pytest.fixture
def scenario():
    """A scenario from plain overrides: scenario(road=..., law=..., duration=...)."""
    def make(road="iso8608:C", law="passive", duration=2.0, seed=1, plant=None, controller=None):
        return resolve({"run": {"duration_s": duration, "seed": seed},
                        "plant": {"road": road, **(plant or {})},
                        "controller": {"law": law, **(controller or {})}})
    return make


def _descendants(pid: int) -> list[tuple[int, str]]:
    """Processes below `pid`, from /proc (no psutil needed)."""
    parent = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = open(f"/proc/{entry}/stat").read()
                parent[int(entry)] = int(stat.rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                pass
    out, frontier = [], {pid}
    while frontier:
        children = {p for p, pp in parent.items() if pp in frontier}
        for p in children:
            try:
                cmd = open(f"/proc/{p}/cmdline", "rb").read().replace(b"\0", b" ").decode()
            except OSError:
                cmd = "?"
            out.append((p, cmd))
        frontier = children
    return out


@pytest.fixture(autouse=True)
def no_leaked_processes():
    """A test that leaves a node, a viewer or a browser running fails."""
    yield
    deadline = time.monotonic() + 10
    while (left := [p for p in _descendants(os.getpid()) if p[1].strip()]) \
            and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not left, f"processes left running: {left}"
