"""Offline lockstep simulation: plant and controller stepped in turn, no bus, no clock.

Deterministic for a scenario (seeded road and noise) and as fast as the machine allows. The
command computed from y[k] acts from cycle k+1, as it will over the bus.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from controller_rt.controller import build_controller
from plant_rt.plant import Plant
from suspension_hil.scenario import Scenario
from suspension_hil.signals import (ESTIMATE_COLUMNS, MEASURED_COLUMNS, SIM_SOURCES,
                                    STATE_COLUMNS, TRUE_OUTPUT_COLUMNS, law_columns,
                                    rerun_signals)


@dataclass
class Trace:
    """Per-step signals of one run, SI units; `t` in s."""

    t: np.ndarray
    road: np.ndarray          # zr, m
    x: np.ndarray             # true state (N, 4)
    y_true: np.ndarray        # true outputs (N, 3): body acc, travel, tyre defl
    y_meas: np.ndarray        # what the sensors read (N, 3)
    x_hat: np.ndarray         # Kalman estimate x[k|k] (N, 4)
    force_cmd: np.ndarray     # command computed from y[k], N (acts from k+1)
    force: np.ndarray         # force applied during step k, N
    sigma: np.ndarray         # sliding variable (NaN for laws without)
    k_hat: np.ndarray         # adaptive gain (NaN for laws without)
    tyre_load_ratio: np.ndarray   # signed dF / F_static (vehicle.model.tyre_load_ratio)
    law: dict = field(default_factory=dict)   # a plugin law's own signals: column -> array

    def columns(self) -> dict[str, np.ndarray]:
        """Flat named columns (suspension_hil.signals) for the run folder's trace file."""
        cols = {"t": self.t, "road": self.road, "force_cmd": self.force_cmd,
                "force": self.force, "sigma": self.sigma, "k_hat": self.k_hat,
                "tyre_load_ratio": self.tyre_load_ratio, **self.law}
        for names, block in ((STATE_COLUMNS, self.x), (ESTIMATE_COLUMNS, self.x_hat),
                             (TRUE_OUTPUT_COLUMNS, self.y_true), (MEASURED_COLUMNS, self.y_meas)):
            cols.update({name: block[:, i] for i, name in enumerate(names)})
        return cols


def simulate(s: Scenario) -> Trace:
    """The lockstep run; with `run.offline_link`, through the rig's link (sim.linked)."""
    if s.run.offline_link:
        from suspension_hil.sim.linked import simulate_linked
        return simulate_linked(s)
    n = s.steps
    plant = Plant(s.plant, s.run.seed, n)
    ctrl = build_controller(s.controller)
    # Appending to lists and stacking once is cheaper than writing rows into arrays.
    samples, steps, law = [], [], []
    names = getattr(ctrl.law, "signal_names", ())
    command = 0.0
    for _ in range(n):
        sample = plant.cycle(command)
        step = ctrl.step(sample.measured)
        command = step.force
        samples.append(sample)
        steps.append(step)
        if names:
            law.append(ctrl.law.signal_values())
    t = np.arange(n) / s.plant.rate_hz
    law_cols = dict(zip(law_columns(names), np.array(law, float).reshape(n, len(names)).T))

    def column(rows, field: str) -> np.ndarray:
        return np.array([getattr(r, field) for r in rows], float)
    return Trace(t, plant.road[:n], column(samples, "state"), column(samples, "y_true"),
                 column(samples, "measured"), column(steps, "estimate"), column(steps, "force"),
                 column(samples, "force"), column(steps, "sigma"), column(steps, "k_hat"),
                 column(samples, "tyre_load_ratio"), law_cols)


def record(trace: Trace, path: Path, recording_id: str) -> Path | None:
    """The whole lockstep trace as one Rerun recording with the default blueprint."""
    from suspension_hil.runtime.trace import TraceRecorder
    from suspension_hil.signals import blueprint
    n = len(trace.t)
    signals = rerun_signals(trace.columns(), *SIM_SOURCES)
    rec = TraceRecorder.create(path, recording_id, signals, trace.t, None, lambda: n,
                               blueprint=blueprint())
    if rec is None:
        return None
    rec.close()
    return Path(path)
