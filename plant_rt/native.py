"""The native quarter car behind `FmuModel`'s interface, its variables named as in the FMU that
`hil export-fmu` writes (suspension_hil.fmu.native describes them). A mapping so puts the
native plant on any DBC, and the same mapping runs unchanged with the exported FMU, or with a
user's FMU that has those names.
"""
from __future__ import annotations

import time
from typing import Any

import numpy as np

from plant_rt.quarter_car import QuarterCar
from suspension_hil.config import ConfigError
from suspension_hil.fmu.native import NATIVE, native_description
from suspension_hil.vehicle.model import QuarterCarParams


class NativeModel:
    """One native quarter car stepped like an FMU (FmuModel's read and advance): `values_in`
    set by the caller, `read` the outputs with them into `values_out`, `advance` to
    t + step_size (the exact zero-order hold of plant_rt.quarter_car)."""

    OUTPUTS = ("body_acc", "susp_travel", "tyre_defl", "x1", "x2", "x3", "x4")

    def __init__(self, params: QuarterCarParams, inputs: tuple[str, ...],
                 outputs: tuple[str, ...], start: dict[str, float] | None = None,
                 step_size: float = 1e-3, steps: int = 0, field: str = "fmu.path",
                 contact: str = "linear") -> None:
        from dataclasses import fields, replace

        names = {v.name: v for v in native_description().modelVariables}
        for name in (*inputs, *outputs, *(start or {})):
            if name not in names:
                raise ConfigError(field, NATIVE, f"has no variable {name!r} (no FMU given; its "
                                                 f"variables: {', '.join(names)})")
        start = dict(start or {})
        if "tyre_unilateral" in start:
            contact = "unilateral" if start.pop("tyre_unilateral") else "linear"
        settable = {f.name for f in fields(params)}
        odd = sorted(set(start) - settable)
        if odd:
            raise ConfigError(f"fmu.start.{odd[0]}", start[odd[0]],
                              f"{NATIVE} takes start values for {', '.join(sorted(settable))}"
                              f" and tyre_unilateral")
        self.params = replace(params, **{k: float(v) for k, v in start.items()})
        self.car = QuarterCar(self.params, step_size, contact)
        self._in = tuple(("force", "road_velocity").index(n) for n in inputs)
        self._out = tuple(self.OUTPUTS.index(n) for n in outputs)
        self.inputs, self.outputs = tuple(inputs), tuple(outputs)
        self.values_in = [0.0] * max(len(inputs), 1)
        self.values_out = [0.0] * max(len(outputs), 1)
        self.step_size = step_size
        self.cost_us = np.zeros(max(steps, 1))
        self.cycles = 0
        self.read()

    def _uw(self) -> tuple[float, float]:
        u = [0.0, 0.0]
        for i, role in enumerate(self._in):
            u[role] = self.values_in[i]
        return u[0], u[1]

    def read(self) -> None:
        force, _w = self._uw()
        all_out = (*self.car.outputs(force), *self.car.x)
        out = self.values_out
        for i, role in enumerate(self._out):
            out[i] = all_out[role]

    def advance(self) -> None:
        """To t + step_size on the inputs set; `values_out` stay those `read` gave (as
        FmuModel.advance; the cost, wall µs, is the step's)."""
        began = time.perf_counter()
        force, w = self._uw()
        self.car.step(force, w)
        if self.cycles < self.cost_us.size:
            self.cost_us[self.cycles] = (time.perf_counter() - began) * 1e6
        self.cycles += 1

    def report(self) -> dict[str, Any]:
        from suspension_hil.runtime.cycle import percentiles_us
        cost = self.cost_us[:min(self.cycles, self.cost_us.size)]
        return {"model": NATIVE, "params": dict(self.params.__dict__),
                "tyre_unilateral": self.car.contact[3], "inputs": list(self.inputs),
                "outputs": list(self.outputs), "cycles": self.cycles,
                "cost_us": {"mean": float(cost.mean()) if cost.size else None,
                            **percentiles_us(cost)}}

    def close(self) -> None:
        pass
