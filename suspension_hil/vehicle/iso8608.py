"""ISO 8608 road roughness classes and what they mean for a vehicle at speed."""
from __future__ import annotations

import numpy as np

from suspension_hil.config import require

ISO_CLASSES = "ABCDEFGH"
ISO_N0 = 0.1                 # reference spatial frequency, cycle/m
ISO_GD_A = 16e-6             # class A geometric mean Gd(n0), m^3; each class is 4x the last
ISO_BAND = (0.011, 2.83)     # ISO 8608 spatial frequency band, cycle/m


def iso_gd_n0(road_class: str) -> float:
    """Gd(n0) in m^3 for an ISO 8608 class letter (A..H)."""
    require(isinstance(road_class, str) and len(road_class) == 1 and road_class in ISO_CLASSES,
            "road.class", road_class, f"must be one of {', '.join(ISO_CLASSES)}")
    return float(ISO_GD_A * 4 ** ISO_CLASSES.index(road_class))


def iso_psd(n: np.ndarray, road_class: str, waviness: float = 2.0) -> np.ndarray:
    """One-sided displacement PSD Gd(n) = Gd(n0) (n/n0)^-w, m^3."""
    return np.asarray(iso_gd_n0(road_class) * (np.asarray(n) / ISO_N0) ** (-waviness))


def road_velocity_intensity(road_class: str, speed_mps: float) -> float:
    """Two-sided PSD (m^2/s) of the road velocity dzr/dt, white for waviness 2.

    The one-sided temporal PSD of zr is Gd(f/V)/V; times (2 pi f)^2 it is the constant
    (2 pi n0)^2 Gd(n0) V. Halving gives the two-sided intensity q with E[w(t)w(s)] = q d(t-s).
    """
    return 0.5 * (2 * np.pi * ISO_N0) ** 2 * iso_gd_n0(road_class) * speed_mps
