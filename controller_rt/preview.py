"""Preview control: the road ahead, from the plant's preview sensor, as a known disturbance.

Method: optimal preview control for a discrete LQR (Tomizuka, "Optimal continuous finite
preview problem", IEEE TAC 1975; discrete form as in Hac, "Optimal linear preview control of
active vehicle suspension", Vehicle System Dynamics 1992). The M previewed road velocities
w[k+1..k+M] join the state as a shift register, z = [x, w1..wM], z+ = Az z + Bz u with the
last entry unknown (zero mean); the comfort cost of the feedback law (design.comfort_lqr_gain)
weighs x and u only, so the Riccati solution's x block, and with it the feedback gain, is the
comfort LQR's, and the preview gains Kw come from the same solution:

    u = -Kx x - sum_j Kw[j] w[k+1+j]

The sensor gives heights a look-ahead distance in front of the wheel; the law places them on
the road by the distance driven, which it integrates from the vehicle speed on the bus
(VehicleSpeed), and reads them back where the wheel will be at its coming steps, so a speed
change moves the road under the wheel where it is. The horizon is what the look-ahead holds at
that speed, M(v), and its gains are the first M(v) of one long design (`preview_gains`: the
optimal finite-preview gains do not depend on the horizon's length). Velocities are centred
differences over 2s+1 steps (a raw one of a noisy height is mostly noise). A lost sample
repeats the last one, so after a dropout the feed-forward fades as the held stretch moves
through the buffer instead of stepping. Without a valid preview (no reading ahead, no valid
speed for `speed_timeout_s`, a speed below `min_speed_kmh`) the law is its feedback law
exactly, and the node says so. The Kalman filter takes the previewed velocity now as a known
road input while the preview is valid.
"""
from __future__ import annotations

from typing import Any

import math
from dataclasses import dataclass, field

import numpy as np

from controller_rt import design
from controller_rt.laws import Fapismc, StateFeedback
from controller_rt.tyre_guard import TyreGuard, TyreGuardConfig
from suspension_hil import kernel
from suspension_hil.designs import cached, solve_discrete_are
from suspension_hil.config import finite, require
from suspension_hil.vehicle.model import DiscreteModel, QuarterCarParams


SPEED_SOURCES = ("bus", "scenario")


@dataclass(frozen=True)
class PreviewLawConfig:
    """What the controller assumes of the preview: the sensor's look-ahead, where the speed
    comes from (the VehicleSpeed frame, or the scenario's `speed_kmh`, said as such before a
    run), the speeds it plans over, the smoothing, and the cost its gains minimise."""

    look_ahead_m: float = 3.5
    speed_source: str = "bus"
    speed_kmh: float = 50.0            # with speed_source = "scenario": the speed assumed
    min_speed_kmh: float = 20.0        # below it the buffer cannot reach the wheel: feedback
    speed_timeout_s: float = 0.05      # no valid VehicleSpeed for this long: feedback
    smoothing_samples: int = 10        # s: velocities from differences over 2s + 1 samples
    # the cost of both the feedback and the preview gains: the comfort cost with the tyre
    # weighted more (2 -> 4), so that the comfort preview buys is not paid in road holding.
    # Tuned on seeds 1-5 only (suspension_hil.seeds): the largest weight at which
    # fapismc-preview keeps Wk >= 41 % below passive there (ISO C, 50 km/h, 60 s: 3.5 gave
    # -42.8 % with the worst unloading 0.99, 4 gives -41.6 % at 0.95, 4.5 -40.5 % at 0.92)
    weights: design.ComfortWeights = field(
        default_factory=lambda: design.ComfortWeights(w_tyre=4.0))
    guard: TyreGuardConfig = field(default_factory=TyreGuardConfig)   # controller_rt.tyre_guard

    def __post_init__(self) -> None:
        finite("look_ahead_m", self.look_ahead_m, positive=True)
        require(self.speed_source in SPEED_SOURCES, "speed_source", self.speed_source,
                f"one of {', '.join(SPEED_SOURCES)}")
        finite("speed_kmh", self.speed_kmh, positive=True)
        finite("min_speed_kmh", self.min_speed_kmh, positive=True)
        finite("speed_timeout_s", self.speed_timeout_s, positive=True)
        require(isinstance(self.smoothing_samples, int) and self.smoothing_samples >= 0,
                "smoothing_samples", self.smoothing_samples, "must be a non-negative integer")

    def horizon_at(self, speed_kmh: float, dt: float) -> int:
        """M(v): the previewed velocities the look-ahead holds at this speed (the sensor's
        reading of now is the last, less the smoothing window); may be below 1."""
        ahead = math.floor(self.look_ahead_m / (speed_kmh / 3.6) / dt + 1e-9)   # steps
        return ahead - 1 - self.smoothing_samples

    def horizon(self, dt: float) -> int:
        """The longest horizon, at `min_speed_kmh`: the gains the law is designed with."""
        m = self.horizon_at(self.min_speed_kmh, dt)
        require(m >= 1, "preview.look_ahead_m", self.look_ahead_m,
                f"gives no preview beyond the smoothing window at {self.min_speed_kmh:g} km/h "
                "and this rate")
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
                   weights: design.ComfortWeights, M: int) -> dict[str, Any]:
    """The augmented problem and its solution: Az, Bz, Qz, Rz, Nz, P, the full gain and the
    preview gains Kw (M,). The laws use `preview_gains` (the same gains without a 4 + M state
    Riccati equation); this is the reference the tests hold it to, with the Riccati residual
    and the x block equal to comfort_lqr_gain's."""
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


def riccati_residual(d: dict[str, Any]) -> float:
    """||A'PA - P - (A'PB + N)(R + B'PB)^-1 (B'PA + N') + Q|| / ||P|| for a preview_design."""
    A, B, Q, R, N, P = (d[k] for k in "ABQRNP")
    G = A.T @ P @ B + N
    res = A.T @ P @ A - P - G @ np.linalg.solve(R + B.T @ P @ B, G.T) + Q
    return float(np.linalg.norm(res) / np.linalg.norm(P))


@cached
def preview_gains(model: DiscreteModel, params: QuarterCarParams,
                  weights: design.ComfortWeights, M: int) -> np.ndarray:
    """Kw (M,) without the augmented Riccati equation: with P, Kx the comfort LQR's and
    Acl = Ad - Bd Kx, Kw[j] = (R + B'PB)^-1 B' (Acl')^j P Ed. A sample's gain depends on how
    far ahead it is, not on how far the law looks, so the gains for any horizon up to M are
    the first ones of these: the speed schedule is a truncation, exact at every speed (the
    tests check it against preview_design's Riccati solution at the design points)."""
    Q, R, N = design.comfort_cost(model, params, weights)
    A, B, E = model.Ad, model.Bd.reshape(-1, 1), model.Ed
    P = solve_discrete_are(A, B, Q, R, s=N)
    S = R + B.T @ P @ B
    Acl = A - B @ np.linalg.solve(S, B.T @ P @ A + N.T)
    v, Kw = P @ E, np.empty(M)
    row = np.linalg.solve(S, B.T).ravel()
    for j in range(M):
        Kw[j] = row @ v
        v = Acl.T @ v
    return Kw


class PreviewBuffer:
    """The previewed heights placed on the road by the distance driven, and what the laws take
    from them.

    Each cycle the buffer advances the distance x by the speed it has (the last valid
    VehicleSpeed reading, or a fixed speed) and stores the newest height at x + look-ahead. The
    law needs the heights the wheel meets at its next steps, x + v dt m: those are interpolated
    from the stored ones, so a change of speed moves the road under the wheel where it is, not
    where a fixed time would put it. The horizon is M(v) (`PreviewLawConfig.horizon_at`), at
    most the design's M. Two rings of twice the size (each sample written twice) keep the
    stored samples one contiguous, oldest-first slice for the interpolation. Its numbers are a
    preview row of suspension_hil.kernel, stepped by the compiled kernel.preview_push."""

    def __init__(self, cfg: PreviewLawConfig, dt: float, fixed_speed_kmh: float | None = None,
                 guard_rows: int = 0, guard_steps: int = 0):
        self.cfg, self.dt, self.s = cfg, dt, cfg.smoothing_samples
        self.M = cfg.horizon(dt)                    # the longest horizon (at the lowest speed)
        self.look_ahead = cfg.look_ahead_m
        # from s steps behind the wheel to the look-ahead, at the lowest speed
        self.size = math.ceil(cfg.look_ahead_m / (cfg.min_speed_kmh / 3.6) / dt) + self.s + 2
        self.fixed_speed = None if fixed_speed_kmh is None else fixed_speed_kmh / 3.6
        self.row = q = kernel.preview_row(self.size, self.M, guard_rows, guard_steps,
                                          self.s)
        q[kernel.Q_DT], q[kernel.Q_S], q[kernel.Q_LOOK] = dt, self.s, cfg.look_ahead_m
        q[kernel.Q_SPAN] = (2 * self.s + 1) * dt    # the centred differences' time base
        q[kernel.Q_FIXED] = math.nan if self.fixed_speed is None else self.fixed_speed
        q[kernel.Q_TIMEOUT] = max(1, round(cfg.speed_timeout_s / dt))
        q[kernel.Q_SPEED] = self.fixed_speed or 0.0              # m/s
        q[kernel.Q_SPEED_AGE] = 0.0 if self.fixed_speed else math.inf
        self.reset()

    def _field(self, i: int) -> float:
        return float(self.row[i])

    x = property(lambda self: self._field(kernel.Q_X), doc="the distance driven, m")
    speed = property(lambda self: self._field(kernel.Q_SPEED), doc="m/s")
    age = property(lambda self: self._field(kernel.Q_AGE), doc="steps since a real sample")
    started = property(lambda self: self.row[kernel.Q_STARTED] > 0.0)
    speed_losses = property(lambda self: int(self.row[kernel.Q_LOSSES]),
                            doc="times the speed went invalid with samples held")

    def reset(self) -> None:
        """No sample yet (or the speed was lost): no preview."""
        kernel.preview_reset(self.row)

    @property
    def speed_valid(self) -> bool:
        return bool(kernel.speed_valid(self.row))

    def push(self, height: float, speed_kmh: float = math.nan) -> None:
        """One cycle: the newest speed reading (NaN: none this cycle) and preview height (NaN:
        none; the last one is held)."""
        kernel.preview_push(self.row, float(height), float(speed_kmh))

    @property
    def horizon_now(self) -> int:
        """M(v) at the speed the buffer has, at most the design's M."""
        return int(kernel.preview_horizon(self.row))

    @property
    def valid(self) -> bool:
        """Real samples still ahead of the wheel, a valid speed, and the road under the wheel
        still in the buffer (at least `min_speed_kmh`)."""
        return bool(kernel.preview_valid(self.row))

    def why_not(self) -> str:
        """Why the preview is not valid now, for the node's events."""
        if not self.speed_valid:
            return "no valid vehicle speed"
        if not self.started or self.row[kernel.Q_LAST_REAL_AT] <= self.x:
            return "no preview reading ahead of the wheel"
        return f"speed {self.speed * 3.6:.1f} km/h outside the preview's range"

    def _velocities_all(self) -> np.ndarray:
        """w[k..k+M(v)] (a single 0 without a horizon)."""
        n = kernel.preview_velocities(self.row)
        w = int(self.row[kernel.Q_W_AT])
        return self.row[w:w + n].copy()

    def velocities(self) -> np.ndarray:
        """w[k+1..k+M(v)], the previewed road velocities the law plans with."""
        return self._velocities_all()[1:]

    def weighted_velocity(self, weights: np.ndarray) -> float:
        """weights . w[k+1..k+M(v)], the first M(v) weights (kernel.weighted_velocity, the
        feed-forward's own sum)."""
        n = kernel.preview_velocities(self.row)
        return float(kernel.weighted_velocity(self.row, np.ascontiguousarray(weights, float), n))

    def velocity_now(self) -> float:
        """w[k], the road velocity under the wheel over the step being predicted."""
        return float(self._velocities_all()[0])


class _Preview:
    """What both preview laws share: the buffer, the feed-forward Kw . w and the guard, all in
    one preview row (suspension_hil.kernel), which the controller's compiled cycle steps
    (kernel.preview_controller_cycle) with the law's own numbers in the controller's rows. A
    law's reset (the node restarting its estimator after lost frames) keeps the buffer: the
    readings of the road ahead keep coming, one per cycle, whatever the estimator does."""

    def _init_preview(self, cfg: PreviewLawConfig, dt: float, Kw: np.ndarray,
                      guard: TyreGuard | None) -> None:
        fixed = cfg.speed_kmh if cfg.speed_source == "scenario" else None
        rows, steps = (0, 0) if guard is None else (len(guard.b), guard.steps)
        self.buffer = PreviewBuffer(cfg, dt, fixed, rows, steps)
        self.Kw = np.asarray(Kw, float)
        require(len(self.Kw) == self.buffer.M, "preview gains", len(self.Kw),
                f"must be {self.buffer.M} long")
        q = self.preview_row = self.buffer.row
        q[int(q[kernel.Q_KW]):int(q[kernel.Q_KW]) + len(self.Kw)] = self.Kw
        self.guard = guard
        if guard is not None:
            guard.share(q)

    def push_preview(self, height: float, speed_kmh: float = math.nan) -> None:
        self.buffer.push(height, speed_kmh)

    def road_velocity_now(self) -> float | None:
        """For the Kalman filter's prediction; None without a valid preview."""
        return self.buffer.velocity_now() if self.buffer.valid else None

    @property
    def preview_valid(self) -> bool:
        return self.buffer.valid

    def preview_why_not(self) -> str:
        return self.buffer.why_not()

    def feed_forward(self, x: Any, u: float) -> float | None:
        """-Kw . w over the horizon at this speed, plus the tyre guard's correction of the
        command u + that for the state x; None (feedback only) while the preview is not valid
        (no reading ahead, no valid speed, a speed beyond the range) and the guard's last
        correction has ramped out."""
        n = kernel.preview_velocities(self.preview_row)
        has, ff = kernel.feed_forward(self.preview_row, n, float(x[0]), float(x[1]),
                                      float(x[2]), float(x[3]), float(u))
        return float(ff) if has else None


class LqrPreview(_Preview, StateFeedback):
    """lqr-comfort plus optimal preview of the road (module docstring)."""

    def __init__(self, K: np.ndarray, Kw: np.ndarray, cfg: PreviewLawConfig, dt: float,
                 guard: TyreGuard | None = None):
        StateFeedback.__init__(self, K)
        self._init_preview(cfg, dt, Kw, guard)

    def step(self, x: Any, innovation: Any) -> float:
        u = StateFeedback.step(self, x, innovation)
        ff = self.feed_forward(x, u)
        return u if ff is None else u + ff


class FapismcPreview(_Preview, Fapismc):
    """The designed FAPISMC with the preview feed-forward in its equivalent control. Its
    surface holds still under u = -K x; the feed-forward would move sigma by alpha1 Bd u_ff a
    step and the switching term would push it back, so sigma's integral part books it."""

    def __init__(self, *args: Any, preview: PreviewLawConfig, Kw: np.ndarray,
                 guard: TyreGuard | None = None, **kwargs: Any) -> None:
        Fapismc.__init__(self, *args, **kwargs)
        self._init_preview(preview, self.dt, Kw, guard)
        self._a1b = 1.0 / self._inv_a1b

    def step(self, x: Any, innovation: Any) -> float:
        u, d_integral = self._command(x, innovation)
        ff = self.feed_forward(x, u)
        self._advance(u if ff is None else u + ff, d_integral)
        if ff is None:
            return u
        self.integral_term -= self._a1b * ff
        return u + ff
