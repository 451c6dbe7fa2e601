"""What the rig puts into Rerun: the default blueprint, and `hil sim`'s recording.

The layout groups the signals as an engineer reads a suspension run: ride comfort, suspension
and tyre, control, timing and link. The nodes name their signals under these roots
(plant_rt.node.PlantNode.trace_signals, controller_rt.node.ControllerNode.trace_signals).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from suspension_hil.runtime.trace import APP_ID, TraceRecorder


def blueprint():
    import rerun.blueprint as rrb
    return rrb.Blueprint(rrb.Tabs(
        rrb.Vertical(rrb.TimeSeriesView(origin="/ride", name="Body acceleration"),
                     rrb.TimeSeriesView(origin="/road", name="Road"), name="Ride comfort"),
        rrb.Vertical(rrb.TimeSeriesView(origin="/suspension", name="Suspension travel"),
                     rrb.TimeSeriesView(origin="/tyre", name="Tyre deflection and load"),
                     name="Suspension and tyre"),
        rrb.Vertical(rrb.TimeSeriesView(origin="/force", name="Force"),
                     rrb.TimeSeriesView(origin="/control", name="Sliding variable, gain"),
                     rrb.TimeSeriesView(origin="/estimate", name="Kalman estimate vs truth"),
                     name="Control"),
        rrb.Vertical(rrb.TimeSeriesView(origin="/timing", name="Latency, lateness, compute"),
                     rrb.TimeSeriesView(origin="/link", name="Modes, misses, fail-safe"),
                     name="Timing and link")),
        rrb.TimePanel(timeline="sim_time"))


def write_blueprint(path: Path) -> Path:
    blueprint().save(APP_ID, str(path))
    return Path(path)


def sim_signals(trace) -> dict[str, dict[str, np.ndarray]]:
    """`hil sim`'s trace under the same entities and series as the rig's nodes."""
    c = trace.columns()
    return {
        "/ride": {"body_acc": c["y_body_acc"], "body_acc_measured": c["meas_body_acc"]},
        "/road": {"height": c["road"]},
        "/suspension": {"travel": c["x_susp_travel"], "travel_measured": c["meas_susp_travel"]},
        "/tyre": {"deflection": c["x_tyre_defl"], "load_ratio": c["tyre_load_ratio"]},
        "/force/plant": {"applied": c["force"]},
        "/force/controller": {"commanded": c["force_cmd"]},
        "/control": {"sigma": c["sigma"], "k_hat": c["k_hat"]},
        "/estimate/kalman": {"body_vel": c["xhat_body_vel"], "wheel_vel": c["xhat_wheel_vel"]},
        "/estimate/truth": {"body_vel": c["x_body_vel"], "wheel_vel": c["x_wheel_vel"]}}


def record_sim(trace, path: Path, recording_id: str) -> Path | None:
    """The whole lockstep trace as one recording with the default blueprint."""
    n = len(trace.t)
    rec = TraceRecorder.create(path, recording_id, sim_signals(trace), trace.t, None,
                               lambda: n, blueprint=blueprint())
    if rec is None:
        return None
    rec.close()
    return Path(path)
