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
from suspension_hil import kernel
from suspension_hil.kernel import Rows
from suspension_hil.vehicle.model import (DiscreteModel, QuarterCarParams, StateSpace,
                                          static_tyre_load)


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


class KalmanFilter(Rows):
    """x[k|k] from y[k]; the force applied during the step is known to the filter.

    Designed with numpy and scipy once; stepped by the compiled suspension_hil.kernel on its
    fields of the controller's rows (the estimate and the innovation read back as tuples)."""

    PARAM_FIELDS = (slice(kernel.C_OUT, kernel.C_LIMIT),)
    STATE_FIELDS = (slice(kernel.X_HAT, kernel.AIRBORNE + 1),)

    def __init__(self, model: DiscreteModel, Qd: np.ndarray, R: np.ndarray,
                 contact: QuarterCarParams | None = None):
        """`contact`: the nominal car whose tyre cannot pull; its prediction then lets the
        wheel leave the road as the plant's does (kernel.contact_correction). A linear
        tyre there would read a wheel in flight as a body and a wheel moving together, a
        velocity the measurements hardly show, and every law would act on it for seconds."""
        self.model = model
        A, C = model.Ad, model.C
        self.P_prior = solve_discrete_are(A.T, C.T, Qd, R)
        S = C @ self.P_prior @ C.T + R
        self.K = self.P_prior @ C.T @ np.linalg.inv(S)
        self.P_post = (np.eye(A.shape[0]) - self.K @ C) @ self.P_prior
        self.param_row, self.state_row = kernel.controller_rows()
        p = self.param_row
        for r in range(3):
            p[kernel.C_OUT + 5 * r:kernel.C_OUT + 5 * r + 4] = C[r]
            p[kernel.C_OUT + 5 * r + 4] = model.D[r]
        p[kernel.C_GAIN:kernel.C_GAIN + 12] = self.K.ravel()
        for r in range(4):
            p[kernel.C_STEP + 5 * r:kernel.C_STEP + 5 * r + 4] = A[r]
            p[kernel.C_STEP + 5 * r + 4] = model.Bd[r]
        p[kernel.C_ROAD:kernel.C_ROAD + 4] = model.Ed
        if contact is not None:
            fs = static_tyre_load(contact)
            p[kernel.C_CONTACT:kernel.C_CONTACT + 4] = (contact.kt_n_per_m / fs,
                                                        contact.ct_n_s_per_m / fs, fs, 1.0)
            p[kernel.C_GD:kernel.C_GD + 4] = model.Gd
        self.reset()

    @property
    def x(self) -> tuple[float, ...]:
        return tuple(self.state_row[kernel.X_HAT:kernel.X_HAT + 4].tolist())

    @property
    def innovation(self) -> tuple[float, ...]:
        return tuple(self.state_row[kernel.INNOVATION:kernel.INNOVATION + 3].tolist())

    @property
    def airborne(self) -> bool:
        """The last prediction had the wheel off the road."""
        return bool(self.state_row[kernel.AIRBORNE])

    def reset(self, x0: Any = None) -> None:
        s = self.state_row
        s[kernel.X_HAT:kernel.X_HAT + 4] = 0.0 if x0 is None else [float(v) for v in x0]
        s[kernel.INNOVATION:kernel.AIRBORNE + 1] = 0.0

    def predict(self, force: float, road_velocity: float | None = None) -> tuple[float, ...]:
        """x[k+1|k] for `force` held over the step; the road's velocity over it is zero mean,
        or `road_velocity` where a preview knows it."""
        known = road_velocity is not None
        kernel.kf_predict(self.param_row, self.state_row, force,
                          road_velocity if road_velocity is not None else 0.0, known)
        return self.x

    def update(self, y: Any, force: float) -> tuple[float, ...]:
        """Correct with y[k] measured while `force` acted; None keeps the prediction."""
        if y is None:
            self.state_row[kernel.INNOVATION:kernel.INNOVATION + 3] = 0.0
        else:
            kernel.kf_update(self.param_row, self.state_row, float(y[0]), float(y[1]),
                             float(y[2]), force)
        return self.x
