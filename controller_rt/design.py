"""Gains and surfaces the laws are built from, each derived from the controller's nominal model.

- `paper_lqr_gain`: the paper's LQR, Q = 1e4 I, R = 1e-4 on the continuous model (python-control).
  It gives k = [2749, 9720, -206412, -8235]: the paper prints k4 = +8240, and that sign puts two
  closed-loop poles in the right half plane (tests check both).
- `comfort_lqr_gain`: a discrete LQR on the outputs a passenger and the tyre feel,
  J = sum (a/a_ref)^2 + w_travel (x1/x1_ref)^2 + w_tyre (x3/x3_ref)^2 + w_force (u/F_ref)^2,
  with body acceleration a = C1 x + D1 u, so Q, R and the cross term N come from C1, D1.
- `integral_sliding_surface`: the designed FAPISMC's PI surface. alpha1 = G with G B1 = 0 (the
  road does not drive sigma directly) and alpha2 chosen so that sigma stays constant exactly when
  u = -K x with K the comfort LQR: sigma = G x + alpha2 * sum(dt x) is the integral sliding
  surface of Utkin and Shi in the paper's PI form. On the surface the loop moves as the comfort
  LQR does; the switching term pushes back what the nominal model did not predict (payload).

python-control is imported where a gain is designed: it takes ~0.9 s to import (matplotlib
among its imports), which the plant node, importing this package for its configuration only,
should not pay; and each gain is cached on disk (suspension_hil.designs), so a run whose design
was made before imports it not at all.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from suspension_hil.config import finite
from suspension_hil.designs import cached
from suspension_hil.vehicle.model import GRAVITY, DiscreteModel, QuarterCarParams, StateSpace

PAPER_LQR_Q = 1e4
PAPER_LQR_R = 1e-4
PAPER_PRINTED_GAIN = (2750.0, 9720.0, -206400.0, 8240.0)


@cached
def paper_lqr_gain(ss: StateSpace) -> np.ndarray:
    import control
    K, _, _ = control.lqr(ss.A, ss.B.reshape(4, 1), PAPER_LQR_Q * np.eye(4), PAPER_LQR_R)
    return np.asarray(K).ravel()


@dataclass(frozen=True)
class ComfortWeights:
    """Weights of the comfort cost; each term is normalised by its reference value."""

    acc_ref_m_s2: float = 1.0
    travel_ref_m: float = 0.08
    force_ref_n: float = 3000.0
    w_travel: float = 1.0
    w_tyre: float = 2.0
    w_force: float = 0.05

    def __post_init__(self) -> None:
        for name in ("acc_ref_m_s2", "travel_ref_m", "force_ref_n"):
            finite(name, getattr(self, name), positive=True)
        for name in ("w_travel", "w_tyre", "w_force"):
            finite(name, getattr(self, name), nonneg=True)


def comfort_cost(model: DiscreteModel, params: QuarterCarParams,
                 weights: ComfortWeights) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Q (4x4), R (1x1) and the cross term N (4x1) of the comfort cost (module docstring)."""
    tyre_ref = (params.ms_kg + params.mu_kg) * GRAVITY / params.kt_n_per_m  # static deflection
    c1, d1 = model.C[0], model.D[0]
    qa = 1.0 / weights.acc_ref_m_s2 ** 2
    Q = qa * np.outer(c1, c1)
    Q[0, 0] += weights.w_travel / weights.travel_ref_m ** 2
    Q[2, 2] += weights.w_tyre / tyre_ref ** 2
    R = np.array([[qa * d1 ** 2 + weights.w_force / weights.force_ref_n ** 2]])
    N = (qa * c1 * d1).reshape(4, 1)
    return Q, R, N


@cached
def comfort_lqr_gain(model: DiscreteModel, params: QuarterCarParams,
                     weights: ComfortWeights) -> np.ndarray:
    """Discrete LQR gain for the comfort cost (see module docstring)."""
    Q, R, N = comfort_cost(model, params, weights)
    # Q and N are for the sampled cost; at these rates that is the continuous one times dt.
    import control
    K, _, _ = control.dlqr(model.Ad, model.Bd.reshape(4, 1), Q, R, N)
    return np.asarray(K).ravel()


def surface_direction(ss: StateSpace) -> np.ndarray:
    """G: B projected away from the road input B1, scaled so G B = 1 (sigma in N s)."""
    b1 = ss.B1 / np.linalg.norm(ss.B1)
    g = ss.B - b1 * (b1 @ ss.B)
    return np.asarray(g / float(g @ ss.B))


def integral_sliding_surface(model: DiscreteModel, ss: StateSpace,
                             K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(alpha1, alpha2) such that u = -K x keeps sigma constant on the discrete model."""
    alpha1 = surface_direction(ss)
    n = len(model.Bd)
    closed = model.Ad - np.outer(model.Bd, K)
    alpha2 = -(alpha1 @ (closed - np.eye(n))) / model.dt
    return alpha1, alpha2


@cached
def continuous_kalman_gain(ss: StateSpace, road_intensity: float, force_std_n: float,
                           dt: float, R_discrete: np.ndarray) -> np.ndarray:
    """L of eqs 11-12 (continuous), for the innovation term of the paper's eq 19.

    Continuous intensities from the discrete ones: Q_c = q (road), plus sigma_F^2 dt on the
    force channel; R_c = R_d dt.
    """
    G = np.column_stack([ss.B1, ss.B])
    Qc = np.diag([road_intensity, force_std_n ** 2 * dt])
    import control
    L, _, _ = control.lqe(ss.A, G, ss.C, Qc, R_discrete * dt)
    return np.asarray(L)
