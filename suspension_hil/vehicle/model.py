"""Quarter-car active suspension (paper eq 1-5), continuous and exactly discretised.

State x = [zs - zu, dzs/dt, zu - zr, dzu/dt] (suspension deflection m, body velocity m/s,
tyre deflection m, wheel velocity m/s); input u = actuator force (N, pushing the body up and
the wheel down); disturbance w = road velocity dzr/dt (m/s).

The three measured outputs follow eq (4)-(5) with the label corrected: y1 is body
*acceleration* (C's first row equals A's second row, D = [1/ms, 0, 0]), y2 suspension
deflection, y3 tyre deflection.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from suspension_hil.config import finite, within
from suspension_hil.designs import expm

GRAVITY = 9.81  # m/s^2


# what any road vehicle's quarter car lies within (a motorbike's to a truck's, generously)
PHYSICAL_RANGES = {"ms_kg": (0.0, 20_000.0, "kg"), "mu_kg": (0.0, 5_000.0, "kg"),
                   "ks_n_per_m": (0.0, 1e7, "N/m"), "kt_n_per_m": (0.0, 1e8, "N/m"),
                   "cs_n_s_per_m": (0.0, 1e6, "N s/m"), "ct_n_s_per_m": (0.0, 1e5, "N s/m")}


@dataclass(frozen=True)
class QuarterCarParams:
    """Physical parameters; defaults are the paper's Table 2 with the unstated ct = 0."""

    ms_kg: float = 290.0       # sprung mass
    mu_kg: float = 59.0        # unsprung mass
    ks_n_per_m: float = 16812.0   # suspension spring
    kt_n_per_m: float = 190000.0  # tyre stiffness
    cs_n_s_per_m: float = 1000.0  # suspension damper
    ct_n_s_per_m: float = 0.0     # tyre damping (not in Table 2)

    def __post_init__(self) -> None:
        for name, (lo, hi, unit) in PHYSICAL_RANGES.items():
            within(name, getattr(self, name), lo, hi, unit, open_low=lo == 0 and name in (
                "ms_kg", "mu_kg", "ks_n_per_m", "kt_n_per_m"))

    def with_sprung_mass_scale(self, scale: float) -> "QuarterCarParams":
        """The same car carrying a payload: ms multiplied by `scale`."""
        within("sprung_mass_scale", scale, 0.0, 20.0, "(times ms)", open_low=True)
        return replace(self, ms_kg=self.ms_kg * scale)


@dataclass(frozen=True)
class StateSpace:
    """x' = A x + B u + B1 w,  y = C x + D u."""

    A: np.ndarray
    B: np.ndarray   # (4,)
    B1: np.ndarray  # (4,)
    C: np.ndarray   # (3, 4)
    D: np.ndarray   # (3,)
    G: np.ndarray | None = None   # (4,): an upward force on the wheel (the lifted tyre's)


def continuous_model(p: QuarterCarParams) -> StateSpace:
    """Eq (2)-(5) with B and B1 as eq (1) gives them (the printed B is garbled)."""
    ms, mu, ks, kt, cs, ct = (p.ms_kg, p.mu_kg, p.ks_n_per_m, p.kt_n_per_m,
                              p.cs_n_s_per_m, p.ct_n_s_per_m)
    A = np.array([
        [0.0, 1.0, 0.0, -1.0],
        [-ks / ms, -cs / ms, 0.0, cs / ms],
        [0.0, 0.0, 0.0, 1.0],
        [ks / mu, cs / mu, -kt / mu, -(cs + ct) / mu],
    ])
    B = np.array([0.0, 1.0 / ms, 0.0, -1.0 / mu])
    B1 = np.array([0.0, 0.0, -1.0, ct / mu])
    C = np.vstack([A[1], [1.0, 0, 0, 0], [0, 0, 1.0, 0]])
    D = np.array([1.0 / ms, 0.0, 0.0])
    G = np.array([0.0, 0.0, 0.0, 1.0 / mu])
    return StateSpace(A, B, B1, C, D, G)


def static_tyre_load(p: QuarterCarParams) -> float:
    """The load the tyre carries at rest, (ms + mu) g, N."""
    return (p.ms_kg + p.mu_kg) * GRAVITY


def tyre_load_ratio(p: QuarterCarParams, x: np.ndarray, road_velocity: "float | np.ndarray"
                    ) -> np.ndarray:
    """Signed dynamic tyre load over the static load, dF / F_static, per row of states `x`.

    dF = -(kt x3 + ct (x4 - dzr/dt)) is the tyre's extra push on the road (x3 = zu - zr > 0 is
    a tyre less compressed than at rest): positive compresses, negative unloads the tyre, and at
    -1 the load is gone: the wheel leaves the road (the linear tyre would pull it back; a real
    one cannot)."""
    x = np.asarray(x, float)
    df = -(p.kt_n_per_m * x[..., 2] + p.ct_n_s_per_m * (x[..., 3] - np.asarray(road_velocity)))
    return np.asarray(df / static_tyre_load(p))


TYRE_CONTACTS = ("unilateral", "linear")


@dataclass(frozen=True)
class DiscreteModel:
    """Zero-order-hold discretisation at period dt: x[k+1] = Ad x + Bd u + Ed w + Gd g."""

    dt: float
    Ad: np.ndarray
    Bd: np.ndarray
    Ed: np.ndarray
    C: np.ndarray
    D: np.ndarray
    Gd: np.ndarray | None = None


def discretise(ss: StateSpace, dt: float) -> DiscreteModel:
    """Exact ZOH of [A | B B1] via one matrix exponential of the augmented system, and of G
    (the wheel's contact force) by one of its own, so Ad, Bd and Ed keep their bits."""
    finite("dt", dt, positive=True)
    n = ss.A.shape[0]
    M = np.zeros((n + 2, n + 2))
    M[:n, :n] = ss.A
    M[:n, n] = ss.B
    M[:n, n + 1] = ss.B1
    E = expm(M * dt)
    MG = np.zeros((n + 1, n + 1))
    MG[:n, :n] = ss.A
    MG[:n, n] = ss.G if ss.G is not None else np.zeros(n)
    Gd = expm(MG * dt)[:n, n].copy()
    return DiscreteModel(dt, E[:n, :n], E[:n, n].copy(), E[:n, n + 1].copy(), ss.C, ss.D, Gd)
