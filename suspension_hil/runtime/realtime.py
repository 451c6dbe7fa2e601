"""What a real-time node asks of the OS, and a report of what it got.

Per node: SCHED_FIFO at its own priority, its own CPUs (plant and controller apart where there
are two or more), every page locked in memory (`mlockall`), the loop thread's timer slack at
its minimum (`prctl(PR_SET_TIMERSLACK)`: a sleep then wakes when asked, not up to 50 µs late),
the garbage collector frozen, and the GIL handed back to the loop within 100 µs. Each is asked for, and each refusal is reported with the
kernel's reason; nothing here raises, so a machine that grants none of it still runs the rig.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
import sys
from dataclasses import dataclass

from suspension_hil.config import require

_PR_SET_TIMERSLACK, _PR_GET_TIMERSLACK = 29, 30
_MCL_CURRENT, _MCL_FUTURE, _MCL_ONFAULT = 1, 2, 4


@dataclass(frozen=True)
class NodeRealtime:
    """One node's scheduling: SCHED_FIFO priority (0: normal scheduling) and CPUs (None: the
    rig's choice, nodes apart; an empty list: any CPU)."""

    rt_priority: int = 50
    cpus: tuple[int, ...] | None = None

    def __post_init__(self):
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


def _libc():
    return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)


def realtime_setup(node: str, rt: NodeRealtime, *, mlockall: bool = True,
                   timer_slack_ns: int = 1, gc_freeze: bool = True,
                   gil_switch_s: float = 1e-4) -> dict:
    """Ask for what `rt` and the flags want, for the calling thread; report what was granted.

    `gil_switch_s`: how long another thread of the node (its Rerun recorder) may hold the GIL
    while the loop waits for it (Python's default is 5 ms, five whole cycles)."""
    report: dict = {"node": node, "sched_fifo": False, "priority": 0,
                    "affinity": sorted(os.sched_getaffinity(0)), "mlockall": False,
                    "timer_slack_ns": None, "gc_frozen": False,
                    "gil_switch_interval_s": None, "notes": []}
    if gil_switch_s:
        sys.setswitchinterval(gil_switch_s)
        report["gil_switch_interval_s"] = sys.getswitchinterval()
    libc = _libc()
    if rt.rt_priority:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(rt.rt_priority))
            report.update(sched_fifo=True, priority=rt.rt_priority)
        except (OSError, AttributeError) as err:
            report["notes"].append(f"SCHED_FIFO {rt.rt_priority} refused: {err}")
    cpus = node_cpus(node, rt)
    if cpus:
        try:
            os.sched_setaffinity(0, cpus)
        except OSError as err:
            report["notes"].append(f"affinity {list(cpus)} refused: {err}")
    elif rt.cpus is None:
        report["notes"].append("one CPU: the nodes share it")
    report["affinity"] = sorted(os.sched_getaffinity(0))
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
    return report
