"""The native quarter car behind `FmuModel`'s interface, its variables named as in the FMU that
`hil export-fmu` writes (force, road_velocity -> body_acc, susp_travel, tyre_defl, x1-x4; the
six parameters). A mapping so puts the native plant on any DBC, and the same mapping runs
unchanged with the exported FMU, or with a user's FMU that has those names.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

from suspension_hil.config import ConfigError

NATIVE = "the native quarter car"


@dataclass(frozen=True)
class NativeVariable:
    """What the mapping checks of a variable: FMPy's ScalarVariable's attributes it reads."""
    name: str
    causality: str
    valueReference: int
    start: float | None = None
    type: str = "Real"
    variability: str = "continuous"
    min: float | None = None
    max: float | None = None
    declaredType: None = None


def native_description() -> SimpleNamespace:
    """The native plant's variables, as `fmu.model.describe` gives an FMU's."""
    from suspension_hil.fmu.build import quarter_car_spec
    variables = [NativeVariable(v.name, v.causality, i, v.start, v.type,
                                variability="tunable" if v.causality == "parameter"
                                else "continuous")
                 for i, v in enumerate(quarter_car_spec().variables)]
    return SimpleNamespace(fmiVersion="2.0", modelName=NATIVE, modelVariables=variables)


class NativeModel:
    """One native quarter car stepped like an FMU: `values_in` set by the caller, `step` to
    t + step_size (the exact zero-order hold of plant_rt.quarter_car), `values_out` after it."""

    OUTPUTS = ("body_acc", "susp_travel", "tyre_defl", "x1", "x2", "x3", "x4")

    def __init__(self, params, inputs: tuple[str, ...], outputs: tuple[str, ...],
                 start: dict | None = None, step_size: float = 1e-3, steps: int = 0,
                 field: str = "fmu.path", contact: str = "linear"):
        from dataclasses import fields, replace

        from plant_rt.quarter_car import QuarterCar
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

    def step(self) -> None:
        cpu = time.thread_time()
        force, w = self._uw()
        self.car.step(force, w)
        self.read()
        if self.cycles < self.cost_us.size:
            self.cost_us[self.cycles] = (time.thread_time() - cpu) * 1e6
        self.cycles += 1

    def report(self) -> dict:
        from suspension_hil.runtime.cycle import percentiles_us
        cost = self.cost_us[:min(self.cycles, self.cost_us.size)]
        return {"model": NATIVE, "params": dict(self.params.__dict__),
                "tyre_unilateral": self.car.contact[3], "inputs": list(self.inputs),
                "outputs": list(self.outputs), "cycles": self.cycles,
                "cost_us": {"mean": float(cost.mean()) if cost.size else None,
                            **percentiles_us(cost)}}

    def close(self) -> None:
        pass
