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

import numpy as np
from scipy.linalg import expm, solve_discrete_are

from suspension_hil.vehicle.model import DiscreteModel, StateSpace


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
    return Qd + np.outer(Bd, Bd) * force_std_n ** 2


class KalmanFilter:
    """x[k|k] from y[k]; the force applied during the step is known to the filter."""

    def __init__(self, model: DiscreteModel, Qd: np.ndarray, R: np.ndarray):
        self.model = model
        A, C = model.Ad, model.C
        self.P_prior = solve_discrete_are(A.T, C.T, Qd, R)
        S = C @ self.P_prior @ C.T + R
        self.K = self.P_prior @ C.T @ np.linalg.inv(S)
        self.P_post = (np.eye(A.shape[0]) - self.K @ C) @ self.P_prior
        self.x = np.zeros(A.shape[0])
        self.innovation = np.zeros(C.shape[0])

    def reset(self, x0: np.ndarray | None = None) -> None:
        self.x = np.zeros(self.model.Ad.shape[0]) if x0 is None else np.asarray(x0, float).copy()
        self.innovation = np.zeros(self.model.C.shape[0])

    def predict(self, force: float) -> np.ndarray:
        """x[k+1|k] for `force` held over the step (the road's mean velocity is zero)."""
        m = self.model
        self.x = m.Ad @ self.x + m.Bd * force
        return self.x

    def update(self, y: np.ndarray | None, force: float) -> np.ndarray:
        """Correct with y[k] measured while `force` acted; None keeps the prediction."""
        if y is None:
            self.innovation = np.zeros_like(self.innovation)
            return self.x
        m = self.model
        self.innovation = y - m.C @ self.x - m.D * force
        self.x = self.x + self.K @ self.innovation
        return self.x
