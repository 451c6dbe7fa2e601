"""One registry of control laws: the built-in ones and users' plugin laws are found alike.

A built-in law is registered with `@law(name)` on its builder (controller_rt.builtin_laws, in
the order that numbers them: `CmdLaw` on the bus is the index, and the DBC's value table names
them); a plugin law is an entry point of `suspension_hil.laws` (controller_rt.plugins). Both
build from the same `Design` and give an object of the same contract, `controller_rt.laws.Law`.
`find(name)` is the one lookup everything uses: the scenario's check, `build_controller`, the
command line's list.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from controller_rt import plugins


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

    def innovation_gain(self, smc) -> np.ndarray | None:
        """eq 19's measured term's gain, for a sliding law whose preset asks for it."""
        if not smc.innovation_term:
            return None
        from controller_rt import design
        return design.continuous_kalman_gain(self.ss, self.q_road, self.cfg.kalman.force_std_n,
                                             self.dt, self.R)


@dataclass(frozen=True)
class LawEntry:
    name: str
    build: Callable[[Design], Any]   # -> a controller_rt.laws.Law
    preview: bool = False            # reads the preview sensor (controller_rt.laws.PreviewLaw)
    plugin: bool = False


_BUILTIN: dict[str, LawEntry] = {}


def law(name: str, *, preview: bool = False):
    """Register the decorated `build(design) -> Law` as the built-in law `name`."""
    def register(build):
        if name in _BUILTIN:
            raise ValueError(f"a built-in law {name!r} is registered already")
        _BUILTIN[name] = LawEntry(name, build, preview)
        return build
    return register


def builtin() -> tuple[LawEntry, ...]:
    """The built-in laws, in the order that numbers them (CmdLaw)."""
    import controller_rt.builtin_laws  # noqa: F401 - registers them
    return tuple(_BUILTIN.values())


def find(name: str) -> LawEntry | None:
    """The law called `name`: a built-in one, else an installed plugin (None: no such law)."""
    for entry in builtin():
        if entry.name == name:
            return entry
    if name not in plugins.available():      # looking plugins up costs a few ms
        return None

    def build(d: Design):
        context = plugins.LawContext(d.dt, d.cfg.params, d.model, d.cfg.force_limit_n,
                                     d.cfg.options)
        return plugins.load(name, context, "controller.law")
    return LawEntry(name, build, plugin=True)


def known() -> tuple[str, ...]:
    """Every law's name: the built-in ones, then the installed plugins'."""
    return (*(e.name for e in builtin()), *plugins.available())
