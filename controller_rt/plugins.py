"""Users' own control laws, from any installed package, by name.

A package declares a law in the entry-point group `suspension_hil.laws`:

    [project.entry-points."suspension_hil.laws"]
    groundhook = "groundhook_law:make"

`make(context)` gets a `LawContext` (the control period, the nominal quarter-car parameters and
their discrete model, the force limit, and the scenario's `[controller.options]` table) and
returns a law with the built-in laws' contract (`controller_rt.laws.Law`), found through the
same registry as they are (`controller_rt.registry.find`):

- `reset()`: back to the state of a fresh start (the node calls it when its estimator restarts);
- `step(x, innovation) -> float`: the force in N, from `x`, the Kalman estimate
  (susp_travel, body_vel, tyre_defl, wheel_vel, SI) at the instant the command acts, and
  `innovation`, the measured outputs (body_acc, susp_travel, tyre_defl) minus the predicted;
- optional `sigma` and `k_hat` attributes: two floats the traces show as the law's sliding
  variable and gain (`/control` in Rerun), NaN when absent;
- optional `signals`: a mapping of its own named floats, updated by each step, whose names are
  fixed once `make` returns; each is a trace column `law_<name>` (`/control/law` in Rerun).

The Controller around it clamps the force to the limit and flags it, so a law need not. The
name is then a controller everywhere a built-in one is: `hil sim --controller NAME`, `hil rig`,
`[controller] law`, the controller node. `load` checks the protocol before any run: a plugin
that does not import, whose `make` raises, or whose law has no `reset`/`step` or does not
return a finite number for a zero state is a `ConfigError` naming it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from importlib.metadata import EntryPoint, entry_points
from typing import Any, Mapping

import numpy as np

from controller_rt.laws import Law
from suspension_hil.config import ConfigError

GROUP = "suspension_hil.laws"


@dataclass(frozen=True)
class LawContext:
    dt: float                      # control period, s
    params: Any                    # nominal suspension_hil.vehicle.model.QuarterCarParams
    model: Any                     # its discrete model: Ad, Bd, Cd, Dd (x, u = [force, road])
    force_limit_n: float
    options: Mapping[str, Any] = field(default_factory=dict)   # [controller.options]


def available() -> dict[str, EntryPoint]:
    """Installed plugin laws by name."""
    return {ep.name: ep for ep in entry_points(group=GROUP)}


def load(name: str, context: LawContext, field_name: str = "law") -> "_Traced":
    """The plugin's law, checked against the protocol; a ConfigError naming it otherwise."""
    ep = available().get(name)
    if ep is None:
        raise ConfigError(field_name, name, f"no plugin law of that name in {GROUP}")
    where = f"plugin {name!r} ({ep.value})"
    try:
        make = ep.load()
        law = make(context)
    except Exception as err:          # noqa: BLE001 - any failure of foreign code is named
        raise ConfigError(field_name, name,
                          f"{where} failed to load: {type(err).__name__}: {err}") from err
    if not isinstance(law, Law):          # controller_rt.laws.Law: reset() and step()
        missing = [m for m in ("reset", "step") if not callable(getattr(law, m, None))]
        raise ConfigError(field_name, name, f"{where} gives a law without {missing[0]}()")
    try:
        law.reset()
        u = law.step(np.zeros(4), np.zeros(3))
        law.reset()
    except Exception as err:          # noqa: BLE001
        raise ConfigError(field_name, name, f"{where}: a step from rest raised "
                          f"{type(err).__name__}: {err}") from err
    if not isinstance(u, (int, float, np.floating, np.integer)) or not math.isfinite(u):
        raise ConfigError(field_name, name,
                          f"{where}: step() must return a finite number of N, got {u!r}")
    signals = getattr(law, "signals", None)
    if signals is not None and not (isinstance(signals, Mapping) and all(
            isinstance(k, str) and k.isidentifier() for k in signals)):
        raise ConfigError(field_name, name, f"{where}: `signals` must map names (identifiers) "
                          f"to numbers, got {signals!r}")
    return _Traced(law)


class _Traced:
    """The law with the `sigma` and `k_hat` every law shows (NaN where the plugin has none)."""

    def __init__(self, law: Any) -> None:
        self.law = law
        self._step, self.reset = law.step, law.reset
        self.signal_names = tuple(getattr(law, "signals", None) or ())

    def signal_values(self) -> tuple[float, ...]:
        signals = self.law.signals
        return tuple(float(signals.get(name, math.nan)) for name in self.signal_names)

    def step(self, x: Any, innovation: Any) -> float:
        return float(self._step(x, innovation))

    @property
    def sigma(self) -> float:
        return float(getattr(self.law, "sigma", math.nan))

    @property
    def k_hat(self) -> float:
        return float(getattr(self.law, "k_hat", math.nan))
