"""PreviewFrame: the preview sensor's readings on the bus, four plant cycles to a frame; and
VehicleSpeed, the speed they are placed on the road by.

The sensor reads once per plant cycle; a frame per reading would add a third 1-kHz frame and
take the contract to 81 % of 500 kbit/s. Four 12-bit heights (0.1 mm, +-0.2 m: ISO 8608 B-D
and the paper's bump) with a valid bit each fill the 6 bytes past the E2E header, so the frame
goes every fourth cycle and adds 6.75 % (docs/preview.md). The plant sends it just before
SensorFrame k, k a multiple of four, with the readings of cycles k..k+3; the controller takes
one reading per sensor frame from the last accepted preview frame (`PreviewQueue`).
"""
from __future__ import annotations

from typing import Mapping, Sequence

import math

SAMPLES = 4                                           # readings per frame (the DBC's)
HEIGHTS = tuple(f"PreviewHeight{i}" for i in range(SAMPLES))


def preview_values(readings: Sequence[float], height_range: tuple[float, float]
                   ) -> dict[str, float]:
    """PreviewFrame's signals from up to SAMPLES readings (NaN: a dropout). A reading beyond
    the signal's range is sent invalid, not clamped: a clamped height is a false road."""
    lo, hi = height_range
    values, valid = dict.fromkeys(HEIGHTS, 0.0), 0
    for i, h in enumerate(readings):
        if lo <= h <= hi:                # False for NaN
            values[HEIGHTS[i]] = h
            valid |= 1 << i
    values["PreviewValid"] = valid
    return values


def preview_readings(values: Mapping[str, float]) -> list[float]:
    """The readings of a decoded PreviewFrame, NaN where its valid bit is clear."""
    valid = int(values["PreviewValid"])
    return [values[name] if valid >> i & 1 else math.nan for i, name in enumerate(HEIGHTS)]


def speed_values(reading: float) -> dict[str, float]:
    """VehicleSpeed's signals from a reading in km/h (NaN: the sensor has none)."""
    if reading == reading:
        return {"VehicleSpeed": reading, "SpeedValid": 1}
    return {"VehicleSpeed": 0.0, "SpeedValid": 0}


class SpeedReading:
    """The controller's side of VehicleSpeed: the reading of the last accepted frame, handed to
    the next sensor cycle once (NaN at the others), as offline the plant's sample carries it."""

    def __init__(self) -> None:
        self._reading = math.nan
        self.frames = 0                   # VehicleSpeed frames taken
        self.invalid = 0                  # of them, frames the sensor marked invalid

    def put(self, values: Mapping[str, float]) -> None:
        self.frames += 1
        if values["SpeedValid"]:
            self._reading = float(values["VehicleSpeed"])
        else:
            self.invalid += 1
            self._reading = math.nan

    def take(self) -> float:
        r, self._reading = self._reading, math.nan
        return r


class PreviewQueue:
    """The controller's side: the readings of the last accepted preview frame, handed out one
    per sensor cycle in order; NaN when none is left (a lost or invalid frame, which the law
    holds over). A new frame replaces what is left of the old one."""

    def __init__(self) -> None:
        self._readings: list[float] = []
        self._next = 0                    # the next reading of the frame to hand out
        self.frames = 0                   # preview frames taken
        self.readings_missing = 0         # sensor cycles that had no reading

    def put(self, readings: list[float]) -> None:
        self._readings, self._next = readings, 0
        self.frames += 1

    def take(self) -> float:
        i = self._next
        if i < len(self._readings):
            self._next = i + 1
            h = self._readings[i]
            self.readings_missing += h != h
            return h
        self.readings_missing += 1
        return math.nan

    def clear(self) -> None:
        self._next = len(self._readings)
