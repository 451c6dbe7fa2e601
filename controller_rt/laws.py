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
from suspension_hil import kernel
from suspension_hil.kernel import Rows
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


class BuiltinLaw(Rows):
    """A built-in law: its numbers are fields of the controller's rows and its step is the
    compiled suspension_hil.kernel.law_step, the one the controller's cycle inlines."""

    PARAM_FIELDS = (slice(kernel.C_LAW, kernel.CONTROLLER_PARAMS),)
    STATE_FIELDS = (slice(kernel.INTEGRAL, kernel.CONTROLLER_STATE),)
    KIND = kernel.PASSIVE
    airborne = False        # the filter's wheel is off the road (set by the controller)

    def __init__(self) -> None:
        self.param_row, self.state_row = kernel.controller_rows()
        self.param_row[kernel.C_LAW] = self.KIND

    @property
    def sigma(self) -> float:
        return float(self.state_row[kernel.SIGMA])

    @property
    def k_hat(self) -> float:
        return float(self.state_row[kernel.K_HAT])

    def reset(self) -> None:
        pass

    def step(self, x: Any, innovation: Any) -> float:
        return float(kernel.law_step(self.param_row, self.state_row, float(x[0]), float(x[1]),
                                     float(x[2]), float(x[3]), float(innovation[0]),
                                     float(innovation[1]), float(innovation[2]),
                                     self.airborne))


class Passive(BuiltinLaw):
    """No actuator force: the passive spring and damper alone."""


class StateFeedback(BuiltinLaw):
    """u = -K x (LQR and its comfort-weighted variant)."""

    KIND = kernel.FEEDBACK

    def __init__(self, K: np.ndarray):
        super().__init__()
        self.K = np.asarray(K, float).ravel()
        self.param_row[kernel.C_FEEDBACK:kernel.C_FEEDBACK + 4] = self.K


class Skyhook(BuiltinLaw):
    """u = -c_sky * body velocity: a damper to an inertial reference."""

    KIND = kernel.SKYHOOK

    def __init__(self, c_sky_n_s_per_m: float):
        super().__init__()
        self.c_sky = c_sky_n_s_per_m
        self.param_row[kernel.C_FEEDBACK + 1] = c_sky_n_s_per_m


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


class Fapismc(BuiltinLaw):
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

    KIND = kernel.FAPISMC

    def __init__(self, alpha1: Any, alpha2: Any, Ad: np.ndarray, Bd: np.ndarray, dt: float,
                 phi: float, w: float, adaptation: AdaptationConfig,
                 innovation_gain: np.ndarray | None = None,
                 force_limit: float | None = None) -> None:
        super().__init__()
        self.alpha1 = np.asarray(alpha1, float)
        self.force_limit = force_limit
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
        p = self.param_row
        p[kernel.C_SURFACE:kernel.C_SURFACE + 12] = np.concatenate(
            [self.alpha1, dt * self.alpha2, eq_row])
        if innovation_gain is not None:
            p[kernel.C_INNOVATION:kernel.C_INNOVATION + 3] = dt * (self.alpha1 @ innovation_gain)
        a = adaptation
        fields = dict(inv_a1b=self._inv_a1b, dt=dt, phi=phi, w=w, gamma=a.gamma, k0=a.k0,
                      dead_zone=a.dead_zone, leakage_per_s=a.leakage_per_s, k_max=a.k_max,
                      bounded=float(a.bounded), innovation_term=float(innovation_gain is not None),
                      anti_windup=float(force_limit is not None),
                      anti_windup_limit=force_limit if force_limit is not None else math.inf)
        p[kernel.C_SMC:kernel.CONTROLLER_PARAMS] = [fields[n] for n in kernel.SMC_FIELDS]
        self.reset()

    @property
    def k_hat(self) -> float:
        return float(self.state_row[kernel.K_HAT])

    @k_hat.setter
    def k_hat(self, value: float) -> None:
        self.state_row[kernel.K_HAT] = value

    @property
    def integral_term(self) -> float:
        """alpha2 times the integral of x."""
        return float(self.state_row[kernel.INTEGRAL])

    @integral_term.setter
    def integral_term(self, value: float) -> None:
        self.state_row[kernel.INTEGRAL] = value

    def reset(self) -> None:
        s = self.state_row
        s[kernel.INTEGRAL] = s[kernel.SIGMA] = s[kernel.A1X] = 0.0
        s[kernel.K_HAT] = self.adapt.k0

    def _command(self, x: Any, innovation: Any) -> tuple[float, float]:
        """The command and the integral's increment; sigma is kept for the trace."""
        return kernel.smc_command(self.param_row, self.state_row,
                                  float(x[0]), float(x[1]), float(x[2]), float(x[3]),
                                  float(innovation[0]), float(innovation[1]),
                                  float(innovation[2]))

    def _advance(self, u: float, d_integral: float) -> None:
        """Adapt and integrate, unless `u` is beyond the limit (anti-windup: anchor anew)."""
        kernel.smc_advance(self.param_row, self.state_row, u, d_integral, self.airborne)
