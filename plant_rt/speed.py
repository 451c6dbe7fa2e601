"""The vehicle's speed over a run: constant, a ramp, or a recorded profile.

`[plant] speed_profile` is `constant` (the default: `speed_kmh` throughout), `ramp:V0:V1` (km/h,
linear over the whole run), `ramp:V0:V1:T` (linear over T s, then held) or `csv:PATH` (a
recorded profile: rows `t_s,speed_kmh` with rising times, a header line allowed; linear between
rows, held before the first and after the last). With a profile the road is laid out in space
and read where the car is (the distance driven, the trapezoid integral of the speed), so a road
is the same road in space whatever the speed; `speed_kmh` then plays no part in the plant.

`SpeedSensorConfig` is `[plant.speed_sensor]`: the speed as the car's bus carries it, which the
preview laws place the road ahead by.
"""
from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from suspension_hil.config import ConfigError, finite, require, within

MAX_SPEED_KMH = 400.0
HELP = "constant | ramp:V0_KMH:V1_KMH[:SECONDS] | csv:PATH (rows t_s,speed_kmh)"


def _speed(value: str, spec: str) -> float:
    try:
        v = float(value)
    except ValueError:
        raise ConfigError("speed_profile", spec, f"{value!r} is not a number") from None
    require(0.0 < v <= MAX_SPEED_KMH, "speed_profile", spec,
            f"speed {v:g} km/h is outside (0, {MAX_SPEED_KMH:g}] km/h")
    return v


def _read_csv(path: Path, spec: str) -> tuple[np.ndarray, np.ndarray]:
    try:
        text = path.read_text()
    except OSError as err:
        raise ConfigError("speed_profile", spec, f"cannot read {path}: {err.strerror}") from None
    times: list[float] = []
    speeds: list[float] = []
    for n, row in enumerate(csv.reader(text.splitlines()), start=1):
        if not row or row[0].strip().startswith("#"):
            continue
        require(len(row) == 2, "speed_profile", spec, f"line {n}: needs two columns t_s,speed_kmh")
        try:
            t = float(row[0])
        except ValueError:
            if not times:              # a header line
                continue
            raise ConfigError("speed_profile", spec, f"line {n}: {row[0]!r} is not a time") from None
        require(np.isfinite(t) and (not times or t > times[-1]), "speed_profile", spec,
                f"line {n}: times must be finite and rise ({t:g} s)")
        times.append(t)
        speeds.append(_speed(row[1].strip(), f"{spec} line {n}"))
    require(len(times) >= 1, "speed_profile", spec, "has no rows t_s,speed_kmh")
    return np.array(times), np.array(speeds)


def check_profile(spec: str) -> None:
    """A ConfigError naming `speed_profile` for a bad spec, before any run."""
    speeds_kmh(spec, 50.0, np.zeros(1), 1.0)


def speeds_kmh(spec: str, speed_kmh: float, t: np.ndarray, duration_s: float) -> np.ndarray:
    """The speed (km/h) at the times `t` of a run of `duration_s`."""
    require(isinstance(spec, str) and spec != "", "speed_profile", spec, f"must be {HELP}")
    t = np.asarray(t, float)
    kind, _, rest = spec.partition(":")
    if kind == "constant" and not rest:
        return np.full(t.shape, float(speed_kmh))
    if kind == "ramp":
        parts = rest.split(":")
        require(len(parts) in (2, 3), "speed_profile", spec, f"expected {HELP}")
        v0, v1 = _speed(parts[0], spec), _speed(parts[1], spec)
        span = duration_s
        if len(parts) == 3:
            try:
                span = float(parts[2])
            except ValueError:
                raise ConfigError("speed_profile", spec, f"{parts[2]!r} is not a number") from None
            require(np.isfinite(span) and span > 0, "speed_profile", spec,
                    "the ramp's seconds must be positive")
        return np.asarray(v0 + (v1 - v0) * np.clip(t / span, 0.0, 1.0))
    if kind == "csv":
        require(rest != "", "speed_profile", spec, "csv: needs a file, csv:PATH")
        times, speeds = _read_csv(Path(rest), spec)
        return np.asarray(np.interp(t, times, speeds))
    raise ConfigError("speed_profile", spec, f"unknown profile; expected {HELP}")


def distance_m(speeds_kmh_at_steps: np.ndarray, dt: float) -> np.ndarray:
    """Distance driven at each sample (0 at the first), trapezoid rule over the speeds."""
    v = np.asarray(speeds_kmh_at_steps, float) / 3.6
    return np.concatenate(([0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * dt)))


@dataclass(frozen=True)
class SpeedSensorConfig:
    """The vehicle speed the plant sends in VehicleSpeed (the DBC's): wheel-speed based, as an
    ABS ECU gives it, every `period_s`, with white noise, a scale error `bias_fraction` (a
    rolling radius the ECU has wrong: +0.03 reads 3 % fast), rounding to `lsb_kmh` (the
    frame's 0.01 km/h) and frames the sensor marks invalid with probability `dropout_rate`.
    `enabled` unset: on with the preview sensor, whose laws place the road by it."""

    enabled: bool | None = None
    period_s: float = 0.01
    noise_std_kmh: float = 0.1
    bias_fraction: float = 0.0
    lsb_kmh: float = 0.01
    dropout_rate: float = 0.0

    def __post_init__(self) -> None:
        require(self.enabled is None or isinstance(self.enabled, bool), "enabled", self.enabled,
                "must be true or false")
        within("period_s", self.period_s, 0.0, 1.0, "s", open_low=True)
        finite("noise_std_kmh", self.noise_std_kmh, nonneg=True)
        within("bias_fraction", self.bias_fraction, -0.5, 0.5, "(of the speed)")
        finite("lsb_kmh", self.lsb_kmh, positive=True)
        within("dropout_rate", self.dropout_rate, 0.0, 0.99, "(of the frames)")

    def period_cycles(self, rate_hz: float) -> int:
        """The frame's period in plant cycles; it must be a whole number of them."""
        n = round(self.period_s * rate_hz)
        require(n >= 1 and abs(n - self.period_s * rate_hz) < 1e-6, "speed_sensor.period_s",
                self.period_s, f"must be a whole number of {rate_hz:g}-Hz cycles")
        return n


def speed_readings(cfg: SpeedSensorConfig, true_kmh: np.ndarray, rate_hz: float, steps: int,
                   seed: int) -> np.ndarray:
    """What VehicleSpeed carries at each of `steps` cycles: a reading (km/h) at the frame's
    cycles (k a multiple of the period), NaN at the others and where the sensor marks its
    frame invalid (the plant node sends a frame, valid or not, at each multiple)."""
    rng = np.random.default_rng(seed)
    n = cfg.period_cycles(rate_hz)
    at = np.arange(0, steps, n)
    v = np.asarray(true_kmh, float)[at] * (1.0 + cfg.bias_fraction)
    v = v + cfg.noise_std_kmh * rng.standard_normal(at.size)
    v = np.round(np.maximum(v, 0.0) / cfg.lsb_kmh) * cfg.lsb_kmh
    v[rng.random(at.size) < cfg.dropout_rate] = np.nan
    out = np.full(steps, np.nan)
    out[at] = v
    return out
