"""Road preview sensor: the road height a look-ahead distance in front of the wheel.

Production active suspensions see the road ahead (a camera or lidar); the paper's plant has no
such sensor, and without one no feedback law can buy comfort without paying in road holding
(docs/preview.md). The sensor reads the profile at `look_ahead_m` ahead of the tyre
contact point at each plant cycle: that is the height the wheel meets look_ahead_m / speed
seconds later. It adds white noise and a bias, rounds to `lsb_m` (the resolution a bus frame
would carry) and loses whole frames of readings (`suspension_hil.can.preview.SAMPLES`, aligned
as the PreviewFrame groups them) with probability `dropout_rate`: the sensor's dropout, which
its frame reports as readings not valid. The defaults are the conditions of the preview targets.
"""
from __future__ import annotations

from dataclasses import dataclass

from typing import Any

import numpy as np

from suspension_hil.can.preview import SAMPLES
from suspension_hil.config import finite, require


@dataclass(frozen=True)
class PreviewConfig:
    enabled: bool = False
    look_ahead_m: float = 3.5
    noise_std_m: float = 0.002
    bias_m: float = 0.0
    lsb_m: float = 1e-4
    dropout_rate: float = 0.1         # of the frames of readings

    def __post_init__(self) -> None:
        require(isinstance(self.enabled, bool), "enabled", self.enabled, "must be true or false")
        finite("look_ahead_m", self.look_ahead_m, positive=True)
        finite("noise_std_m", self.noise_std_m, nonneg=True)
        finite("bias_m", self.bias_m)
        finite("lsb_m", self.lsb_m, positive=True)
        finite("dropout_rate", self.dropout_rate, nonneg=True)
        require(self.dropout_rate < 1, "dropout_rate", self.dropout_rate, "must be below 1")


def preview_heights(cfg: PreviewConfig, road: Any, speed_mps: float, dt: float, steps: int,
                    seed: int, distance_m: np.ndarray | None = None) -> np.ndarray:
    """What the sensor reads at each of `steps` cycles (NaN where its frame was lost): at
    constant `speed_mps`, or, given the distance driven at each cycle (a speed profile),
    look_ahead_m in front of where the car is."""
    rng = np.random.default_rng(seed)
    if distance_m is None:
        ahead = road.heights(np.arange(steps) * dt + cfg.look_ahead_m / speed_mps)
    else:
        ahead = road.heights_at(np.asarray(distance_m[:steps]) + cfg.look_ahead_m)
    h = ahead + cfg.bias_m + cfg.noise_std_m * rng.standard_normal(steps)
    h = np.round(h / cfg.lsb_m) * cfg.lsb_m
    frames = -(-steps // SAMPLES)
    lost = np.repeat(rng.random(frames) < cfg.dropout_rate, SAMPLES)[:steps]
    h[lost] = np.nan
    return np.asarray(h)
