"""The nodes' lives as part of a run's outcome: when and why each stopped, and whether that was
before the plant's scheduled end.

A node's report says why it stopped (`stopped_by`), when (`stopped_at`, time.monotonic(), which
every process of the host shares) and, for the plant, when its run began and ended. A run in
which the plant stopped before its last cycle, or the controller stopped while the plant still
ran, fails with that named, whatever the link says: a controller stopped by two forged
PlantStatus frames leaves the plant in fail-safe for the rest of the run with a link that looks
clean. The launcher's own stops (an interrupt, a node that failed, a hang) are failures of
their own and come first.
"""
from __future__ import annotations

from typing import Any

Report = dict[str, Any]


def lives(plant: Report | None, controller: Report | None) -> Report:
    """What metrics.json says of each node's life: why it stopped, and when in seconds from the
    plant's first cycle (None where a node did not say), with the frames a start or a stop
    was acted on."""
    start = (plant or {}).get("run_started_at")

    def since_start(t: float | None) -> float | None:
        return None if t is None or start is None else t - start
    out: Report = {}
    if plant is not None:
        out["plant"] = {"stopped_by": plant.get("stopped_by"),
                        "stop_detail": plant.get("stop_detail"),
                        "cycles": plant.get("cycles"), "steps_planned": plant.get("steps_planned"),
                        "run_ended_s": since_start(plant.get("run_ended_at")),
                        "start_signal": plant.get("start_signal")}
    if controller is not None:
        out["controller"] = {"stopped_by": controller.get("stopped_by"),
                             "stop_detail": controller.get("stop_detail"),
                             "stopped_s": since_start(controller.get("stopped_at")),
                             "stop_request": controller.get("stop_request")}
    return out


def early_stop(plant: Report | None, controller: Report | None, rate_hz: float) -> str | None:
    """The failure of a node that stopped before the plant's scheduled end, or None."""
    if plant is None:
        return None                        # no report: the node's exit code says why
    cycles, steps = plant.get("cycles", 0), plant.get("steps_planned", 0)
    if cycles < steps:
        return (f"the plant stopped at cycle {cycles} of {steps} "
                f"({plant.get('stop_detail') or plant.get('stopped_by')})")
    ended, started = plant.get("run_ended_at"), plant.get("run_started_at")
    stopped = (controller or {}).get("stopped_at")
    if controller is None or ended is None or started is None or stopped is None \
            or stopped >= ended:
        return None
    at = max(int((stopped - started) * rate_hz), 0)
    frames = controller.get("stop_request") or []
    carried = (f"; it acted on {len(frames)} PlantStatus frames "
               f"({', '.join(f['id'] + '#' + f['data'] for f in frames)})" if frames else "")
    return (f"the controller stopped at plant cycle {at} of {steps}, {ended - stopped:.2f} s "
            f"before the plant's run ended ({controller.get('stop_detail')}){carried}")
