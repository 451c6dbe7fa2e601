"""Sensor model: the paper's three outputs through noise, bias, ADC range and resolution.

Noise is white and Gaussian per sample (seeded); the ADC clips to +-full scale (and flags it)
and rounds to its resolution. The same standard deviations and resolutions are what the
controller's Kalman filter takes as its measurement noise R.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from typing import Any

import numpy as np

from suspension_hil.config import finite, require

CHANNELS = ("body_acc", "susp_travel", "tyre_defl")
UNITS = ("m/s^2", "m", "m")


@dataclass(frozen=True)
class ChannelConfig:
    noise_std: float   # white noise standard deviation per sample, channel unit
    bias: float        # constant offset, channel unit
    full_scale: float  # ADC range is +-full_scale, channel unit
    bits: int          # ADC resolution

    def __post_init__(self) -> None:
        finite("noise_std", self.noise_std, nonneg=True)
        finite("bias", self.bias)
        finite("full_scale", self.full_scale, positive=True)
        require(isinstance(self.bits, int) and 2 <= self.bits <= 32, "bits", self.bits,
                "must be an integer from 2 to 32")

    @property
    def lsb(self) -> float:
        """One ADC step in the channel's unit."""
        return float(2.0 * self.full_scale / 2 ** self.bits)

    @property
    def variance(self) -> float:
        """Noise variance plus the quantization's lsb^2/12, for the Kalman filter's R."""
        return self.noise_std ** 2 + self.lsb ** 2 / 12.0


@dataclass(frozen=True)
class BodyAccChannel(ChannelConfig):
    """MEMS accelerometer on the body: +-50 m/s^2 (about 5 g), 16 bit."""

    noise_std: float = 0.05
    bias: float = 0.0
    full_scale: float = 50.0
    bits: int = 16


@dataclass(frozen=True)
class TravelChannel(ChannelConfig):
    """Suspension stroke sensor: +-0.2 m, 16 bit."""

    noise_std: float = 5e-4
    bias: float = 0.0
    full_scale: float = 0.2
    bits: int = 16


@dataclass(frozen=True)
class TyreChannel(ChannelConfig):
    """Tyre deflection (the paper measures it; on a car it is estimated): +-0.1 m, 16 bit."""

    noise_std: float = 2e-4
    bias: float = 0.0
    full_scale: float = 0.1
    bits: int = 16


@dataclass(frozen=True)
class SensorConfig:
    body_acc: BodyAccChannel = field(default_factory=BodyAccChannel)
    susp_travel: TravelChannel = field(default_factory=TravelChannel)
    tyre_defl: TyreChannel = field(default_factory=TyreChannel)

    def channels(self) -> tuple[ChannelConfig, ChannelConfig, ChannelConfig]:
        return self.body_acc, self.susp_travel, self.tyre_defl

    def variances(self) -> np.ndarray:
        return np.array([c.variance for c in self.channels()])


class Sensors:
    """Turns the true outputs into what the ADCs read; counts clipped samples per channel.

    Noise is drawn in blocks (the same sequence as one draw per sample) so the per-sample
    work is a few float operations.
    """

    BLOCK = 4096

    def __init__(self, config: SensorConfig, seed: int):
        self.config = config
        ch = config.channels()
        self._std = np.array([c.noise_std for c in ch])
        self._bias = [c.bias for c in ch]
        self._fs = [c.full_scale for c in ch]
        self._lsb = [c.lsb for c in ch]
        self._rng = np.random.default_rng(seed)
        self._noise: list[list[float]] = []
        self._next = 0
        self.clipped = np.zeros(3, dtype=np.int64)

    def measure(self, y_true: Any) -> tuple[tuple[float, float, float], int]:
        """What the ADCs read of `y_true`, and the clip flags of this sample (bit i: channel i
        clipped)."""
        if self._next == len(self._noise):
            self._noise = (self._rng.standard_normal((self.BLOCK, 3)) * self._std).tolist()
            self._next = 0
        noise = self._noise[self._next]
        self._next += 1
        y_true = y_true.tolist() if isinstance(y_true, np.ndarray) else y_true
        out = [0.0, 0.0, 0.0]
        flags = 0
        for i in range(3):
            y = y_true[i] + self._bias[i] + noise[i]
            fs = self._fs[i]
            if y > fs or y < -fs:
                self.clipped[i] += 1
                flags |= 1 << i
                y = fs if y > 0 else -fs
            out[i] = round(y / self._lsb[i]) * self._lsb[i]
        return (out[0], out[1], out[2]), flags
