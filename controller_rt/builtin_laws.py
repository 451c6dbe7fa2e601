"""The built-in control laws: each a builder from the `Design`, listed with `@law` in BUILDERS
(controller_rt.registry serves them with the plugins).

The order here numbers them (`CmdLaw` on the bus; the DBC's value table names them, and
tests/test_codec.py holds the two equal). A law the batched kernel also runs has its step
there too (suspension_hil.sim.batch); one it does not runs on the objects.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from controller_rt import design
from controller_rt.laws import Fapismc, Law, Passive, Skyhook, StateFeedback
from controller_rt.preview import FapismcPreview, LqrPreview, preview_gains
from controller_rt.tyre_guard import TyreGuard

PAPER_ALPHA1 = (5.0, 0.1, 0.1, 0.01)
PAPER_ALPHA2 = (0.2, 0.01, 0.2, 0.01)
PAPER_PHI = 0.09
PAPER_W = 1.0


@dataclass(frozen=True)
class Design:
    """What a law is built from, made once by build_controller: the controller's settings
    (`cfg`, a ControllerConfig), the period, the nominal continuous and discrete models, the
    Kalman filter's design road intensity and measurement covariance."""

    cfg: Any
    dt: float
    ss: Any                    # suspension_hil.vehicle.model.StateSpace
    model: Any                 # its DiscreteModel at dt
    q_road: float
    R: np.ndarray

    def innovation_gain(self, smc: Any) -> np.ndarray | None:
        """eq 19's measured term's gain, for a sliding law whose preset asks for it."""
        if not smc.innovation_term:
            return None
        return design.continuous_kalman_gain(self.ss, self.q_road, self.cfg.kalman.force_std_n,
                                             self.dt, self.R)


Builder = Callable[[Design], Law]
BUILDERS: list[tuple[str, Builder, bool]] = []          # (name, build, reads the preview sensor), in CmdLaw order


def law(name: str, *, preview: bool = False) -> Callable[[Builder], Builder]:
    def listed(build: Builder) -> Builder:
        BUILDERS.append((name, build, preview))
        return build
    return listed


def _anti_windup(d: Design, smc: Any) -> float | None:
    return d.cfg.force_limit_n if smc.anti_windup else None


@law("passive")
def passive(d: Design) -> Law:
    return Passive()


@law("lqr")
def lqr(d: Design) -> Law:
    """The paper's LQR (Q = 1e4 I, R = 1e-4 on the continuous model)."""
    return StateFeedback(design.paper_lqr_gain(d.ss))


@law("lqr-comfort")
def lqr_comfort(d: Design) -> Law:
    return StateFeedback(design.comfort_lqr_gain(d.model, d.cfg.params, d.cfg.comfort))


@law("skyhook")
def skyhook(d: Design) -> Law:
    return Skyhook(d.cfg.skyhook_c_n_s_per_m)


@law("fapismc-paper")
def fapismc_paper(d: Design) -> Law:
    """The paper's FAPISMC: its printed surface, boundary layer and fuzzy output."""
    s = d.cfg.fapismc_paper
    return Fapismc(PAPER_ALPHA1, PAPER_ALPHA2, d.model.Ad, d.model.Bd, d.dt, s.phi, s.w,
                   s.adaptation, innovation_gain=d.innovation_gain(s),
                   force_limit=_anti_windup(d, s))


@law("fapismc-designed")
def fapismc_designed(d: Design) -> Law:
    """FAPISMC on the integral sliding surface of the comfort LQR (controller_rt.design)."""
    s = d.cfg.fapismc_designed
    K = design.comfort_lqr_gain(d.model, d.cfg.params, d.cfg.comfort)
    a1, a2 = design.integral_sliding_surface(d.model, d.ss, K)
    return Fapismc(a1, a2, d.model.Ad, d.model.Bd, d.dt, s.phi, s.w, s.adaptation,
                   innovation_gain=d.innovation_gain(s), force_limit=_anti_windup(d, s))


def _preview_design(d: Design) -> tuple[np.ndarray, np.ndarray]:
    """The comfort LQR's feedback and its optimal preview gains (controller_rt.preview)."""
    weights = d.cfg.preview.weights
    K = design.comfort_lqr_gain(d.model, d.cfg.params, weights)
    return K, preview_gains(d.model, d.cfg.params, weights, d.cfg.preview.horizon(d.dt))


def _tyre_guard(d: Design) -> TyreGuard | None:
    g = d.cfg.preview.guard
    return TyreGuard(g, d.model, d.cfg.params) if g.enabled else None


@law("lqr-preview", preview=True)
def lqr_preview(d: Design) -> Law:
    K, Kw = _preview_design(d)
    return LqrPreview(K, Kw, d.cfg.preview, d.dt, _tyre_guard(d))


@law("fapismc-preview", preview=True)
def fapismc_preview(d: Design) -> Law:
    K, Kw = _preview_design(d)
    s = d.cfg.fapismc_designed
    a1, a2 = design.integral_sliding_surface(d.model, d.ss, K)
    return FapismcPreview(a1, a2, d.model.Ad, d.model.Bd, d.dt, s.phi, s.w, s.adaptation,
                          innovation_gain=d.innovation_gain(s), preview=d.cfg.preview, Kw=Kw,
                          guard=_tyre_guard(d), force_limit=_anti_windup(d, s))
