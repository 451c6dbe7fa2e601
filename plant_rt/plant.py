"""The plant emulator's computation: road + quarter car + actuator + sensors, one cycle at a time.

`PlantConfig` is the plant's section of a scenario. `Plant.cycle(command)` is what one plant
cycle does, in the order the real-time node will do it: apply the newest command through the
actuator, sample the sensors with that force acting, then integrate to the next sample.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from suspension_hil.config import finite, loop_rate
from plant_rt.actuator import Actuator, ActuatorConfig
from plant_rt.quarter_car import QuarterCar
from plant_rt.roads import RoadSpec, parse_road
from plant_rt.sensors import SensorConfig, Sensors
from suspension_hil.vehicle.model import QuarterCarParams, tyre_load_ratio


@dataclass(frozen=True)
class PlantConfig:
    rate_hz: float = 1000.0
    road: str = "bump"
    speed_kmh: float = 50.0
    params: QuarterCarParams = field(default_factory=QuarterCarParams)
    sprung_mass_scale: float = 1.0   # payload the controller does not know about
    sensors: SensorConfig = field(default_factory=SensorConfig)
    actuator: ActuatorConfig = field(default_factory=ActuatorConfig)

    def __post_init__(self):
        loop_rate("rate_hz", self.rate_hz)
        finite("sprung_mass_scale", self.sprung_mass_scale, positive=True)
        parse_road(self.road, self.speed_kmh, 0)  # validates road and speed

    def actual_params(self) -> QuarterCarParams:
        return self.params.with_sprung_mass_scale(self.sprung_mass_scale)

    def road_spec(self, seed: int) -> RoadSpec:
        return parse_road(self.road, self.speed_kmh, seed)


def seeds(seed: int) -> tuple[int, int]:
    """Independent seeds for the road and the sensor noise from one run seed."""
    road, noise = np.random.SeedSequence(seed).generate_state(2)
    return int(road), int(noise)


class Plant:
    """Everything the plant node steps, with the road pre-sampled for `steps` cycles."""

    def __init__(self, cfg: PlantConfig, seed: int, steps: int):
        self.cfg = cfg
        self.dt = 1.0 / cfg.rate_hz
        road_seed, noise_seed = seeds(seed)
        self.car = QuarterCar(cfg.actual_params(), self.dt)
        self.actuator = Actuator(cfg.actuator, self.dt)
        self.sensors = Sensors(cfg.sensors, noise_seed)
        self.road = cfg.road_spec(road_seed).heights(np.arange(steps + 1) * self.dt)
        self._road_velocity = np.diff(self.road) / self.dt
        self.k = 0
        self.force = 0.0
        self.y_true = np.zeros(3)

    def cycle(self, command: float) -> np.ndarray:
        """Apply `command` (N), sample the sensors, advance one step; returns the measurement."""
        k = min(self.k, len(self._road_velocity) - 1)
        self.force = self.actuator.step(command)
        self.y_true = self.car.outputs(self.force)
        y = self.sensors.measure(self.y_true)
        self.state = self.car.x   # step() makes a new array, so this one stays as it was
        self.car.step(self.force, self._road_velocity[k])
        self.k += 1
        return y

    @property
    def road_velocity(self) -> np.ndarray:
        """Mean road velocity over each step, m/s (what the car integrates)."""
        return self._road_velocity

    def tyre_load_ratio(self, tyre_defl: np.ndarray) -> np.ndarray:
        return tyre_load_ratio(self.car.params, tyre_defl)
