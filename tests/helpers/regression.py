"""The seeded closed-loop regression: metrics of every law on a short ISO road, as readable JSON.

`python -m tests.helpers.regression > tests/data/closed_loop_regression.json` regenerates the file after a
deliberate change of behaviour; the test compares a fresh run against it.
"""
from __future__ import annotations

import sys

from controller_rt.controller import LAWS
from suspension_hil.sim.metrics import scenario_metrics
from suspension_hil.runtime.record import dumps_json
from suspension_hil.scenario import resolve
from suspension_hil.sim.lockstep import simulate

REGRESSION_SCENARIO = {"run": {"duration_s": 2.0, "seed": 42},
                       "plant": {"road": "iso8608:D", "speed_kmh": 60.0}}


def regression_metrics() -> dict:
    """Every law on the unilateral tyre (the default; ISO D lifts the wheel) and on the paper's
    linear one."""
    out: dict = {"metrics": {}, "metrics_linear_tyre": {}}
    for key, contact in (("metrics", "unilateral"), ("metrics_linear_tyre", "linear")):
        for law in LAWS:
            s = resolve({**REGRESSION_SCENARIO, "controller": {"law": law}},
                        {"plant": {"tyre_contact": contact}})
            out[key][law] = scenario_metrics(simulate(s), s)
    return {"scenario": REGRESSION_SCENARIO, **out}


if __name__ == "__main__":
    sys.stdout.write(dumps_json(regression_metrics()) + "\n")
