"""The plant: the shared quarter-car model stepped exactly at the plant rate."""
from __future__ import annotations

from typing import Any

from suspension_hil import kernel
from suspension_hil.kernel import Rows
from suspension_hil.vehicle.model import (QuarterCarParams, continuous_model, discretise,
                                          static_tyre_load)


class QuarterCar(Rows):
    """The plant: a car stepped with the applied force and the road's rise.

    The road enters as its mean velocity over the step, (zr[k+1] - zr[k]) / dt, so the tyre
    deflection tracks the sampled road height exactly whatever the profile. A step is the exact
    ZOH x' = Ad x + Bd u + Ed w (`discretise` keeps the matrices), done by the compiled
    suspension_hil.kernel.car_step on this car's fields of the plant's rows.

    `contact` "unilateral": the tyre pushes, never pulls, so a wheel whose load is gone leaves
    the road (kernel.contact_correction); "linear" (the default) keeps the paper's tyre,
    which pulls the wheel back down. `bump_stop` (clearance m, stiffness N/m^2), or None for
    none: the force of kernel.bump_stop_force adds to the actuator's, in the outputs
    and the step alike.
    """

    PARAM_FIELDS = (slice(kernel.P_STEP, kernel.P_ACT), slice(kernel.P_CONTACT, kernel.P_BUMP + 3))
    STATE_FIELDS = (slice(kernel.S_X, kernel.S_X + 4),)

    def __init__(self, params: QuarterCarParams, dt: float, contact: str = "linear",
                 bump_stop: tuple[float, float] | None = None) -> None:
        self.params = params
        self.bump_stop = bump_stop
        self.ss = continuous_model(params)
        self.model = discretise(self.ss, dt)
        m = self.model
        self.param_row, self.state_row = kernel.plant_rows()
        p = self.param_row
        for r in range(4):
            a = kernel.P_STEP + 7 * r
            p[a:a + 4] = m.Ad[r]
            p[a + 4:a + 7] = m.Bd[r], m.Ed[r], m.Gd[r]  # type: ignore[index]
        for r in range(3):
            o = kernel.P_OUT + 5 * r
            p[o:o + 4] = self.ss.C[r]
            p[o + 4] = self.ss.D[r]
        fs = static_tyre_load(params)
        # kt / F_static, ct / F_static, F_static, unilateral
        self.contact = (params.kt_n_per_m / fs, params.ct_n_s_per_m / fs, fs,
                        contact == "unilateral")
        p[kernel.P_CONTACT:kernel.P_CONTACT + 4] = self.contact
        if bump_stop is not None:
            p[kernel.P_BUMP:kernel.P_BUMP + 3] = (1.0, *bump_stop)

    @property
    def x(self) -> tuple[float, ...]:
        return tuple(self.state_row[kernel.S_X:kernel.S_X + 4].tolist())

    def reset(self, x0: Any = None) -> None:
        self.state_row[kernel.S_X:kernel.S_X + 4] = 0.0 if x0 is None else [float(v) for v in x0]

    def outputs(self, force: float) -> tuple[float, float, float]:
        """True (body acceleration, suspension deflection, tyre deflection) with `force` applied."""
        return kernel.car_outputs(self.param_row, self.state_row, force)

    def sample(self, force: float, road_velocity: float) -> tuple[float, float, float]:
        """The outputs at this cycle (the road velocity does not feed through here)."""
        return self.outputs(force)

    def step(self, force: float, road_velocity: float) -> tuple[float, ...]:
        kernel.car_step(self.param_row, self.state_row, force, road_velocity)
        return self.x
