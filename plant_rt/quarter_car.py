"""The plant: the shared quarter-car model stepped exactly at the plant rate."""
from __future__ import annotations

import numpy as np

from suspension_hil.vehicle.model import QuarterCarParams, continuous_model, discretise


class QuarterCar:
    """The plant: a pure object stepped with the applied force and the road's rise.

    The road enters as its mean velocity over the step, (zr[k+1] - zr[k]) / dt, so the tyre
    deflection tracks the sampled road height exactly whatever the profile.
    """

    def __init__(self, params: QuarterCarParams, dt: float):
        self.params = params
        self.ss = continuous_model(params)
        self.model = discretise(self.ss, dt)
        self.x = np.zeros(4)

    def reset(self, x0: np.ndarray | None = None) -> None:
        self.x = np.zeros(4) if x0 is None else np.asarray(x0, float).copy()

    def outputs(self, force: float) -> tuple[float, float, float]:
        """True (body acceleration, suspension deflection, tyre deflection) with `force` applied."""
        return tuple((self.ss.C @ self.x + self.ss.D * force).tolist())

    def step(self, force: float, road_velocity: float) -> np.ndarray:
        m = self.model
        self.x = m.Ad @ self.x + m.Bd * force + m.Ed * road_velocity
        return self.x
