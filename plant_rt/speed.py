"""The vehicle's speed over a run: constant, a ramp, or a recorded profile.

`[plant] speed_profile` is `constant` (the default: `speed_kmh` throughout), `ramp:V0:V1` (km/h,
linear over the whole run), `ramp:V0:V1:T` (linear over T s, then held) or `csv:PATH` (a
recorded profile: rows `t_s,speed_kmh` with rising times, a header line allowed; linear between
rows, held before the first and after the last). With a profile the road is laid out in space
and read where the car is (the distance driven, the trapezoid integral of the speed), so a road
is the same road in space whatever the speed; `speed_kmh` then plays no part in the plant.
"""
from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from suspension_hil.config import ConfigError, require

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
    times, speeds = [], []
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
        return v0 + (v1 - v0) * np.clip(t / span, 0.0, 1.0)
    if kind == "csv":
        require(rest != "", "speed_profile", spec, "csv: needs a file, csv:PATH")
        times, speeds = _read_csv(Path(rest), spec)
        return np.interp(t, times, speeds)
    raise ConfigError("speed_profile", spec, f"unknown profile; expected {HELP}")


def distance_m(speeds_kmh_at_steps: np.ndarray, dt: float) -> np.ndarray:
    """Distance driven at each sample (0 at the first), trapezoid rule over the speeds."""
    v = np.asarray(speeds_kmh_at_steps, float) / 3.6
    return np.concatenate(([0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * dt)))
