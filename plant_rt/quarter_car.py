"""The plant: the shared quarter-car model stepped exactly at the plant rate."""
from __future__ import annotations

from typing import Any

from suspension_hil.vehicle.model import (QuarterCarParams, bump_stop_force, contact_correction,
                                          continuous_model, discretise, static_tyre_load)


def _rows(matrix: Any) -> tuple[tuple[float, ...], ...]:
    return tuple(tuple(float(v) for v in row) for row in matrix)


class QuarterCar:
    """The plant: a pure object stepped with the applied force and the road's rise.

    The road enters as its mean velocity over the step, (zr[k+1] - zr[k]) / dt, so the tyre
    deflection tracks the sampled road height exactly whatever the profile. A step is the exact
    ZOH x' = Ad x + Bd u + Ed w written out in floats: no numpy call per cycle, which after a
    1 ms sleep would cost far more than the arithmetic (`discretise` keeps the matrices).

    `contact` "unilateral": the tyre pushes, never pulls, so a wheel whose load is gone leaves
    the road (vehicle.model.contact_correction); "linear" (the default) keeps the paper's tyre,
    which pulls the wheel back down. `bump_stop` (clearance m, stiffness N/m^2), or None for
    none: the force of vehicle.model.bump_stop_force adds to the actuator's, in the outputs
    and the step alike.
    """

    def __init__(self, params: QuarterCarParams, dt: float, contact: str = "linear",
                 bump_stop: tuple[float, float] | None = None) -> None:
        self.params = params
        self.bump_stop = bump_stop
        self.ss = continuous_model(params)
        self.model = discretise(self.ss, dt)
        m = self.model
        self._step_rows = tuple((*a, b, e, g) for a, b, e, g in zip(
            _rows(m.Ad), m.Bd.tolist(), m.Ed.tolist(), m.Gd.tolist()))  # type: ignore[union-attr]
        fs = static_tyre_load(params)
        # kt / F_static, ct / F_static, F_static, unilateral: the batched kernel's row too
        self.contact = (params.kt_n_per_m / fs, params.ct_n_s_per_m / fs, fs,
                        contact == "unilateral")
        self._output_rows = tuple((*c, d) for c, d in zip(_rows(self.ss.C), self.ss.D.tolist()))
        self.x: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)

    def reset(self, x0: Any = None) -> None:
        self.x = (0.0, 0.0, 0.0, 0.0) if x0 is None else tuple(float(v) for v in x0)

    def outputs(self, force: float) -> tuple[float, float, float]:
        """True (body acceleration, suspension deflection, tyre deflection) with `force` applied."""
        x0, x1, x2, x3 = self.x
        if self.bump_stop is not None:
            force = force + bump_stop_force(x0, *self.bump_stop)
        return tuple(c0 * x0 + c1 * x1 + c2 * x2 + c3 * x3 + d * force
                     for c0, c1, c2, c3, d in self._output_rows)

    def sample(self, force: float, road_velocity: float) -> tuple[float, float, float]:
        """The outputs at this cycle (the road velocity does not feed through here)."""
        return self.outputs(force)

    def step(self, force: float, road_velocity: float) -> tuple[float, ...]:
        x0, x1, x2, x3 = self.x
        if self.bump_stop is not None:
            force = force + bump_stop_force(x0, *self.bump_stop)
        g = contact_correction(x2, x3, road_velocity, *self.contact)
        self.x = tuple(a0 * x0 + a1 * x1 + a2 * x2 + a3 * x3 + b * force + e * road_velocity
                       + gd * g for a0, a1, a2, a3, b, e, gd in self._step_rows)
        return self.x
