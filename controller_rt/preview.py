"""Preview control: the road ahead, from the plant's preview sensor, as a known disturbance.

Method: optimal preview control for a discrete LQR (Tomizuka, "Optimal continuous finite
preview problem", IEEE TAC 1975; discrete form as in Hac, "Optimal linear preview control of
active vehicle suspension", Vehicle System Dynamics 1992). The M previewed road velocities
w[k+1..k+M] join the state as a shift register, z = [x, w1..wM], z+ = Az z + Bz u with the
last entry unknown (zero mean); the comfort cost of the feedback law (design.comfort_lqr_gain)
weighs x and u only, so the Riccati solution's x block, and with it the feedback gain, is the
comfort LQR's, and the preview gains Kw come from the same solution:

    u = -Kx x - sum_j Kw[j] w[k+1+j]

The sensor gives heights a look-ahead distance in front of the wheel; the law keeps them in a
buffer and differentiates them over 2s+1 samples (a short centred difference, since a raw one
of a noisy height is mostly noise). A lost sample repeats the last one, so after a dropout the
feed-forward fades as the held stretch moves through the buffer instead of stepping; with no
sample at all it is zero and the law is its feedback law exactly. The Kalman filter takes the
previewed velocity now as a known road input while the buffer holds real samples.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import solve_discrete_are

from controller_rt import design
from controller_rt.laws import Fapismc, StateFeedback
from suspension_hil.config import finite, require
from suspension_hil.vehicle.model import DiscreteModel, QuarterCarParams


@dataclass(frozen=True)
class PreviewLawConfig:
    """What the controller assumes of the preview: the sensor's look-ahead and the speed
    (their ratio is the preview time; a wrong speed is a timing error), the smoothing, and the
    cost its gains minimise."""

    look_ahead_m: float = 3.5
    speed_kmh: float = 50.0
    smoothing_samples: int = 10        # s: velocities from differences over 2s + 1 samples
    # the cost of both the feedback and the preview gains: the comfort cost with the tyre
    # weighted more (2 -> 3.5), so that the comfort preview buys is not paid in road holding
    weights: design.ComfortWeights = field(
        default_factory=lambda: design.ComfortWeights(w_tyre=3.5))

    def __post_init__(self):
        finite("look_ahead_m", self.look_ahead_m, positive=True)
        finite("speed_kmh", self.speed_kmh, positive=True)
        require(isinstance(self.smoothing_samples, int) and self.smoothing_samples >= 0,
                "smoothing_samples", self.smoothing_samples, "must be a non-negative integer")

    def delay_steps(self, dt: float) -> int:
        """D: the preview time in control steps."""
        return max(2, round(self.look_ahead_m / (self.speed_kmh / 3.6) / dt))

    def horizon(self, dt: float) -> int:
        """M: the previewed velocities the law plans with."""
        m = self.delay_steps(dt) - 1 - self.smoothing_samples
        require(m >= 1, "preview.look_ahead_m", self.look_ahead_m,
                "gives no preview beyond the smoothing window at this speed and rate")
        return m


def augmented_system(model: DiscreteModel, M: int) -> tuple[np.ndarray, np.ndarray]:
    """(Az, Bz) of z = [x, w1..wM]: x+ = Ad x + Bd u + Ed w1, then the register shifts."""
    n = len(model.Bd)
    A = np.zeros((n + M, n + M))
    A[:n, :n] = model.Ad
    A[:n, n] = model.Ed
    A[n:n + M - 1, n + 1:] = np.eye(M - 1)
    B = np.zeros((n + M, 1))
    B[:n, 0] = model.Bd
    return A, B


def preview_design(model: DiscreteModel, params: QuarterCarParams,
                   weights: design.ComfortWeights, M: int) -> dict:
    """The augmented problem and its solution: Az, Bz, Qz, Rz, Nz, P, the full gain and the
    preview gains Kw (M,). Kx is taken from comfort_lqr_gain, which the solution's x block
    reproduces (tests check both that and the Riccati residual)."""
    Q, R, N = design.comfort_cost(model, params, weights)
    n = len(model.Bd)
    A, B = augmented_system(model, M)
    Qz = np.zeros((n + M, n + M))
    Qz[:n, :n] = Q
    Nz = np.zeros((n + M, 1))
    Nz[:n] = N
    P = solve_discrete_are(A, B, Qz, R, s=Nz)
    K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A + Nz.T).ravel()
    return {"A": A, "B": B, "Q": Qz, "R": R, "N": Nz, "P": P, "K": K, "Kw": K[n:].copy()}


def riccati_residual(d: dict) -> float:
    """||A'PA - P - (A'PB + N)(R + B'PB)^-1 (B'PA + N') + Q|| / ||P|| for a preview_design."""
    A, B, Q, R, N, P = (d[k] for k in "ABQRNP")
    G = A.T @ P @ B + N
    res = A.T @ P @ A - P - G @ np.linalg.solve(R + B.T @ P @ B, G.T) + Q
    return float(np.linalg.norm(res) / np.linalg.norm(P))


class PreviewBuffer:
    """The previewed heights, newest last, and what the laws take from them."""

    def __init__(self, cfg: PreviewLawConfig, dt: float):
        self.s = cfg.smoothing_samples
        self.D = cfg.delay_steps(dt)
        self.M = cfg.horizon(dt)
        self.size = self.D + self.s + 1
        self.dt = dt
        self.reset()

    def reset(self) -> None:
        self.heights = None            # no sample yet: no preview
        self.age = math.inf            # steps since the last real sample

    def push(self, height: float) -> None:
        if math.isnan(height):
            if self.heights is not None:
                self.heights[:-1] = self.heights[1:]     # the last one held
            self.age += 1
            return
        if self.heights is None:
            self.heights = np.full(self.size, float(height))
        else:
            self.heights[:-1] = self.heights[1:]
            self.heights[-1] = height
        self.age = 0

    @property
    def valid(self) -> bool:
        """Real samples still ahead of the wheel (a held stretch shorter than the preview)."""
        return self.age < self.D

    def velocities(self) -> np.ndarray:
        """w[k+1..k+M], centred differences over 2s + 1 samples."""
        h, s, i0 = self.heights, self.s, self.size - self.D
        lo = h[i0 - s:i0 - s + self.M]
        hi = h[i0 + 1 + s:i0 + 1 + s + self.M]
        return (hi - lo) / ((2 * s + 1) * self.dt)

    def velocity_now(self) -> float:
        """w[k], the road velocity under the wheel over the step being predicted."""
        h, s, i = self.heights, self.s, self.size - self.D - 1
        return float(h[i + 1 + s] - h[i - s]) / ((2 * s + 1) * self.dt)


class _Preview:
    """What both preview laws share: the buffer and the feed-forward Kw . w."""

    def _init_preview(self, cfg: PreviewLawConfig, dt: float, Kw: np.ndarray):
        self.buffer = PreviewBuffer(cfg, dt)
        self.Kw = np.asarray(Kw, float)
        require(len(self.Kw) == self.buffer.M, "preview gains", len(self.Kw),
                f"must be {self.buffer.M} long")

    def push_preview(self, height: float) -> None:
        self.buffer.push(height)

    def road_velocity_now(self) -> float | None:
        """For the Kalman filter's prediction; None without a preview."""
        return self.buffer.velocity_now() if self.buffer.heights is not None else None

    @property
    def preview_valid(self) -> bool:
        return self.buffer.heights is not None and self.buffer.valid

    def feed_forward(self) -> float | None:
        if self.buffer.heights is None:
            return None
        return -float(self.Kw @ self.buffer.velocities())


class LqrPreview(_Preview, StateFeedback):
    """lqr-comfort plus optimal preview of the road (module docstring)."""

    def __init__(self, K: np.ndarray, Kw: np.ndarray, cfg: PreviewLawConfig, dt: float):
        StateFeedback.__init__(self, K)
        self._init_preview(cfg, dt, Kw)

    def reset(self) -> None:
        self.buffer.reset()

    def step(self, x, innovation) -> float:
        u = StateFeedback.step(self, x, innovation)
        ff = self.feed_forward()
        return u if ff is None else u + ff


class FapismcPreview(_Preview, Fapismc):
    """The designed FAPISMC with the preview feed-forward in its equivalent control. Its
    surface holds still under u = -K x; the feed-forward would move sigma by alpha1 Bd u_ff a
    step and the switching term would push it back, so sigma's integral part books it."""

    def __init__(self, *args, preview: PreviewLawConfig, Kw: np.ndarray, **kwargs):
        Fapismc.__init__(self, *args, **kwargs)
        self._init_preview(preview, self.dt, Kw)
        self._a1b = 1.0 / self._inv_a1b

    def reset(self) -> None:
        Fapismc.reset(self)
        if hasattr(self, "buffer"):
            self.buffer.reset()

    def step(self, x, innovation) -> float:
        u = Fapismc.step(self, x, innovation)
        ff = self.feed_forward()
        if ff is None:
            return u
        self.integral_term -= self._a1b * ff
        return u + ff
