"""Road profiles as height over time: the paper's bump, ISO 8608 random roads, step, sine.

A road is described by a short spec string (`bump`, `iso8608:C`, `step:0.05`, `sine:0.01:1.5`)
and turned into sampled heights on the plant's time grid once, before any loop runs.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from suspension_hil.config import ConfigError, finite, require, within
from suspension_hil.vehicle.iso8608 import ISO_BAND, iso_gd_n0, iso_psd

ISO_DX = 0.01                # spatial grid, m (fixed, so a seed gives one road at any rate)
ISO_POINTS = 2 ** 20         # 10.5 km of road before it repeats


@lru_cache(maxsize=8)
def iso_profile(road_class: str, seed: int, waviness: float = 2.0) -> np.ndarray:
    """Heights (m) on the fixed spatial grid ISO_DX: harmonic synthesis, seeded phases.

    Each bin of the band gets the amplitude that gives exactly Gd(n) and a uniform phase,
    so the PSD of the profile is the class's by construction.
    """
    n = np.fft.rfftfreq(ISO_POINTS, ISO_DX)
    dn = n[1]
    band = (n >= ISO_BAND[0]) & (n <= ISO_BAND[1])
    amp = np.zeros_like(n)
    amp[band] = np.sqrt(2.0 * iso_psd(n[band], road_class, waviness) * dn)
    phase = np.random.default_rng(seed).uniform(0.0, 2 * np.pi, n.size)
    spectrum = 0.5 * ISO_POINTS * amp * np.exp(1j * phase)
    return np.fft.irfft(spectrum, ISO_POINTS)


@dataclass(frozen=True)
class RoadSpec:
    """A parsed road: kind and its numbers (SI units)."""

    kind: str
    speed_mps: float
    seed: int = 0
    road_class: str = "C"
    height_m: float = 0.1       # bump height A / step height / sine amplitude
    length_m: float = 2.5       # bump length L
    start_s: float = 0.5        # bump or step start
    frequency_hz: float = 1.0   # sine

    def heights(self, t: np.ndarray) -> np.ndarray:
        """Road height zr(t) in m at the times `t` (s)."""
        t = np.asarray(t, float)
        if self.kind == "bump":
            end = self.start_s + self.length_m / self.speed_mps
            phase = 2 * np.pi * self.speed_mps / self.length_m * (t - self.start_s)
            inside = (t >= self.start_s) & (t <= end)
            return np.where(inside, 0.5 * self.height_m * (1 - np.cos(phase)), 0.0)
        if self.kind == "iso8608":
            z = iso_profile(self.road_class, self.seed)
            x = (self.speed_mps * t) / ISO_DX
            i = np.floor(x).astype(np.int64)
            frac = x - i
            return np.asarray(z[i % ISO_POINTS] * (1 - frac) + z[(i + 1) % ISO_POINTS] * frac)
        if self.kind == "step":
            return np.where(t >= self.start_s, self.height_m, 0.0)
        if self.kind == "sine":
            return np.asarray(self.height_m * np.sin(2 * np.pi * self.frequency_hz * t))
        raise ConfigError("road", self.kind, "unknown road kind")

    def heights_at(self, x: np.ndarray) -> np.ndarray:
        """Road height in m at the distances `x` (m) from the start: the road laid out in
        space, for a car whose speed varies (plant_rt.speed). The bump and the step begin
        where a car at `speed_mps` (the profile's first speed) is at `start_s`; a sine is a
        vibration in time, not a road, and has no layout."""
        x = np.asarray(x, float)
        start = self.start_s * self.speed_mps
        if self.kind == "bump":
            inside = (x >= start) & (x <= start + self.length_m)
            return np.where(inside, 0.5 * self.height_m
                            * (1 - np.cos(2 * np.pi * (x - start) / self.length_m)), 0.0)
        if self.kind == "iso8608":
            z = iso_profile(self.road_class, self.seed)
            g = x / ISO_DX
            i = np.floor(g).astype(np.int64)
            frac = g - i
            return np.asarray(z[i % ISO_POINTS] * (1 - frac) + z[(i + 1) % ISO_POINTS] * frac)
        if self.kind == "step":
            return np.where(x >= start, self.height_m, 0.0)
        raise ConfigError("road", self.kind, "is defined in time (a frequency in Hz), so a "
                          "speed profile cannot lay it out in space; use a constant speed")


MAX_SPEED_KMH = 400.0              # faster than any road vehicle; the road's arrays stay finite
ROAD_HELP = ("bump | bump:HEIGHT_M:LENGTH_M | iso8608:CLASS (A-H) | step:HEIGHT_M (negative: down) | "
             "sine:AMPLITUDE_M:FREQUENCY_HZ")


def parse_road(spec: str, speed_kmh: float, seed: int) -> RoadSpec:
    """Turn `iso8608:C` and friends into a RoadSpec, or a ConfigError naming `road`."""
    require(isinstance(spec, str) and spec != "", "road", spec, f"must be one of {ROAD_HELP}")
    within("speed_kmh", speed_kmh, 0.0, MAX_SPEED_KMH, "km/h", open_low=True)
    kind, *args = spec.split(":")
    v = speed_kmh / 3.6

    def numbers(count: int, signed: bool = False) -> list[float]:
        require(len(args) <= count, "road", spec, f"too many fields; expected {ROAD_HELP}")
        out = []
        for a in args:
            try:
                out.append(float(a))
            except ValueError:
                raise ConfigError("road", spec, f"{a!r} is not a number") from None
            finite("road", out[-1], positive=not signed)
            require(out[-1] != 0, "road", spec, "a step of 0 m is no step")
        return out

    def sized(vals: list[float], names_limits: tuple[tuple[str, float, str], ...]) -> list[float]:
        for v, (what, hi, unit) in zip(vals, names_limits):
            require(abs(v) <= hi, "road", spec, f"{what} {v:g} {unit} is beyond {hi:g} {unit}")
        return vals

    if kind == "bump":
        vals = sized(numbers(2) + [0.1, 2.5][len(args):], (("height", 1.0, "m"),
                                                           ("length", 1000.0, "m")))
        return RoadSpec("bump", v, seed, height_m=vals[0], length_m=vals[1])
    if kind == "iso8608":
        require(len(args) == 1, "road", spec, "iso8608 needs a class, e.g. iso8608:C")
        iso_gd_n0(args[0])
        return RoadSpec("iso8608", v, seed, road_class=args[0])
    if kind == "step":
        # a step up, or down (a negative height: a kerb down, where a wheel can leave the road)
        vals = sized(numbers(1, signed=True) + [0.05][len(args):], (("height", 1.0, "m"),))
        return RoadSpec("step", v, seed, height_m=vals[0])
    if kind == "sine":
        vals = sized(numbers(2) + [0.01, 1.0][len(args):], (("amplitude", 1.0, "m"),
                                                            ("frequency", 1000.0, "Hz")))
        return RoadSpec("sine", v, seed, height_m=vals[0], frequency_hz=vals[1])
    raise ConfigError("road", spec, f"unknown road; expected {ROAD_HELP}")
