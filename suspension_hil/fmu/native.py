"""What the native quarter car's variables are, named as in the FMU that `hil export-fmu`
writes (force, road_velocity -> body_acc, susp_travel, tyre_defl, x1-x4; the six parameters):
the description a mapping checks against when no FMU is given. The model itself, stepped like
an FMU, is the plant's (`plant_rt.native`).
"""
from __future__ import annotations

from dataclasses import dataclass
from types import SimpleNamespace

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
