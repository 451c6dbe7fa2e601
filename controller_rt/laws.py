"""Control laws as pure objects: `step(x, innovation) -> force` with no I/O and no clock.

`x` is the Kalman estimate of the state at the instant the command will take effect (one
sample ahead: the plant applies a command on its next cycle); `innovation` is the filter's
y - C x[k|k-1] - D u, the measured part eq 19 needs. Laws that adapt or integrate keep that
state themselves and expose `sigma` and `k_hat` for traces (NaN where they have none).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from controller_rt.fuzzy import FuzzySwitching
from suspension_hil.config import finite, require


@runtime_checkable
class Law(Protocol):
    """The contract of every control law, built-in or a plugin's (controller_rt.plugins).

    Optional: `sigma` and `k_hat` (floats the traces show, NaN where a law has none),
    `signals` (a plugin's own named floats), `airborne` (set each cycle to whether the Kalman
    filter has the wheel off the road, for a law that holds its integrator then)."""

    def reset(self) -> None:
        """Back to the state of a fresh start (the node calls it when its estimator restarts)."""

    def step(self, x: np.ndarray, innovation: np.ndarray) -> float:
        """The force in N from the estimate `x` at the instant the command acts and the
        filter's innovation (body_acc, susp_travel, tyre_defl measured minus predicted)."""


@runtime_checkable
class PreviewLaw(Law, Protocol):
    """A law that reads the road ahead: the Controller feeds it each cycle's preview height
    and vehicle speed before it steps, and its filter predicts with the road it reports."""

    def push_preview(self, height: float, speed_kmh: float) -> None: ...

    def road_velocity_now(self) -> float | None: ...


class Passive:
    """No actuator force: the passive spring and damper alone."""

    sigma = math.nan
    k_hat = math.nan

    def reset(self) -> None:
        pass

    def step(self, x: Any, innovation: Any) -> float:
        return 0.0


class StateFeedback:
    """u = -K x (LQR and its comfort-weighted variant)."""

    sigma = math.nan
    k_hat = math.nan

    def __init__(self, K: np.ndarray):
        self.K = np.asarray(K, float).ravel()
        self._k = tuple(self.K.tolist())

    def reset(self) -> None:
        pass

    def step(self, x: Any, innovation: Any) -> float:
        k0, k1, k2, k3 = self._k
        return -(k0 * x[0] + k1 * x[1] + k2 * x[2] + k3 * x[3])  # type: ignore[no-any-return]


class Skyhook:
    """u = -c_sky * body velocity: a damper to an inertial reference."""

    sigma = math.nan
    k_hat = math.nan

    def __init__(self, c_sky_n_s_per_m: float):
        self.c_sky = c_sky_n_s_per_m

    def reset(self) -> None:
        pass

    def step(self, x: Any, innovation: Any) -> float:
        return -self.c_sky * x[1]  # type: ignore[no-any-return]


@dataclass(frozen=True)
class AdaptationConfig:
    """The adaptive gain k_hat of eq 24, literal or bounded.

    Literal (bounded = false): dk/dt = |sigma|/gamma, which only grows. Bounded: no growth
    inside a dead zone |sigma| < dead_zone * phi, leakage pulling k_hat back to k0, and a cap.
    """

    gamma: float = 1.0
    k0: float = 0.05
    bounded: bool = False
    dead_zone: float = 0.5        # fraction of the boundary layer phi
    leakage_per_s: float = 0.5
    k_max: float = 1.0

    def __post_init__(self) -> None:
        finite("gamma", self.gamma, positive=True)
        finite("k0", self.k0, nonneg=True)
        finite("dead_zone", self.dead_zone, nonneg=True)
        finite("leakage_per_s", self.leakage_per_s, nonneg=True)
        finite("k_max", self.k_max, positive=True)
        require(self.k_max >= self.k0, "k_max", self.k_max, f"must be >= k0 ({self.k0})")


class Fapismc:
    """Fuzzy adaptive PI sliding-mode control, eqs 13, 19, 24, 25-28, in discrete time.

    sigma = alpha1 x + alpha2 I, with I += dt x (eq 13). The equivalent control makes the
    predicted sigma stand still: alpha1 (Ad - I4) x + dt alpha2 x + alpha1 Bd u_eq = -c, where c is
    the innovation term dt alpha1 L (y - D u - C x) of eq 19 (its unmeasurable alpha1 L C x
    replaced by the measured y - D u) when `innovation_gain` is given, else 0. The switching
    part (alpha1 Bd)^-1 dt k_hat u_fs (eq 25) then moves sigma by dt k_hat u_fs per step.

    `force_limit` (anti-windup; None is the paper's law): while the command is beyond the
    actuator's limit, or the filter has the wheel off the road (`airborne`, which the
    controller sets), k_hat stays and the surface is anchored anew at the state: the integral
    is set so that sigma = 0, an integral sliding surface's own start. A wheel in flight, or a
    bump the force cannot follow, drives sigma far from 0; an integral that remembers it makes
    the law chase the trajectory the car would have had, at its limit, long after the cause is
    gone (seen: +3000 N for seconds after one bump).
    """

    def __init__(self, alpha1: Any, alpha2: Any, Ad: np.ndarray, Bd: np.ndarray, dt: float,
                 phi: float, w: float, adaptation: AdaptationConfig,
                 innovation_gain: np.ndarray | None = None,
                 force_limit: float | None = None) -> None:
        self.alpha1 = np.asarray(alpha1, float)
        self.force_limit = force_limit
        self.airborne = False
        self.alpha2 = np.asarray(alpha2, float)
        self.dt = dt
        self.phi = phi
        self.adapt = adaptation
        self.fuzzy = FuzzySwitching(phi, w)
        a1b = float(self.alpha1 @ Bd)
        require(abs(a1b) > 1e-12, "alpha1", list(alpha1), "alpha1 * B must be invertible")
        self._inv_a1b = 1.0 / a1b
        # One product gives the three numbers a step needs: alpha1 x, dt alpha2 x (the
        # integral's increment, kept only as its projection alpha2 I) and the row of the
        # equivalent control alpha1 (Ad - I) x + dt alpha2 x.
        eq_row = self.alpha1 @ (Ad - np.eye(len(Bd))) + dt * self.alpha2
        self._rows = tuple(tuple(r) for r in np.vstack([self.alpha1, dt * self.alpha2,
                                                        eq_row]).tolist())
        self._innov_row = None if innovation_gain is None else tuple(
            (dt * (self.alpha1 @ innovation_gain)).tolist())
        self.reset()

    def reset(self) -> None:
        self.integral_term = 0.0   # alpha2 * integral of x
        self.k_hat = self.adapt.k0
        self.sigma = self._a1x = 0.0

    def step(self, x: Any, innovation: Any) -> float:
        u, d_integral = self._command(x, innovation)
        self._advance(u, d_integral)
        return u

    def _command(self, x: Any, innovation: Any) -> tuple[float, float]:
        """The command and the integral's increment; sigma is kept for the trace."""
        x0, x1, x2, x3 = x
        a1x, d_integral, c = (r0 * x0 + r1 * x1 + r2 * x2 + r3 * x3
                              for r0, r1, r2, r3 in self._rows)
        sigma = a1x + self.integral_term
        self.sigma, self._a1x = sigma, a1x
        if self._innov_row is not None:
            l0, l1, l2 = self._innov_row
            c += l0 * innovation[0] + l1 * innovation[1] + l2 * innovation[2]
        return self._inv_a1b * (-c + self.dt * self.k_hat * self.fuzzy(sigma)), d_integral

    def _advance(self, u: float, d_integral: float) -> None:
        """Adapt and integrate, unless `u` is beyond the limit (anti-windup: anchor anew)."""
        limit = self.force_limit
        if limit is not None and (self.airborne or not -limit <= u <= limit):
            self.integral_term = -self._a1x
            return
        self._adapt(self.sigma)
        self.integral_term += d_integral

    def _adapt(self, sigma: float) -> None:
        a = self.adapt
        if not a.bounded:
            self.k_hat += self.dt * abs(sigma) / a.gamma
            return
        grow = abs(sigma) / a.gamma if abs(sigma) > a.dead_zone * self.phi else 0.0
        self.k_hat += self.dt * (grow - a.leakage_per_s * (self.k_hat - a.k0))
        self.k_hat = min(max(self.k_hat, 0.0), a.k_max)
