"""Actuator: the force the plant actually gets from a command.

Order: optional first-order lag (time constant), then the rate limit, then the force limit.
A lag of 0 s means the command passes straight through.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from suspension_hil.config import within


@dataclass(frozen=True)
class ActuatorConfig:
    force_limit_n: float = 3000.0
    rate_limit_n_per_s: float = 200000.0
    lag_s: float = 0.0

    def __post_init__(self) -> None:
        within("force_limit_n", self.force_limit_n, 0.0, 1e12, "N", open_low=True)
        within("rate_limit_n_per_s", self.rate_limit_n_per_s, 0.0, 1e15, "N/s", open_low=True)
        within("lag_s", self.lag_s, 0.0, 10.0, "s")


class Actuator:
    def __init__(self, config: ActuatorConfig, dt: float):
        self.config = config
        self._alpha = 1.0 if config.lag_s == 0 else 1.0 - math.exp(-dt / config.lag_s)
        self._max_step = config.rate_limit_n_per_s * dt
        self.force = 0.0
        self.saturated = 0  # steps spent at the force limit

    def reset(self) -> None:
        self.force = 0.0
        self.saturated = 0

    def step(self, command: float) -> float:
        """Apply `command` (N) for one step; returns the force actually delivered."""
        c = self.config
        target = self.force + self._alpha * (command - self.force)
        delta = min(max(target - self.force, -self._max_step), self._max_step)
        f = self.force + delta
        if abs(f) >= c.force_limit_n:
            f = math.copysign(c.force_limit_n, f)
            self.saturated += 1
        self.force = f
        return f
