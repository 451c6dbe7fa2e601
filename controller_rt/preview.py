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
    """The previewed heights, newest last, and what the laws take from them.

    A ring of 2 x size with each sample written twice, so the last `size` samples are always
    one contiguous slice: a step writes two floats and the feed-forward is two dot products
    over slices, with no array made or shifted in the loop."""

    def __init__(self, cfg: PreviewLawConfig, dt: float):
        self.s = cfg.smoothing_samples
        self.D = cfg.delay_steps(dt)
        self.M = cfg.horizon(dt)
        self.size = self.D + self.s + 1
        self.dt = dt
        self._span = (2 * self.s + 1) * dt          # the centred differences' time base
        self._ring = np.zeros(2 * self.size)
        self.reset()

    def reset(self) -> None:
        self.started = False           # no sample yet: no preview
        self.age = math.inf            # steps since the last real sample
        self._pos = 0                  # where the next sample goes (and at +size)
        self._last = 0.0

    def push(self, height: float) -> None:
        if math.isnan(height):
            if not self.started:
                self.age += 1
                return
            height = self._last        # the last one held
            self.age += 1
        else:
            if not self.started:
                self._ring[:] = height
                self.started = True
            self._last = float(height)
            self.age = 0
        p, ring = self._pos, self._ring
        ring[p] = ring[p + self.size] = height
        self._pos = p + 1 if p + 1 < self.size else 0

    @property
    def valid(self) -> bool:
        """Real samples still ahead of the wheel (a held stretch shorter than the preview)."""
        return self.age < self.D

    def _windows(self) -> tuple[int, int]:
        """Where, in the ring, w[k+1]'s two ends are: lo and hi, M samples each from there."""
        i0 = self._pos + self.size - self.D
        return i0 - self.s, i0 + 1 + self.s

    def velocities(self) -> np.ndarray:
        """w[k+1..k+M], centred differences over 2s + 1 samples (a new array: for reading the
        buffer, the laws use weighted_velocity)."""
        lo, hi = self._windows()
        ring, M = self._ring, self.M
        return (ring[hi:hi + M] - ring[lo:lo + M]) / self._span

    def weighted_velocity(self, weights: np.ndarray) -> float:
        """weights . w[k+1..k+M], without forming w: two dot products over the ring."""
        lo, hi = self._windows()
        ring, M = self._ring, self.M
        return float(weights @ ring[hi:hi + M] - weights @ ring[lo:lo + M]) / self._span

    def velocity_now(self) -> float:
        """w[k], the road velocity under the wheel over the step being predicted."""
        i = self._pos + self.size - self.D - 1
        return float(self._ring[i + 1 + self.s] - self._ring[i - self.s]) / self._span


class _Preview:
    """What both preview laws share: the buffer and the feed-forward Kw . w. A law's reset
    (the node restarting its estimator after lost frames) keeps the buffer: the readings of
    the road ahead keep coming, one per cycle, whatever the estimator does."""

    def _init_preview(self, cfg: PreviewLawConfig, dt: float, Kw: np.ndarray):
        self.buffer = PreviewBuffer(cfg, dt)
        self.Kw = np.asarray(Kw, float)
        require(len(self.Kw) == self.buffer.M, "preview gains", len(self.Kw),
                f"must be {self.buffer.M} long")

    def push_preview(self, height: float) -> None:
        self.buffer.push(height)

    def road_velocity_now(self) -> float | None:
        """For the Kalman filter's prediction; None without a preview."""
        return self.buffer.velocity_now() if self.buffer.started else None

    @property
    def preview_valid(self) -> bool:
        return self.buffer.started and self.buffer.valid

    def feed_forward(self) -> float | None:
        if not self.buffer.started:
            return None
        return -self.buffer.weighted_velocity(self.Kw)


class LqrPreview(_Preview, StateFeedback):
    """lqr-comfort plus optimal preview of the road (module docstring)."""

    def __init__(self, K: np.ndarray, Kw: np.ndarray, cfg: PreviewLawConfig, dt: float):
        StateFeedback.__init__(self, K)
        self._init_preview(cfg, dt, Kw)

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

    def step(self, x, innovation) -> float:
        u, d_integral = self._command(x, innovation)
        ff = self.feed_forward()
        self._advance(u if ff is None else u + ff, d_integral)
        if ff is None:
            return u
        self.integral_term -= self._a1b * ff
        return u + ff
