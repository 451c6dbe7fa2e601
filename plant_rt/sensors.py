"""Sensor model: the paper's three outputs through noise, bias, ADC range and resolution.

Noise is white and Gaussian per sample (seeded); the ADC clips to +-full scale (and flags it)
and rounds to its resolution. The same standard deviations and resolutions are what the
controller's Kalman filter takes as its measurement noise R.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from typing import Any

import numpy as np

from suspension_hil import kernel
from suspension_hil.config import finite, require
from suspension_hil.kernel import Rows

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


class Sensors(Rows):
    """Turns the true outputs into what the ADCs read; counts clipped samples per channel.

    Noise is drawn in blocks (the same sequence as one draw per sample) so the per-sample
    work is a few float operations (suspension_hil.kernel.sensors_measure).
    """

    BLOCK = 4096
    PARAM_FIELDS = (slice(kernel.P_BIAS, kernel.P_LSB + 3),)
    STATE_FIELDS = (slice(kernel.S_CLIPPED, kernel.S_CLIPPED + 3),)

    def __init__(self, config: SensorConfig, seed: int):
        self.config = config
        ch = config.channels()
        self._std = np.array([c.noise_std for c in ch])
        self.param_row, self.state_row = kernel.plant_rows()
        self.param_row[kernel.P_BIAS:kernel.P_LSB + 3] = (*(c.bias for c in ch),
                                                         *(c.full_scale for c in ch),
                                                         *(c.lsb for c in ch))
        self._rng = np.random.default_rng(seed)
        self._noise = np.zeros((0, 3))
        self._next = 0

    @property
    def clipped(self) -> np.ndarray:
        """Samples clipped so far, per channel."""
        return self.state_row[kernel.S_CLIPPED:kernel.S_CLIPPED + 3].astype(np.int64)

    def next_noise(self) -> tuple[np.ndarray, int]:
        """This sample's noise: a block and its row (a new block drawn when one runs out)."""
        if self._next == len(self._noise):
            self._noise = self._rng.standard_normal((self.BLOCK, 3)) * self._std
            self._next = 0
        self._next += 1
        return self._noise, self._next - 1

    def measure(self, y_true: Any) -> tuple[tuple[float, float, float], int]:
        """What the ADCs read of `y_true`, and the clip flags of this sample (bit i: channel i
        clipped)."""
        noise, j = self.next_noise()
        y0, y1, y2 = (float(v) for v in y_true)
        return kernel.sensors_measure(self.param_row, self.state_row, y0, y1, y2,
                                      noise, j)
