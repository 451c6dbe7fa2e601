"""The one list of names: states, outputs, trace columns, Rerun entities and the Rerun layout.

Traces (the nodes' `*_trace.npz`, `hil sim`'s and the rig's merged `traces.npz`), reports and
Rerun all take their names from here, so a signal is named once. `RERUN` says, per trace source,
which column each Rerun series shows; `rerun_signals` picks the ones a trace has, and
`blueprint` lays the same entities out in four tabs.
"""
from __future__ import annotations

from typing import Any, Iterable, Mapping

STATES = ("susp_travel", "body_vel", "tyre_defl", "wheel_vel")   # x, as vehicle.model orders it
OUTPUTS = ("body_acc", "susp_travel", "tyre_defl")               # y, as the sensors measure it

STATE_COLUMNS = tuple(f"x_{s}" for s in STATES)          # true state
ESTIMATE_COLUMNS = tuple(f"xhat_{s}" for s in STATES)    # Kalman estimate x[k|k]
TRUE_OUTPUT_COLUMNS = tuple(f"y_{o}" for o in OUTPUTS)    # true outputs
MEASURED_COLUMNS = tuple(f"meas_{o}" for o in OUTPUTS)    # what the ADCs read

# Per trace source: Rerun entity -> {series name: trace column}. A source sends the series whose
# column it has; `hil sim` has the columns of both nodes' physics and control.
RERUN: dict[str, dict[str, dict[str, str]]] = {
    "plant": {
        "/ride": {"body_acc": "y_body_acc", "body_acc_measured": "meas_body_acc"},
        "/road": {"height": "road"},
        "/suspension": {"travel": "x_susp_travel", "travel_measured": "meas_susp_travel"},
        "/tyre": {"deflection": "x_tyre_defl", "load_ratio": "tyre_load_ratio"},
        "/force/plant": {"applied": "force", "command_used": "force_used"},
        "/estimate/truth": {"body_vel": "x_body_vel", "wheel_vel": "x_wheel_vel"},
        "/timing/plant": {"latency_us": "latency_us", "lateness_us": "lateness_us",
                          "compute_us": "compute_us", "cpu_work_us": "cpu_work_us",
                          "command_interval_us": "command_interval_us"},
        "/link/plant": {"mode": "mode", "fail_safe": "fail_safe",
                        "deadline_miss": "deadline_miss"},
    },
    "controller": {
        "/estimate/kalman": {"body_vel": "xhat_body_vel", "wheel_vel": "xhat_wheel_vel",
                             "susp_travel": "xhat_susp_travel", "tyre_defl": "xhat_tyre_defl"},
        "/control": {"sigma": "sigma", "k_hat": "k_hat"},
        "/force/controller": {"commanded": "force_cmd"},
        "/timing/controller": {"compute_us": "compute_us", "cpu_work_us": "cpu_work_us",
                               "sensor_interval_us": "sensor_interval_us"},
        "/link/controller": {"mode": "mode"},
    },
}
# the keys of sim.metrics.physical_metrics, in its order: what [[checks]] can name
METRIC_NAMES = ("body_acc_rms", "body_acc_peak", "body_acc_wk_rms", "susp_travel_max",
                "susp_travel_rms", "tyre_load_ratio_rms", "tyre_load_ratio_max",
                "tyre_unloading_max", "tyre_liftoff_fraction", "tyre_liftoff_events",
                "tyre_liftoff_time_s", "tyre_liftoff_longest_s", "tyre_liftoff_events_per_km",
                "tyre_liftoff_s_per_km", "force_rms", "force_peak",
                "kf_rmse_body_vel")
SIM_SOURCES = ("plant", "controller")
# the roots of the layout's views; every entity above sits under one of them
VIEWS = (("Ride comfort", (("/ride", "Body acceleration"), ("/road", "Road"))),
         ("Suspension and tyre", (("/suspension", "Suspension travel"),
                                  ("/tyre", "Tyre deflection and load"))),
         ("Control", (("/force", "Force"), ("/control", "Sliding variable, gain"),
                      ("/estimate", "Kalman estimate vs truth"))),
         ("Timing and link", (("/timing", "Latency, lateness, compute"),
                              ("/link", "Modes, misses, fail-safe"))))


LAW_PREFIX = "law_"          # a plugin law's own named signals: trace columns law_<name>
LAW_ENTITY = "/control/law"  # and their Rerun entity


def law_columns(names: Iterable[str]) -> tuple[str, ...]:
    return tuple(LAW_PREFIX + name for name in names)


def rerun_signals(columns: Mapping[str, Any], *sources: str,
                  skip: tuple[str, ...] = ()) -> dict[str, dict[str, Any]]:
    """Entity -> {series -> array} for the RERUN entries of `sources` whose column is in
    `columns` (entities listed in `skip` are left out), and a law's own signals (law_*)."""
    out: dict[str, dict[str, Any]] = {}
    for source in sources:
        for entity, series in RERUN[source].items():
            if entity in skip:
                continue
            have = {name: columns[col] for name, col in series.items() if col in columns}
            if have:
                out[entity] = have
    law = {c.removeprefix(LAW_PREFIX): columns[c] for c in columns if c.startswith(LAW_PREFIX)}
    if law and "controller" in sources and LAW_ENTITY not in skip:
        out[LAW_ENTITY] = law
    return out


def blueprint() -> Any:
    """Rerun's default layout of a run: the VIEWS as tabs of time-series views."""
    import rerun.blueprint as rrb
    tabs = [rrb.Vertical(*(rrb.TimeSeriesView(origin=origin, name=name) for origin, name in views),
                         name=tab) for tab, views in VIEWS]
    return rrb.Blueprint(rrb.Tabs(*tabs), rrb.TimePanel(timeline="sim_time"))
