"""A tyre-load guard for the preview laws: the road ahead says when the wheel is about to lift.

Why: the preview laws' comfort gain is bought with tyre load, and where the road excites the
wheel's hop the tyre's load can reach zero (a flight: no grip, the wheel lands hard). A larger
tyre weight in the cost keeps the wheel down everywhere at a price in comfort everywhere; a
constraint costs only where it acts. The guard is a one-step reference governor on the
dynamic tyre load ratio r = dF / F_static (vehicle.model.tyre_load_ratio; -1 is lift-off):

    r(k + 1 + m) = c . x + b u + sum_i e_i w[k + 1 + i]     (the nominal model, u held m steps)

is predicted `lead_s` ahead from the filter's estimate and the previewed road velocities; where
it falls below -`unloading`, the command is raised (u pushes the wheel down) by `gain` times
the force that would bring it back to -`unloading`. Elsewhere it adds nothing, so the law is
the optimal preview law wherever the tyre has margin.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from suspension_hil import kernel
from suspension_hil.config import finite, within
from suspension_hil.designs import cached
from suspension_hil.vehicle.model import DiscreteModel, QuarterCarParams, tyre_load_ratio


@dataclass(frozen=True)
class TyreGuardConfig:
    """When the guard acts (a predicted unloading beyond `unloading`), how far ahead it looks
    and how much of the missing force it adds; `enabled = false` leaves the preview law as
    designed.

    Tuned on seeds 1-5 only (suspension_hil.seeds; ISO C at 50 km/h with the speed sensor
    exact and 3 % off either way, the ramp 30 -> 100 km/h, 60 s, both preview laws): of the
    settings tried (unloading 0.6-0.8, windows from 3-20 ms to 15-40 ms, gains 0.5 and 1),
    the one with the widest margin to lift-off there (worst unloading 0.95 with the 3 % bias,
    where the law alone lifts) at half a point of Wk at 50 km/h. A nearer window (from 3-6
    ms) asks for forces that come too late to help and costs comfort; a threshold of 0.75 or
    more let the biased runs lift."""

    enabled: bool = True
    unloading: float = 0.65            # the predicted -dF / F_static at which it acts, (0, 1]
    lead_s: float = 0.04               # the farthest instant it checks, s
    from_s: float = 0.02               # the nearest, s (<= lead_s)
    gain: float = 1.0                  # the share of the missing force it adds, (0, 1]
    # how fast its correction may change: half the default actuator's 200 kN/s, so the
    # command it shapes keeps within the actuator's rate limit with the law's own changes
    rate_n_per_s: float = 100_000.0

    def __post_init__(self) -> None:
        within("unloading", self.unloading, 0.0, 1.0, "(of the static load)", open_low=True)
        finite("lead_s", self.lead_s, positive=True)
        within("from_s", self.from_s, 0.0, self.lead_s, "s", open_low=True)
        within("gain", self.gain, 0.0, 1.0, "(share)", open_low=True)
        finite("rate_n_per_s", self.rate_n_per_s, positive=True)


@cached
def guard_rows(model: DiscreteModel, params: QuarterCarParams, m: int,
               first: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """The prediction r(k+1+j) = c_j . x + b_j u + sum_i e_ji w[k+1+i] for j = first..m, from
    r's one definition (vehicle.model.tyre_load_ratio) and the nominal model: the rows c and
    b, and e's own numbers, r_e[t] = r A^t Ed (e_ji = r_e[j-1-i] for i < j, a convolution)
    and the tyre damper's term `on_road` on w itself (added to e_j,j-1). r A^t (and its
    products with B and E) once per power t; b's sums in the order they always had."""
    row = tyre_load_ratio(params, np.eye(len(model.Bd)), 0.0)   # r's coefficients on x
    on_road = float(tyre_load_ratio(params, np.zeros(len(model.Bd)), 1.0))   # ... and on w
    powers = [np.eye(len(model.Bd))]
    for _ in range(m):
        powers.append(model.Ad @ powers[-1])
    r_at = [row @ p for p in powers]                 # r A^t, t = 0..m
    r_b = [r @ model.Bd for r in r_at]
    js = range(first, m + 1)
    c = np.array([r_at[j] for j in js])
    b = np.array([sum(r_b[j - 1 - i] for i in range(j)) for j in js])
    r_e = np.array([r @ model.Ed for r in r_at[:m]])
    return c, b, r_e, on_road


class TyreGuard:
    """The guard of one law: the prediction's rows, built once from the nominal model."""

    def __init__(self, cfg: TyreGuardConfig, model: DiscreteModel, params: QuarterCarParams):
        self.cfg = cfg
        dt = model.dt
        self.steps = m = max(1, round(cfg.lead_s / dt))
        first = min(m, max(1, round(cfg.from_s / dt)))
        self.c, self.b, self.r_e, on_road = guard_rows(model, params, m, first)
        self.on_road = float(on_road)
        if not (self.b > 0).all():
            raise ValueError("tyre guard: the actuator must load the tyre (b > 0)")
        self.limit = -cfg.unloading
        self.max_step = cfg.rate_n_per_s * dt
        self.row = kernel.preview_row(0, 0, len(self.b), m)
        self._write(self.row)

    def _write(self, q: np.ndarray) -> None:
        """Its fields of a preview row (suspension_hil.kernel), the law's or its own."""
        q[kernel.Q_GUARD], q[kernel.Q_G_LIMIT] = 1.0, self.limit
        q[kernel.Q_G_GAIN], q[kernel.Q_G_MAX_STEP] = self.cfg.gain, self.max_step
        q[kernel.Q_G_ON_ROAD] = self.on_road
        # c and 1 / b divided once here, so the kernel's cycle multiplies; e without the
        # damper's term, step-major, for the kernel's sums made anew (every row at once)
        conv = self._convolution()
        for at, a in ((kernel.Q_GC, self.c / self.b[:, None]), (kernel.Q_GB, 1.0 / self.b),
                      (kernel.Q_GR, self.r_e), (kernel.Q_GE, conv.T)):
            start = int(q[at])
            q[start:start + a.size] = a.ravel()

    def _convolution(self) -> np.ndarray:
        """e without the tyre damper's term: e_ji = r_e[j-1-i] for i < j (rows x steps)."""
        first = self.steps - len(self.b) + 1
        e = np.zeros((len(self.b), self.steps))
        for n, j in enumerate(range(first, self.steps + 1)):
            e[n, :j] = self.r_e[j - 1::-1]
        return e

    @property
    def e(self) -> np.ndarray:
        """The rows' matrix on w[k+1 .. k+steps], for reading the prediction."""
        e, rows = self._convolution(), np.arange(len(self.b))
        e[rows, rows + self.steps - len(self.b)] += self.on_road
        return e

    def share(self, q: np.ndarray) -> None:
        """Move into the preview law's row (its counters with it)."""
        self._write(q)
        q[kernel.Q_G_FORCE], q[kernel.Q_G_ACTIVE] = self.force, self.active
        self.row = q

    @property
    def active(self) -> int:
        """Cycles it has asked for force, for the report."""
        return int(self.row[kernel.Q_G_ACTIVE])

    @property
    def force(self) -> float:
        """The correction it gave last cycle, N."""
        return float(self.row[kernel.Q_G_FORCE])

    def correction(self, x: tuple[float, ...] | np.ndarray, u: float, w: np.ndarray) -> float:
        """The force to add to `u` (>= 0) for estimate `x` and previewed velocities `w`
        (w[k+1 ..], as many as the horizon holds; the road beyond it counts as still): the
        share `gain` of what brings the worst predicted unloading back to the limit, reached
        at no more than `rate_n_per_s` from the last cycle's (kernel.guard_correction)."""
        w = np.ascontiguousarray(w, dtype=float)
        return float(kernel.guard_correction(self.row, float(x[0]), float(x[1]), float(x[2]),
                                             float(x[3]), float(u), w, len(w), False, 0.0))

    def release(self) -> float:
        """The correction ramping out, for a cycle without a preview to predict with."""
        return float(kernel.guard_ramp(self.row, 0.0))
