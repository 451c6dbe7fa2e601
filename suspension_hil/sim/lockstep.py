"""Offline lockstep simulation: plant and controller stepped in turn, no bus, no clock.

Deterministic for a scenario (seeded road and noise) and as fast as the machine allows. The
command computed from y[k] acts from cycle k+1, as it will over the bus. `simulate_objects`
steps the very objects the real-time nodes run; `simulate` runs the same arithmetic compiled
(sim.batch, a batch of one) wherever it can, and the objects elsewhere (plugin laws).

Both step the same functions (suspension_hil.kernel): `simulate_objects` one call per node
and cycle from Python, as the real-time nodes do; the batch of one, the whole run in one
compiled loop. Either gives the same bits. `hil sim` of one short run runs the kernel's source
as Python instead (kernel.for_run: loading numba would cost more than the run), and that too
gives the same bits.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from controller_rt.controller import build_controller
from plant_rt.plant import Plant
from suspension_hil.scenario import Scenario
from suspension_hil.signals import SIM_SOURCES, law_columns, rerun_signals
from suspension_hil.sim.trace import Trace


def simulate(s: Scenario) -> Trace:
    """The lockstep run; with `run.offline_link`, through the rig's link (sim.linked)."""
    if s.run.offline_link:
        from suspension_hil.sim.linked import simulate_linked
        return simulate_linked(s)
    from suspension_hil.sim import batch
    if batch.batchable(s):
        return batch.simulate_one(s)
    return simulate_objects(s)


def simulate_objects(s: Scenario) -> Trace:
    """The lockstep run of the plant's and the controller's own objects (no link)."""
    n = s.steps
    plant = Plant(s.plant, s.run.seed, n)
    ctrl = build_controller(s.controller)
    # Appending to lists and stacking once is cheaper than writing rows into arrays.
    samples, steps, law = [], [], []
    names = getattr(ctrl.law, "signal_names", ())
    command = 0.0
    for _ in range(n):
        sample = plant.cycle(command)
        step = ctrl.step(sample.measured, sample.preview, sample.speed)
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
