"""A vehicle FMU in the plant's place of the native quarter car (`plant_rt.quarter_car`).

The plant keeps everything around the vehicle: the road, the actuator's limits, the sensors'
noise and quantization, the preview sensor, the bus. Per cycle it gives the FMU the applied
force and the road's input (its mean rise over the step, and/or its height) and takes the three
measured quantities (body acceleration, suspension travel, tyre deflection) and, where the FMU
has them, the four states (for the tyre load and the traces; NaN otherwise). `FmuVariables`
names the FMU's variables for these roles; the defaults are the names of the project's own
quarter-car FMU (`hil export-fmu`). `[plant.params]` (times `sprung_mass_scale`) go to the
FMU's parameters of the same names, and `[plant] tyre_contact` to its `tyre_unilateral`, unless
`[plant.fmu_start]` sets them.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from suspension_hil.config import require

OUTPUT_ROLES = ("body_acc", "susp_travel", "tyre_defl")


@dataclass(frozen=True)
class FmuVariables:
    force: str = "force"
    road_velocity: str = "road_velocity"     # "" when the FMU takes no road velocity
    road_height: str = ""                    # the road's height at the cycle, m ("" none)
    body_acc: str = "body_acc"
    susp_travel: str = "susp_travel"
    tyre_defl: str = "tyre_defl"
    states: tuple[str, ...] = ("x1", "x2", "x3", "x4")   # () when the FMU has none

    def __post_init__(self):
        require(bool(self.force), "force", self.force, "names the FMU's force input")
        require(len(self.states) in (0, 4), "states", list(self.states),
                "four names (zs - zu, zs', zu - zr, zu'), or none")
        for role in OUTPUT_ROLES:
            require(bool(getattr(self, role)), role, getattr(self, role),
                    "names an FMU output")

    @property
    def inputs(self) -> tuple[str, ...]:
        return tuple(n for n in (self.force, self.road_velocity, self.road_height) if n)

    @property
    def outputs(self) -> tuple[str, ...]:
        return (self.body_acc, self.susp_travel, self.tyre_defl, *self.states)


def check_start(start: dict) -> None:
    for name, value in start.items():
        require(isinstance(value, (int, float)) and not isinstance(value, bool)
                and math.isfinite(value), f"fmu_start.{name}", value, "must be a finite number")


def start_values(cfg, names) -> dict:
    """`[plant.fmu_start]`, with `[plant.params]` (payload included) for the FMU parameters of
    those names that it does not set."""
    params = cfg.actual_params()
    out = {k: getattr(params, k) for k in params.__dataclass_fields__ if k in names}
    if "tyre_unilateral" in names:          # the project's own quarter car FMU
        out["tyre_unilateral"] = 1.0 if cfg.tyre_contact == "unilateral" else 0.0
    out.update(cfg.fmu_start)
    return out


class FmuVehicle:
    """The native QuarterCar's interface (`x`, `sample`, `step`) over an FMU."""

    def __init__(self, cfg, dt: float, steps: int):
        from suspension_hil.fmu.model import FmuModel, describe
        names = cfg.fmu_variables
        md = describe(cfg.fmu, interface=cfg.fmu_interface)
        variables = {v.name for v in md.modelVariables}
        self.model = FmuModel(cfg.fmu, names.inputs, names.outputs,
                              start_values(cfg, variables), dt, steps,
                              interface=cfg.fmu_interface, substeps=cfg.fmu_substeps)
        self._has_w, self._has_h = bool(names.road_velocity), bool(names.road_height)
        self._n_states = len(names.states)
        self.x = self._states()
        self.height = 0.0                     # the road's height this cycle (plant sets it)

    def _states(self) -> tuple:
        v = self.model.values_out
        return tuple(v[3:7]) if self._n_states else (math.nan,) * 4

    def _inputs(self, force: float, w: float) -> None:
        vi, i = self.model.values_in, 1
        vi[0] = force
        if self._has_w:
            vi[i] = w
            i += 1
        if self._has_h:
            vi[i] = self.height

    def sample(self, force: float, w: float) -> tuple[float, float, float]:
        """The true outputs at this cycle with `force` applied (the FMU's direct feedthrough)."""
        self._inputs(force, w)
        self.model.read()
        v = self.model.values_out
        self.x = self._states()
        return v[0], v[1], v[2]

    def step(self, force: float, road_velocity: float) -> None:
        """One step on what `sample` set (the same force and road input): `x` is the state
        `sample` read, at the step's start, as the native car's `x` is when it samples."""
        self.model.advance()

    def close(self) -> None:
        self.model.close()
