import os
import signal
import time

import pytest
from hypothesis import settings

from suspension_hil.scenario import resolve

# No test asserts a time: hypothesis's 200 ms deadline failed a property test whose first
# example loaded the compiled kernel (0.4 s here, more on a cold cache)
settings.register_profile("no-deadline", deadline=None)
settings.load_profile("no-deadline")

TIERS = ("unit", "rig", "vm", "browser", "container")
TRANSPORTS = ("virtual", "udp_multicast", "hil_udp", "socketcan")


def pytest_addoption(parser):
    parser.addoption("--transports", default="virtual,udp_multicast,hil_udp",
                     help="comma-separated transports the contract suite (tests/test_transport.py) "
                          f"runs on, of {', '.join(TRANSPORTS)}; default virtual,udp_multicast,hil_udp "
                          "(socketcan runs inside the vcan VM)")


def pytest_configure(config):
    # A shell without job control starts a background job with SIGINT and SIGQUIT ignored, and
    # every process the tests start would inherit that: the tests that stop a child with SIGINT
    # (python-can's logger, hil rig) need it to be the default, whoever started pytest.
    for sig in (signal.SIGINT, signal.SIGQUIT):
        if signal.getsignal(sig) is signal.SIG_IGN:
            signal.signal(sig, signal.default_int_handler if sig == signal.SIGINT
                          else signal.SIG_DFL)
    chosen = [t.strip() for t in config.getoption("transports").split(",") if t.strip()]
    unknown = [t for t in chosen if t not in TRANSPORTS]
    if unknown or not chosen:
        raise pytest.UsageError(f"--transports {config.getoption('transports')!r}: "
                                f"choose from {', '.join(TRANSPORTS)}")
    config.option.transports = chosen


def pytest_report_header(config):
    return f"transport contract suite on: {', '.join(config.getoption('transports'))}"


def pytest_collection_modifyitems(config, items):
    """Every test in exactly one tier, so `-m unit` and friends select what they say."""
    wrong = [f"{item.nodeid}: {tiers or 'none'}" for item in items
             if len(tiers := [m.name for m in item.iter_markers() if m.name in TIERS]) != 1]
    if wrong:
        raise pytest.UsageError("tests need exactly one tier marker "
                                f"({', '.join(TIERS)}):\n" + "\n".join(wrong))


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
    """A test that leaves a node, a viewer or a browser running fails. multiprocessing's
    resource tracker (started once by a Dask worker's spawn) lives as long as pytest does, by
    design, and is not counted."""
    yield
    deadline = time.monotonic() + 10
    while (left := [p for p in _descendants(os.getpid())
                    if p[1].strip() and "multiprocessing.resource_tracker" not in p[1]]) \
            and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not left, f"processes left running: {left}"
