"""What the link did to a run, in one word: clean, degraded by the faults the scenario injected,
disturbed by frames nobody injected, or compromised by a second sender.

From the receive counts of both nodes against the fault bus's injected counts: frames that
fail E2E (bad CRC, length, undecodable) beyond the corruptions injected, frames that are not
frames at all or not of the contract (garbage, foreign sources, unknown IDs, error and remote
frames), and losses the counter proves beyond the drops injected are a disturbance; frames
that pass E2E but do not fit one sender's sequence (duplicated, frozen, out of order, stale,
and what the monitor calls a second sender outright) beyond the faults injected that make
them are what a second sender on the ID produces.

A second sender fails the run: whatever it sent may have been accepted as the peer's. A
disturbance fails it when it could have touched control: at least as many unexplained bad
frames as a monitor's error budget (`link.monitor.max_errors`; fewer cannot invalidate a
message), and a run cut short, or a fail-safe or a degraded controller on a node where the error
budget (not a timeout) took a monitor's validity away (`invalid_by_errors`). Losses that only
the clock saw (a stalled sender, a receive timestamp that jumped), validity they took away
(`invalid_by_time`) and degradations by timeouts are the machine's timing, reported beside the
verdict, not held against the link.
"""
from __future__ import annotations

CLEAN, INJECTED, DISTURBED, COMPROMISED = (
    "clean", "degraded by injected faults", "disturbed by frames nobody injected",
    "compromised: second sender")

INTEGRITY = ("bad_crc", "bad_length", "undecodable", "bad_mac")
# with SecOC a duplicated, reordered or stale frame is `not_fresh`; another rig's is always foreign
SEQUENCE = ("duplicated", "frozen", "out_of_order", "stale", "second_sender", "not_fresh",
            "other_rig")
FOREIGN = ("unknown_id", "malformed", "error_frames", "remote_frames")
# injected kinds that explain each kind of anomaly
EXPLAINS = {"integrity": ("corrupt",), "sequence": ("duplicate", "reorder", "freeze_counter",
                                                    "stale"),
            "loss": ("drop", "burst")}


from typing import Any, Iterable

from suspension_hil.rig.outcome import Lifecycle, Link, LinkVerdict

Counts = dict[str, int]


def _injected(faults: dict[str, Any], kinds: Iterable[str]) -> int:
    return sum(sum((faults.get(k) or {}).values()) for k in kinds)


def _seen(link: Link) -> tuple[Counts, Counts]:
    """What both nodes' receivers counted, by kind of anomaly, and per node the validity the
    error budget (not a timeout) took away."""
    seen = {"integrity": 0, "sequence": 0, "loss": 0, "foreign": 0, "lost_by_time": 0,
            "invalid_by_time": 0, "other_rig": 0}
    by_errors = {"plant": 0, "controller": 0}
    for node, side in link.nodes().items():
        seen["foreign"] += sum(side.receiver.get(k, 0) for k in FOREIGN)
        seen["foreign"] += sum(side.transport.values())
        for counts in side.received.values():
            seen["integrity"] += counts.total(INTEGRITY)
            seen["sequence"] += counts.total(SEQUENCE)
            seen["other_rig"] += counts["other_rig"]
            seen["loss"] += counts["lost"] - counts["lost_by_time"]
            seen["lost_by_time"] += counts["lost_by_time"]
            seen["invalid_by_time"] += counts["invalid_by_time"]
            by_errors[node] += counts["invalid_by_errors"]
    return seen, by_errors


def _word(unexplained: Counts, faults: dict[str, Any]) -> str:
    if unexplained["sequence"]:
        return COMPROMISED
    if unexplained["integrity"] or unexplained["loss"] or unexplained["foreign"]:
        return DISTURBED
    if _injected(faults, ("drop", "burst", "duplicate", "reorder", "corrupt", "freeze_counter",
                          "stale", "delay")):
        return INJECTED
    return CLEAN


def _touched(lifecycle: Lifecycle | None, by_errors: Counts, complete: bool) -> list[str]:
    """What the link's errors could have done to control: a fail-safe or a degradation the
    error budget caused, or a run cut short."""
    touched = []
    if lifecycle is not None and lifecycle.plant.fail_safe_engaged and by_errors["plant"]:
        touched.append("the plant's fail-safe engaged")
    if lifecycle is not None and lifecycle.controller is not None \
            and lifecycle.controller.degraded_entered and by_errors["controller"]:
        touched.append("the controller degraded")
    if not complete:
        touched.append("the run did not complete")
    return touched


def link_verdict(link: Link | None, faults: dict[str, Any] | None, lifecycle: Lifecycle | None,
                 complete: bool, error_budget: int = 5, log: str | None = None) -> LinkVerdict:
    """The verdict of a run's link (None: no node reported); `log`: the CAN log's completeness,
    said beside it."""
    faults = faults or {}
    seen, by_errors = _seen(link or Link())
    unexplained = {kind: max(seen[kind] - _injected(faults, EXPLAINS[kind]), 0)
                   for kind in EXPLAINS}
    unexplained["foreign"] = seen["foreign"]
    unexplained["sequence"] = max(unexplained["sequence"], seen["other_rig"])
    verdict = _word(unexplained, faults)
    touched = _touched(lifecycle, by_errors, complete)
    bad = sum(unexplained.values())
    fails = verdict == COMPROMISED or (verdict == DISTURBED and bad >= error_budget and bool(touched))
    return LinkVerdict(verdict, seen, unexplained, touched,
                       (f"link {verdict}" + (f" and {', '.join(touched)}" if touched else ""))
                       if fails else None, log)
