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

import numpy as np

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
    """A vehicle FMU as the plant steps it (plant_rt.plant): `vin` and `vout`, numpy views of
    the FMU's input and output buffers that the plant's compiled calls write and read
    (kernel.fmu_inputs, kernel.fmu_sensors), then `read` (the outputs at the cycle with its
    inputs: the FMU's direct feedthrough) and `advance` (one step on those inputs)."""

    def __init__(self, cfg, dt: float, steps: int):
        from suspension_hil.fmu.model import FmuModel, describe
        names = cfg.fmu_variables
        md = describe(cfg.fmu, interface=cfg.fmu_interface)
        variables = {v.name for v in md.modelVariables}
        self.model = FmuModel(cfg.fmu, names.inputs, names.outputs,
                              start_values(cfg, variables), dt, steps,
                              interface=cfg.fmu_interface, substeps=cfg.fmu_substeps)
        inputs = names.inputs
        self.at_w = inputs.index(names.road_velocity) if names.road_velocity else -1
        self.at_h = inputs.index(names.road_height) if names.road_height else -1
        self.states = bool(names.states)
        self.vin = np.frombuffer(self.model.values_in, dtype=np.float64)
        self.vout = np.frombuffer(self.model.values_out, dtype=np.float64)
        self.read, self.advance = self.model.read, self.model.advance

    def close(self) -> None:
        self.model.close()
