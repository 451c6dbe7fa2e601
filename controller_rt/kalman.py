"""Discrete steady-state Kalman filter for the controller rate (paper section 3, discretised).

Why steady state: the rates are fixed, the model is linear and time-invariant, so the Riccati
recursion converges to one gain within a second; solving it once keeps the per-step cost to a
few multiply-adds, the same on every cycle. A missing measurement (`update(None, ...)`) carries
the prediction forward, as filterpy's `update(None)` does.

Noise model (the paper gives neither G, Q nor R; its eq 12 means G Q G^T):
- Process: G = B1 and w = road velocity, which is white for ISO 8608 roads of waviness 2 with
  intensity q = 2 pi^2 n0^2 Gd(n0) V (suspension_hil.vehicle.iso8608). Qd = int_0^dt e^{A s} B1 q B1^T e^{A^T s} ds
  (Van Loan), plus Bd sigma_F^2 Bd^T for force the model does not know (actuator error, payload).
- Measurement: R = diag(noise_std^2 + lsb^2/12) from the sensor model's datasheet numbers.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from suspension_hil.designs import expm, solve_discrete_are
from suspension_hil.vehicle.model import (DiscreteModel, QuarterCarParams, StateSpace,
                                          contact_correction, static_tyre_load)


def process_noise(ss: StateSpace, dt: float, road_intensity: float, force_std_n: float,
                  Bd: np.ndarray) -> np.ndarray:
    """Qd for one step of length dt (Van Loan's method), see the module docstring."""
    n = ss.A.shape[0]
    G = ss.B1.reshape(n, 1)
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = -ss.A
    M[:n, n:] = G @ G.T * road_intensity
    M[n:, n:] = ss.A.T
    E = expm(M * dt)
    Phi = E[n:, n:].T
    Qd = Phi @ E[:n, n:]
    Qd = 0.5 * (Qd + Qd.T)
    return np.asarray(Qd + np.outer(Bd, Bd) * force_std_n ** 2)


class KalmanFilter:
    """x[k|k] from y[k]; the force applied during the step is known to the filter.

    Designed with numpy and scipy once; stepped in plain floats (the estimate and the innovation
    are tuples), since after a 1 ms sleep a numpy call costs far more than its arithmetic."""

    def __init__(self, model: DiscreteModel, Qd: np.ndarray, R: np.ndarray,
                 contact: QuarterCarParams | None = None):
        """`contact`: the nominal car whose tyre cannot pull; its prediction then lets the
        wheel leave the road as the plant's does (vehicle.model.contact_correction). A linear
        tyre there would read a wheel in flight as a body and a wheel moving together, a
        velocity the measurements hardly show, and every law would act on it for seconds."""
        self.model = model
        A, C = model.Ad, model.C
        self.P_prior = solve_discrete_are(A.T, C.T, Qd, R)
        S = C @ self.P_prior @ C.T + R
        self.K = self.P_prior @ C.T @ np.linalg.inv(S)
        self.P_post = (np.eye(A.shape[0]) - self.K @ C) @ self.P_prior
        self._out = tuple((*c, d) for c, d in zip(C.tolist(), model.D.tolist()))
        self._gain = tuple(tuple(row) for row in self.K.tolist())
        self._step = tuple((*a, b) for a, b in zip(A.tolist(), model.Bd.tolist()))
        self._road = tuple(model.Ed.tolist())
        self._contact = None
        if contact is not None:
            fs = static_tyre_load(contact)
            self._contact = ((contact.kt_n_per_m / fs, contact.ct_n_s_per_m / fs, fs, True),
                             tuple(model.Gd.tolist()))  # type: ignore[union-attr]
        self.reset()

    def reset(self, x0: Any = None) -> None:
        self.x = (0.0, 0.0, 0.0, 0.0) if x0 is None else tuple(float(v) for v in x0)
        self.innovation = (0.0, 0.0, 0.0)
        self.airborne = False        # the last prediction had the wheel off the road

    def predict(self, force: float, road_velocity: float | None = None) -> tuple[float, ...]:
        """x[k+1|k] for `force` held over the step; the road's velocity over it is zero mean,
        or `road_velocity` where a preview knows it."""
        x0, x1, x2, x3 = self.x
        self.x = tuple(a0 * x0 + a1 * x1 + a2 * x2 + a3 * x3 + b * force
                       for a0, a1, a2, a3, b in self._step)
        if road_velocity is not None:
            self.x = tuple(xi + e * road_velocity for xi, e in zip(self.x, self._road))
        if self._contact is not None:
            ratio, gd = self._contact
            g = contact_correction(x2, x3, road_velocity or 0.0, *ratio)
            self.airborne = g != 0.0
            if g:
                self.x = tuple(xi + gi * g for xi, gi in zip(self.x, gd))
        return self.x

    def update(self, y: Any, force: float) -> tuple[float, ...]:
        """Correct with y[k] measured while `force` acted; None keeps the prediction."""
        if y is None:
            self.innovation = (0.0, 0.0, 0.0)
            return self.x
        x0, x1, x2, x3 = self.x
        e0, e1, e2 = self.innovation = tuple(
            yi - (c0 * x0 + c1 * x1 + c2 * x2 + c3 * x3 + d * force)
            for yi, (c0, c1, c2, c3, d) in zip(y, self._out))
        self.x = tuple(xi + k0 * e0 + k1 * e1 + k2 * e2
                       for xi, (k0, k1, k2) in zip(self.x, self._gain))
        return self.x
