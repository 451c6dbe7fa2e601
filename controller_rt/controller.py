"""The controller ECU's computation: Kalman filter + a control law + the force limit.

`ControllerConfig` is the controller's section of a scenario; `build_controller` turns it into
a `Controller`, whose `step(y)` is everything one cycle computes. The same object runs in the
offline lockstep simulation and (later) inside the real-time node.

Timing convention: y[k] is sampled while the previous command acts, and the command computed
now takes effect on the plant's next cycle. So each step updates the filter with y[k] and that
previous force, predicts one step ahead, and gives the law the state it will act on.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from controller_rt import design, registry
from controller_rt.builtin_laws import PAPER_PHI, PAPER_W
from controller_rt.kalman import KalmanFilter, process_noise
from controller_rt.laws import AdaptationConfig, BuiltinLaw, PreviewLaw
from controller_rt.preview import PreviewLawConfig
from suspension_hil import kernel
from suspension_hil.config import ConfigError, finite, loop_rate, require, within
from suspension_hil.vehicle.iso8608 import road_velocity_intensity
from suspension_hil.vehicle.model import (TYRE_CONTACTS, QuarterCarParams, continuous_model,
                                          discretise)

LAWS = tuple(entry.name for entry in registry.builtin())   # CmdLaw's numbering
PREVIEW_LAWS = tuple(e.name for e in registry.builtin() if e.preview)   # read the preview sensor
FEEDBACK_LAWS = tuple(law for law in LAWS if law not in PREVIEW_LAWS)   # the paper's and kin


@dataclass(frozen=True)
class KalmanConfig:
    """What the filter assumes: a design road, unknown force, and the sensors' datasheet noise."""

    road_class: str = "C"
    speed_kmh: float = 50.0
    force_std_n: float = 50.0
    # std per sample incl. quantization (body acc m/s^2, travel m, tyre m); the rig fills
    # these in from the plant's sensor model when a scenario leaves them out.
    measurement_std: tuple[float, ...] = (0.05, 5e-4, 2e-4)
    # the tyre its prediction assumes; the rig gives it the plant's [plant] tyre_contact
    tyre_contact: str = "linear"

    def __post_init__(self) -> None:
        road_velocity_intensity(self.road_class, 1.0)
        require(self.tyre_contact in TYRE_CONTACTS, "tyre_contact", self.tyre_contact,
                f"choose from {', '.join(TYRE_CONTACTS)}")
        within("speed_kmh", self.speed_kmh, 0.0, 400.0, "km/h", open_low=True)
        within("force_std_n", self.force_std_n, 0.0, 1e6, "N")
        require(len(self.measurement_std) == 3, "measurement_std", self.measurement_std,
                "needs three values (body acc, travel, tyre)")
        for i, s in enumerate(self.measurement_std):
            finite(f"measurement_std[{i}]", s, positive=True)


@dataclass(frozen=True)
class SmcConfig:
    """Boundary layer phi and fuzzy output W of a FAPISMC preset, and its adaptation."""

    phi: float = PAPER_PHI
    w: float = PAPER_W
    adaptation: AdaptationConfig = field(default_factory=AdaptationConfig)
    # eq 19's measured term alpha1 L (y - D u - C x); the designed preset leaves it out.
    innovation_term: bool = True
    # no integration nor adaptation while the command is beyond the force limit (laws.Fapismc);
    # the paper's law has none, the designed preset has it
    anti_windup: bool = False

    def __post_init__(self) -> None:
        finite("phi", self.phi, positive=True)
        finite("w", self.w, positive=True)


@dataclass(frozen=True)
class DesignedAdaptationConfig(AdaptationConfig):
    """The designed surface's sigma is in N s and k_hat in N, so its numbers differ."""

    gamma: float = 0.01
    k0: float = 200.0
    k_max: float = 1000.0


@dataclass(frozen=True)
class DesignedSmcConfig(SmcConfig):
    """Boundary layer 4 N s: with k_hat = 200 N the layer's bandwidth is 50 rad/s."""

    phi: float = 4.0
    w: float = 1.0
    adaptation: DesignedAdaptationConfig = field(default_factory=DesignedAdaptationConfig)
    innovation_term: bool = False
    anti_windup: bool = True


@dataclass(frozen=True)
class ControllerConfig:
    law: str = "fapismc-paper"
    rate_hz: float = 1000.0
    params: QuarterCarParams = field(default_factory=QuarterCarParams)  # nominal model
    force_limit_n: float = 3000.0
    kalman: KalmanConfig = field(default_factory=KalmanConfig)
    skyhook_c_n_s_per_m: float = 2500.0
    comfort: design.ComfortWeights = field(default_factory=design.ComfortWeights)
    fapismc_paper: SmcConfig = field(default_factory=SmcConfig)
    fapismc_designed: DesignedSmcConfig = field(default_factory=DesignedSmcConfig)
    options: dict[str, Any] = field(default_factory=dict)     # for a plugin law (controller_rt.plugins)
    preview: PreviewLawConfig = field(default_factory=PreviewLawConfig)   # the preview laws'

    def __post_init__(self) -> None:
        if self.law not in LAWS:          # a plugin law (looking them up costs a few ms)
            require(registry.find(self.law) is not None, "law", self.law,
                    f"unknown controller; known: {', '.join(registry.known())}")
        require(isinstance(self.options, dict), "options", self.options,
                "must be a table ([controller.options])")
        loop_rate("rate_hz", self.rate_hz)
        within("force_limit_n", self.force_limit_n, 0.0, 1e12, "N", open_low=True)
        within("skyhook_c_n_s_per_m", self.skyhook_c_n_s_per_m, 0.0, 1e6, "N s/m")


class ControlStep(NamedTuple):
    """What one control cycle produced."""

    force: float              # the command, within the force limit, N
    clamped: bool             # the law asked for more than the limit (or for NaN)
    estimate: tuple[float, ...]   # x[k|k], before the one-step prediction
    sigma: float              # the law's sliding variable (NaN for laws without)
    k_hat: float              # its adaptive gain (NaN for laws without)


_new_tuple = tuple.__new__


class Controller:
    """One cycle: filter update with y (None if missing), one-step prediction, law, limit.

    The filter and a built-in law share one pair of rows (suspension_hil.kernel): a built-in
    law's whole cycle is one compiled call (kernel.controller_cycle; a preview law's,
    kernel.preview_controller_cycle, with its preview row). A plugin's law steps in Python
    between the compiled filter's steps."""

    def __init__(self, kf: KalmanFilter, law: Any, force_limit_n: float) -> None:
        self.kf, self.law, self.limit = kf, law, force_limit_n
        self.param_row, self.state_row = kernel.controller_rows()
        kf.share(self.param_row, self.state_row)
        if isinstance(law, BuiltinLaw):
            law.share(self.param_row, self.state_row)
        else:
            self.param_row[kernel.C_LAW] = kernel.PYTHON_LAW
        self.param_row[kernel.C_LIMIT] = force_limit_n
        self.previews = isinstance(law, PreviewLaw)
        # a built-in preview law's buffer, gains and guard: a preview row of its own
        self.preview_row = getattr(law, "preview_row", None) if isinstance(law, BuiltinLaw) \
            else None
        self.compiled = isinstance(law, BuiltinLaw) and not self.previews
        self.told_airborne = hasattr(law, "airborne")    # a law that holds still in flight
        self._cycle: Any = None          # a built-in law's compiled cycle, bound (`_bind`)

    def _bind(self, fn: Any, args: tuple[Any, ...]) -> Any:
        """`fn` for these arguments' types (kernel.bound: the same types every cycle), bound
        at the first step, so building a controller loads no numba."""
        self._cycle = kernel.bound(fn, *args)
        return self._cycle

    @property
    def force(self) -> float:
        """The command now acting on the plant."""
        return float(self.state_row[kernel.COMMAND])

    def reset(self) -> None:
        self.kf.reset()
        self.law.reset()
        self.state_row[kernel.COMMAND] = 0.0

    def pass_preview(self, preview: float, speed: float = math.nan) -> None:
        """A cycle not stepped (its frame lost, the estimator restarting): its preview reading
        and speed still move a preview law's buffer along."""
        if self.previews:
            self.law.push_preview(preview, speed)

    def step(self, y: Any, preview: float = math.nan, speed: float = math.nan) -> ControlStep:
        """`preview`: the preview sensor's newest height (NaN: none), `speed`: a VehicleSpeed
        reading in km/h (NaN: none this cycle), for the preview laws."""
        if self.compiled:
            measured = y is not None
            y0, y1, y2 = y if measured else (0.0, 0.0, 0.0)
            args: tuple[Any, ...] = (self.param_row, self.state_row, float(y0), float(y1),
                                     float(y2), measured)
            cycle = self._cycle or self._bind(kernel.controller_cycle, args)
            return _new_tuple(ControlStep, cycle(*args))     # a NamedTuple, C speed
        if self.preview_row is not None:
            measured = y is not None
            y0, y1, y2 = y if measured else (0.0, 0.0, 0.0)
            args = (self.param_row, self.state_row, self.preview_row, float(y0), float(y1),
                    float(y2), measured, float(preview), float(speed))
            cycle = self._cycle or self._bind(kernel.preview_controller_cycle, args)
            return _new_tuple(ControlStep, cycle(*args))
        kf, law = self.kf, self.law
        force = self.force
        x_post = kf.update(y, force)
        road = None
        if self.previews:
            law.push_preview(preview, speed)
            road = law.road_velocity_now()
        x_next = kf.predict(force, road)
        if self.told_airborne:
            law.airborne = kf.airborne
        u, clamped = kernel.command_limit(self.param_row, float(law.step(x_next, kf.innovation)))
        self.state_row[kernel.COMMAND] = u
        return ControlStep(u, clamped, x_post, law.sigma, law.k_hat)


def build_controller(cfg: ControllerConfig) -> Controller:
    """Design everything the law needs from the nominal model; no work is left for the loop."""
    dt = 1.0 / cfg.rate_hz
    ss = continuous_model(cfg.params)
    model = discretise(ss, dt)
    kc = cfg.kalman
    q_road = road_velocity_intensity(kc.road_class, kc.speed_kmh / 3.6)
    R = np.diag(np.square(kc.measurement_std))
    Qd = process_noise(ss, dt, q_road, kc.force_std_n, model.Bd)
    kf = KalmanFilter(model, Qd, R, cfg.params if kc.tyre_contact == "unilateral" else None)

    entry = registry.find(cfg.law)
    if entry is None:                     # ControllerConfig checked it; a law uninstalled since
        raise ConfigError("controller.law", cfg.law, "no such law")
    impl = entry.build(registry.Design(cfg, dt, ss, model, q_road, R))
    return Controller(kf, impl, cfg.force_limit_n)
