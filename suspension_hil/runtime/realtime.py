"""What a real-time node asks of the OS, and a report of what it got.

Per node: SCHED_FIFO at its own priority, its own CPUs (plant and controller apart where there
are two or more), every page locked in memory (`mlockall`), the loop thread's timer slack at
its minimum (`prctl(PR_SET_TIMERSLACK)`: a sleep then wakes when asked, not up to 50 µs late),
the garbage collector frozen, the GIL handed back to the loop within 100 µs, and the node's
CPUs kept out of idle (`idle`). Each is asked for, and each refusal is reported with the
kernel's reason; nothing here raises, so a machine that grants none of it still runs the rig.

Why `idle = "poll"`: a CPU with nothing to run halts, and waking a halted CPU is what made the
loop late here. In a VM the halted vCPU is descheduled by the hypervisor, and a 1 kHz SCHED_FIFO
sleep loop woke more than 1 ms late 13-34 times in 10 s (up to 8 ms). A SCHED_IDLE process
spinning on the node's CPU keeps the CPU from halting, yet yields to anything else at once; the
same loop then woke at most 0.2-0.75 ms late. The rt-tests way, a PM QoS request of
`/dev/cpu_dma_latency` = 0 (`idle = "shallow"`), left 4-5 wake-ups over 1 ms (up to 4 ms).
"""
from __future__ import annotations

import ctypes
import ctypes.util
import gc
import atexit
import os
import struct
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from suspension_hil.config import require

_PR_SET_TIMERSLACK, _PR_GET_TIMERSLACK = 29, 30
_MCL_CURRENT, _MCL_FUTURE, _MCL_ONFAULT = 1, 2, 4
IDLE_MODES = ("poll", "shallow", "os")   # how a node's CPUs idle between its cycles

# The idle poller: on one CPU at SCHED_IDLE, spinning while its node lives (the kernel kills
# it when its node dies; the parent check covers a node that died before it asked).
_POLLER = """
import ctypes, os, signal, sys
cpu, parent = int(sys.argv[1]), int(sys.argv[2])
ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL, 0, 0, 0)   # PR_SET_PDEATHSIG
os.sched_setaffinity(0, {cpu})
try:
    os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
except OSError:
    os.nice(19)
while os.getppid() == parent:
    for _ in range(20000):
        pass
"""


@dataclass(frozen=True)
class NodeRealtime:
    """One node's scheduling: SCHED_FIFO priority (0: normal scheduling) and CPUs (None: the
    rig's choice, nodes apart; an empty list: any CPU)."""

    rt_priority: int = 50
    cpus: tuple[int, ...] | None = None

    def __post_init__(self) -> None:
        require(isinstance(self.rt_priority, int) and 0 <= self.rt_priority <= 99,
                "rt_priority", self.rt_priority, "must be within 0..99 (0: no SCHED_FIFO)")
        for c in self.cpus or ():
            require(0 <= c < (os.cpu_count() or 1), "cpus", c, "no such CPU")


def node_cpus(node: str, rt: NodeRealtime) -> tuple[int, ...]:
    """The CPUs a node runs on: as configured, else the plant on the last CPU it may use and
    the controller on the one before (both on any CPU where there is only one)."""
    if rt.cpus is not None:
        return tuple(rt.cpus)
    allowed = sorted(os.sched_getaffinity(0))
    if len(allowed) < 2:
        return ()
    return (allowed[-1],) if node == "plant" else (allowed[-2],)


def _libc() -> ctypes.CDLL:
    return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)


def _keep_awake(mode: str, cpus: list[int], report: dict[str, Any]) -> None:
    """`idle` as asked: pollers on `cpus` (stopped at the node's exit), or a PM QoS request
    held open for the node's life, or nothing."""
    if mode == "poll":
        pollers = []
        for cpu in cpus:
            try:
                pollers.append(subprocess.Popen(
                    [sys.executable, "-I", "-S", "-c", _POLLER, str(cpu), str(os.getpid())],
                    stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                    stderr=subprocess.DEVNULL, close_fds=True))
            except OSError as err:
                report["notes"].append(f"idle poller on CPU {cpu} refused: {err}")
        atexit.register(_stop, pollers)
        report["idle"] = {"mode": "poll", "cpus": [cpus[i] for i in range(len(pollers))]}
    elif mode == "shallow":
        try:
            fd = os.open("/dev/cpu_dma_latency", os.O_WRONLY)   # held until the node exits
            os.write(fd, struct.pack("i", 0))
            report["idle"] = {"mode": "shallow", "cpu_dma_latency_us": 0}
        except OSError as err:
            report["notes"].append(f"cpu_dma_latency refused: {err}")
            report["idle"] = {"mode": "os"}
    else:
        report["idle"] = {"mode": "os"}


def _stop(pollers: list[subprocess.Popen[bytes]]) -> None:
    for p in pollers:
        p.kill()
        p.wait()


def realtime_setup(node: str, rt: NodeRealtime, *, mlockall: bool = True,
                   timer_slack_ns: int = 1, gc_freeze: bool = True,
                   gil_switch_s: float = 1e-4, idle: str = "poll") -> dict[str, Any]:
    """Ask for what `rt` and the flags want, for the calling thread; report what was granted.

    `gil_switch_s`: how long another thread of the node (its Rerun recorder) may hold the GIL
    while the loop waits for it (Python's default is 5 ms, five whole cycles). `idle`: one of
    IDLE_MODES, for the CPUs the node ends up on."""
    report: dict[str, Any] = {"node": node, "sched_fifo": False, "priority": 0,
                    "affinity": sorted(os.sched_getaffinity(0)), "mlockall": False,
                    "timer_slack_ns": None, "gc_frozen": False,
                    "gil_switch_interval_s": None, "idle": None, "notes": []}
    if gil_switch_s:
        sys.setswitchinterval(gil_switch_s)
        report["gil_switch_interval_s"] = sys.getswitchinterval()
    libc = _libc()
    cpus = node_cpus(node, rt)
    if cpus:
        try:
            os.sched_setaffinity(0, cpus)
        except OSError as err:
            report["notes"].append(f"affinity {list(cpus)} refused: {err}")
    elif rt.cpus is None:
        report["notes"].append("one CPU: the nodes share it")
    report["affinity"] = sorted(os.sched_getaffinity(0))
    _keep_awake(idle, report["affinity"], report)     # before mlockall: a lean fork
    if mlockall:
        # on fault: every page in use now and every page used later stays in memory, without
        # faulting in what is only reserved (a thread's malloc arena, 64 MiB each: prefaulting
        # those took a node to 2.8 GiB); the node preallocates and touches its records first
        if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE | _MCL_ONFAULT) == 0:
            report["mlockall"] = "on fault"
        elif libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) == 0:      # kernels before 4.4
            report["mlockall"] = True
        else:
            report["notes"].append(f"mlockall refused: {os.strerror(ctypes.get_errno())}")
    if timer_slack_ns:
        if libc.prctl(_PR_SET_TIMERSLACK, ctypes.c_ulong(timer_slack_ns), 0, 0, 0) != 0:
            report["notes"].append(f"timer slack refused: {os.strerror(ctypes.get_errno())}")
        report["timer_slack_ns"] = libc.prctl(_PR_GET_TIMERSLACK, 0, 0, 0, 0)
    if gc_freeze:
        gc.collect()
        gc.freeze()
        gc.disable()
        report["gc_frozen"] = True
    # SCHED_FIFO last: the setup above (a fork, a full collection: ~0.1 s here) is not paid
    # from the node's real-time share
    if rt.rt_priority:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(rt.rt_priority))
            report.update(sched_fifo=True, priority=rt.rt_priority)
        except (OSError, AttributeError) as err:
            report["notes"].append(f"SCHED_FIFO {rt.rt_priority} refused: {err}")
    report["rt_share"] = rt_share()
    return report


def _share(runtime_file: Path) -> float | None:
    """runtime / period of a `*rt_runtime_us` file and its `*rt_period_us` sibling; 1.0 for
    -1 (no limit); None where unreadable."""
    try:
        runtime = int(runtime_file.read_text())
        period = int(runtime_file.with_name(
            runtime_file.name.replace("runtime", "period")).read_text())
    except (OSError, ValueError):
        return None
    return 1.0 if runtime < 0 else runtime / max(period, 1)


def rt_share(proc_cgroup: Path = Path("/proc/self/cgroup"),
             cgroup_root: Path = Path("/sys/fs/cgroup"),
             kernel: Path = Path("/proc/sys/kernel/sched_rt_runtime_us")) -> float:
    """The share of a CPU's time this process's SCHED_FIFO threads may take before the kernel
    stops them until the period ends: the kernel's limit (95 % by default) and, on cgroup v1
    with real-time group scheduling, the process's cgroup's (a container's `cpu_rt_runtime`).
    Inside a container its own cgroup is the mount's root."""
    shares = [s for s in (_share(kernel),) if s is not None]
    try:
        lines = proc_cgroup.read_text().splitlines()
    except OSError:
        lines = []
    for line in lines:
        _, controllers, path = line.split(":", 2)
        if "cpu" not in controllers.split(","):
            continue
        for mount in (cgroup_root / "cpu", cgroup_root / controllers):
            own = mount / path.lstrip("/") / "cpu.rt_runtime_us"
            found = _share(own if own.is_file() else mount / "cpu.rt_runtime_us")
            if found is not None:
                shares.append(found)
                break
    return min(shares, default=1.0)


def poll_within_share(poll_s: float, period_s: float, report: dict[str, Any]) -> float:
    """A busy poll at SCHED_FIFO spends the node's real-time share; it keeps to half of it,
    so the work and a late frame's longer poll stay within. (A container given 0.4 s per s
    whose controller polled 0.3 ms of each 1 ms cycle ran out of it and stopped for 0.3 s.)"""
    if not report.get("sched_fifo") or poll_s <= 0:
        return poll_s
    cap = 0.5 * float(report.get("rt_share", 1.0)) * period_s
    if poll_s <= cap:
        return poll_s
    report["notes"].append(f"poll_us {poll_s * 1e6:.0f} capped to {cap * 1e6:.0f}: half the "
                           f"real-time share ({report['rt_share']:.0%} of each CPU)")
    return cap
