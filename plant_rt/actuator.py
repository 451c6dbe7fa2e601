"""Actuator: the force the plant actually gets from a command.

Order: optional first-order lag (time constant), then the rate limit, then the force limit.
A lag of 0 s means the command passes straight through.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from suspension_hil import kernel
from suspension_hil.config import within
from suspension_hil.kernel import Rows


@dataclass(frozen=True)
class ActuatorConfig:
    force_limit_n: float = 3000.0
    rate_limit_n_per_s: float = 200000.0
    lag_s: float = 0.0

    def __post_init__(self) -> None:
        within("force_limit_n", self.force_limit_n, 0.0, 1e12, "N", open_low=True)
        within("rate_limit_n_per_s", self.rate_limit_n_per_s, 0.0, 1e15, "N/s", open_low=True)
        within("lag_s", self.lag_s, 0.0, 10.0, "s")


class Actuator(Rows):
    """The actuator's fields of the plant's rows, stepped by suspension_hil.kernel."""

    PARAM_FIELDS = (slice(kernel.P_ACT, kernel.P_ACT + 3),)
    STATE_FIELDS = (slice(kernel.S_FORCE, kernel.S_SATURATED + 1),)

    def __init__(self, config: ActuatorConfig, dt: float):
        self.config = config
        self.param_row, self.state_row = kernel.plant_rows()
        alpha = 1.0 if config.lag_s == 0 else 1.0 - math.exp(-dt / config.lag_s)
        self.param_row[kernel.P_ACT:kernel.P_ACT + 3] = (alpha, config.rate_limit_n_per_s * dt,
                                                      config.force_limit_n)

    @property
    def force(self) -> float:
        return float(self.state_row[kernel.S_FORCE])

    @property
    def saturated(self) -> int:
        """Steps spent at the force limit."""
        return int(self.state_row[kernel.S_SATURATED])

    def reset(self) -> None:
        self.state_row[kernel.S_FORCE] = self.state_row[kernel.S_SATURATED] = 0.0

    def step(self, command: float) -> float:
        """Apply `command` (N) for one step; returns the force actually delivered."""
        return float(kernel.actuator_step(self.param_row, self.state_row, command))
