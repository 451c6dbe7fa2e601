"""The plant emulator's computation: road + quarter car + actuator + sensors, one cycle at a time.

`PlantConfig` is the plant's section of a scenario. `Plant.cycle(command)` is what one plant
cycle does, in the order the real-time node does it: apply the newest command through the
actuator, sample the sensors with that force acting, then integrate to the next sample; it
returns everything the cycle produced as one `PlantSample`.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from suspension_hil import kernel
from suspension_hil.config import loop_rate, require, within
from suspension_hil.fmu.vehicle import FmuVariables, check_start
from plant_rt.actuator import Actuator, ActuatorConfig
from plant_rt.preview import PreviewConfig, preview_heights
from plant_rt.quarter_car import QuarterCar
from plant_rt.roads import RoadSpec, parse_road
from plant_rt.sensors import SensorConfig, Sensors
from plant_rt.speed import SpeedSensorConfig
from suspension_hil.vehicle.model import QuarterCarParams, static_tyre_load


@dataclass(frozen=True)
class BumpStopConfig:
    """The suspension's bump stops: a progressive spring k d^2 beyond `clearance_m` of travel
    either way (vehicle.model.bump_stop_force). Off by default, as in the paper's model. The
    default stiffness gives 5 kN at 2 cm into the stop (30 ks there)."""

    enabled: bool = False
    clearance_m: float = 0.08
    stiffness_n_per_m2: float = 1.25e7

    def __post_init__(self) -> None:
        require(isinstance(self.enabled, bool), "enabled", self.enabled, "must be true or false")
        within("clearance_m", self.clearance_m, 0.0, 1.0, "m", open_low=True)
        within("stiffness_n_per_m2", self.stiffness_n_per_m2, 0.0, 1e12, "N/m^2", open_low=True)


@dataclass(frozen=True)
class PlantConfig:
    rate_hz: float = 1000.0
    road: str = "bump"
    speed_kmh: float = 50.0
    # constant (speed_kmh) | ramp:V0:V1[:S] | csv:PATH: the road is then laid out in space
    speed_profile: str = "constant"
    params: QuarterCarParams = field(default_factory=QuarterCarParams)
    sprung_mass_scale: float = 1.0   # payload the controller does not know about
    sensors: SensorConfig = field(default_factory=SensorConfig)
    actuator: ActuatorConfig = field(default_factory=ActuatorConfig)
    preview: PreviewConfig = field(default_factory=PreviewConfig)   # the road ahead (optional)
    speed_sensor: SpeedSensorConfig = field(default_factory=SpeedSensorConfig)  # VehicleSpeed
    fmu: str | None = None           # a vehicle FMU in the quarter car's place (fmu.vehicle)
    fmu_start: dict[str, Any] = field(default_factory=dict)    # its start values by variable name
    fmu_variables: FmuVariables = field(default_factory=FmuVariables)   # its names for roles
    # auto (co-simulation where the FMU has it) | co-simulation | model-exchange
    fmu_interface: str = "auto"
    fmu_substeps: int = 1            # model exchange: forward-Euler steps per cycle
    # the tyre that pushes and never pulls (a wheel with no load leaves the road), or the
    # paper's linear one (it pulls that wheel back onto the road: its reproduction keeps it)
    tyre_contact: str = "unilateral"
    bump_stop: BumpStopConfig = field(default_factory=BumpStopConfig)

    def __post_init__(self) -> None:
        loop_rate("rate_hz", self.rate_hz)
        require(self.fmu is None or (isinstance(self.fmu, str) and self.fmu != ""), "fmu",
                self.fmu, "must name an .fmu file")
        require(isinstance(self.fmu_start, dict), "fmu_start", self.fmu_start,
                "must be a table of start values")
        check_start(self.fmu_start)
        from suspension_hil.fmu.model import INTERFACES
        require(self.fmu_interface in INTERFACES, "fmu_interface", self.fmu_interface,
                f"one of {', '.join(INTERFACES)}")
        within("fmu_substeps", self.fmu_substeps, 1, 1000, "(Euler steps per cycle)")
        from suspension_hil.vehicle.model import TYRE_CONTACTS
        require(self.tyre_contact in TYRE_CONTACTS, "tyre_contact", self.tyre_contact,
                f"one of {', '.join(TYRE_CONTACTS)}")
        within("sprung_mass_scale", self.sprung_mass_scale, 0.0, 20.0, "(times ms)",
               open_low=True)
        parse_road(self.road, self.speed_kmh, 0)  # validates road and speed
        from plant_rt.speed import check_profile
        check_profile(self.speed_profile)
        if self.varying_speed:
            self.road_spec(0).heights_at(np.zeros(1))    # a road with a layout in space
        if self.sends_speed:
            self.speed_sensor.period_cycles(self.rate_hz)
        b = self.bump_stop
        if b.enabled:
            # The stop's force is held over a step, which is stable while its stiffness 5 cm
            # into the stop stays well below what the wheel's mass can follow in one step.
            stiff, bound = 2 * b.stiffness_n_per_m2 * 0.05, 0.1 * self.params.mu_kg * self.rate_hz ** 2
            require(stiff <= bound, "bump_stop.stiffness_n_per_m2", b.stiffness_n_per_m2,
                    f"too stiff for {self.rate_hz:g} Hz: 5 cm into the stop it is {stiff:.3g} N/m, "
                    f"above 0.1 mu rate^2 = {bound:.3g} N/m, where the held force goes unstable")
            require(not self.fmu, "bump_stop.enabled", b.enabled,
                    "is the native quarter car's; an FMU plant models its own")

    def actual_params(self) -> QuarterCarParams:
        return self.params.with_sprung_mass_scale(self.sprung_mass_scale)

    @property
    def sends_speed(self) -> bool:
        """The plant sends VehicleSpeed: as set, else with the preview sensor."""
        on = self.speed_sensor.enabled
        return self.preview.enabled if on is None else on

    @property
    def varying_speed(self) -> bool:
        return self.speed_profile != "constant"

    def speeds_kmh(self, t: np.ndarray, duration_s: float) -> np.ndarray:
        """The car's speed at the times `t` of a run of `duration_s` (plant_rt.speed)."""
        from plant_rt.speed import speeds_kmh
        return speeds_kmh(self.speed_profile, self.speed_kmh, t, duration_s)

    def road_spec(self, seed: int) -> RoadSpec:
        """The road; with a speed profile its features start where the car is at the
        profile's first speed."""
        first = float(self.speeds_kmh(np.zeros(1), 1.0)[0]) if self.varying_speed else None
        return parse_road(self.road, first or self.speed_kmh, seed)


def seeds(seed: int) -> tuple[int, int]:
    """Independent seeds for the road and the sensor noise from one run seed."""
    road, noise = np.random.SeedSequence(seed).generate_state(2)
    return int(road), int(noise)


def preview_seed(seed: int) -> int:
    """The preview sensor's seed: the third of the same stream (the first two stay `seeds`)."""
    return int(np.random.SeedSequence(seed).generate_state(3)[2])


def speed_seed(seed: int) -> int:
    """The speed sensor's seed: the fourth of the same stream."""
    return int(np.random.SeedSequence(seed).generate_state(4)[3])


class PlantSample(NamedTuple):
    """What one plant cycle produced, all at the sampling instant of cycle k."""

    measured: tuple[float, float, float]   # what the ADCs read (body acc, travel, tyre defl)
    y_true: tuple[float, float, float]     # the true outputs
    state: tuple[float, float, float, float]   # x[k], before the step
    force: float                            # applied by the actuator during the step, N
    clip_flags: int                         # bit i: sensor channel i clipped in this sample
    tyre_load_ratio: float                  # signed dF / F_static (vehicle.model)
    preview: float = float("nan")           # the preview sensor's road height ahead, m (NaN: none)
    speed: float = float("nan")             # VehicleSpeed's reading, km/h (NaN: no valid frame)


_new_tuple = tuple.__new__


class Plant:
    """Everything the plant node steps, with the road pre-sampled for `steps` cycles."""

    def __init__(self, cfg: PlantConfig, seed: int, steps: int):
        """The preview's and the speed sensor's readings are arrays: the kernel's cycle reads
        them (kernel.plant_cycle), the batch stacks them (sim.batch), the node slices a
        PreviewFrame's four from them."""
        self.cfg = cfg
        self.dt = 1.0 / cfg.rate_hz
        road_seed, noise_seed = seeds(seed)
        self.car: Any                           # a QuarterCar, or an FMU in its place
        if cfg.fmu:
            from suspension_hil.fmu.vehicle import FmuVehicle
            self.car = FmuVehicle(cfg, self.dt, steps)
        else:
            b = cfg.bump_stop
            self.car = QuarterCar(cfg.actual_params(), self.dt, cfg.tyre_contact,
                                  (b.clearance_m, b.stiffness_n_per_m2) if b.enabled else None)
        self._fmu = self.config_fmu = bool(cfg.fmu)
        self.actuator = Actuator(cfg.actuator, self.dt)
        self.sensors = Sensors(cfg.sensors, noise_seed)
        road = cfg.road_spec(road_seed)
        t = np.arange(steps + 1) * self.dt
        self.distance_m = None                 # at each sample, with a speed profile
        if cfg.varying_speed:
            from plant_rt.speed import distance_m
            self.speed_kmh = cfg.speeds_kmh(t, steps * self.dt)
            self.distance_m = distance_m(self.speed_kmh, self.dt)
            self.road = road.heights_at(self.distance_m)
        else:
            self.speed_kmh = np.full(steps + 1, cfg.speed_kmh)
            self.road = road.heights(t)
        self.road_velocity = np.diff(self.road) / self.dt   # mean over each step (integrated)
        ahead = speeds = np.zeros(0)             # the kernel's arrays: empty, no sensor
        self.preview = None
        if cfg.preview.enabled:
            ahead = np.ascontiguousarray(preview_heights(
                cfg.preview, road, road.speed_mps, self.dt, steps, preview_seed(seed),
                self.distance_m), dtype=np.float64)
            self.preview = ahead
        self.speed_readings = None             # VehicleSpeed's, at its cycles (NaN elsewhere)
        self.speed_period = 0
        if cfg.sends_speed:
            from plant_rt.speed import speed_readings
            self.speed_period = cfg.speed_sensor.period_cycles(cfg.rate_hz)
            speeds = np.ascontiguousarray(speed_readings(
                cfg.speed_sensor, self.speed_kmh, cfg.rate_hz, steps, speed_seed(seed)),
                dtype=np.float64)
            self.speed_readings = speeds
        self._readings = (ahead, speeds)
        self._fast: tuple[Any, ...] = ()          # kernel.plant_cycle bound, its rows (`_bind`)
        self._fmu_calls: tuple[Any, ...] = ()     # an FMU's compiled calls, bound (`_bind_fmu`)
        # One pair of rows that the actuator, the car and the sensors step together
        # (suspension_hil.kernel): a native car's whole cycle is one compiled call.
        self.param_row, self.state_row = kernel.plant_rows()
        parts = (self.actuator, self.sensors) if self._fmu else (self.actuator, self.car,
                                                                 self.sensors)
        for part in parts:
            part.share(self.param_row, self.state_row)
        p = cfg.actual_params()          # the tyre's load from the scenario's car
        fs = static_tyre_load(p)
        self.param_row[kernel.P_CONTACT:kernel.P_CONTACT + 4] = (
            p.kt_n_per_m / fs, p.ct_n_s_per_m / fs, fs, cfg.tyre_contact == "unilateral")
        self.k = 0

    def cycle(self, command: float) -> PlantSample:
        """Apply `command` (N), sample the sensors, advance one step."""
        k = self.k
        self.k = k + 1
        if self._fmu:
            return self._fmu_sample(command, k)
        noise, j = self.sensors.next_noise()
        p, s, road, ahead, speeds, step = self._fast or self._bind(kernel.plant_cycle, noise)
        return _new_tuple(PlantSample, step(p, s, float(command), road, k, noise, j, ahead,
                                            speeds))          # a NamedTuple, C speed

    def _bind(self, fn: Any, noise: np.ndarray) -> tuple[Any, ...]:
        """What a cycle passes `fn` but the command, the cycle and the noise, and `fn` itself
        bound for the cycle's argument types (kernel.bound), in one tuple: one attribute to
        look up after the loop's sleep, not six (3 us less of a cycle here). Bound at the first
        cycle, not in __init__: a plant built for the batch never cycles, and `hil sim` loads
        no numba."""
        p, s, road = self.param_row, self.state_row, self.road_velocity
        ahead, speeds = self._readings
        step = kernel.bound(fn, p, s, 0.0, road, 0, noise, 0, ahead, speeds)
        self._fast = (p, s, road, ahead, speeds, step)
        return self._fast

    def _fmu_sample(self, command: float, k: int) -> PlantSample:
        """cycle with the FMU in the quarter car's place, the readings added here."""
        last = len(self.road_velocity) - 1
        sample = self._fmu_cycle(command, float(self.road_velocity[min(k, last)]), k)
        ahead = speed = float("nan")
        if self.preview is not None:
            ahead = float(self.preview[min(k, len(self.preview) - 1)])
        if self.speed_readings is not None and k < len(self.speed_readings):
            speed = float(self.speed_readings[k])
        return _new_tuple(PlantSample, (*sample, ahead, speed))

    def _fmu_cycle(self, command: float, w: float, k: int) -> tuple[Any, ...]:
        """plant_cycle with the FMU in the quarter car's place: two compiled calls around
        the FMU's three (set the inputs and get the outputs at this cycle, then step)."""
        car, p, s = self.car, self.param_row, self.state_row
        inputs, sensors = self._fmu_calls or self._bind_fmu()
        force = inputs(p, s, float(command), w, float(self.road[min(k, len(self.road) - 1)]),
                       car.vin, car.at_w, car.at_h)
        car.read()
        noise, j = self.sensors.next_noise()
        measured, y_true, x, flags, ratio = sensors(p, s, car.vout, car.states, w, noise, j)
        car.advance()
        return measured, y_true, x, force, flags, ratio

    def _bind_fmu(self) -> tuple[Any, Any]:
        """kernel.fmu_inputs and kernel.fmu_sensors bound for the FMU cycle's argument types
        (kernel.bound; a noise block is (BLOCK, 3) float64, as `zeros((1, 3))`)."""
        car, p, s = self.car, self.param_row, self.state_row
        self._fmu_calls = (
            kernel.bound(kernel.fmu_inputs, p, s, 0.0, 0.0, 0.0, car.vin, car.at_w, car.at_h),
            kernel.bound(kernel.fmu_sensors, p, s, car.vout, car.states, 0.0, np.zeros((1, 3)),
                         0))
        return self._fmu_calls
