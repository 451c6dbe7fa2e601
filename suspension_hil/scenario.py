"""A scenario: the run, plant and controller sections, read once, validated and frozen.

One TOML file can hold every section (run, plant, controller, link, timing, faults); each node
uses its own. `resolve` fills what the rig
knows and a node cannot: the controller's sample rate and its Kalman R from the plant's sensor
model (unless the file sets them), so both nodes agree.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping

from controller_rt.controller import ControllerConfig
from suspension_hil.config import ConfigError, as_dict, build, finite, require
from suspension_hil.runtime.cycle import TimingConfig
from suspension_hil.can.faults import FaultRule, parse_rules
from suspension_hil.can.link import LinkConfig
from plant_rt.plant import PlantConfig


@dataclass(frozen=True)
class RunConfig:
    duration_s: float = 3.0
    seed: int = 1

    def __post_init__(self):
        finite("duration_s", self.duration_s, positive=True)
        require(isinstance(self.seed, int) and self.seed >= 0, "seed", self.seed,
                "must be a non-negative integer")


@dataclass(frozen=True)
class Scenario:
    run: RunConfig = field(default_factory=RunConfig)
    plant: PlantConfig = field(default_factory=PlantConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    link: LinkConfig = field(default_factory=LinkConfig)
    timing: TimingConfig = field(default_factory=TimingConfig)
    faults: tuple[FaultRule, ...] = ()     # injected by the plant node's bus (both directions)

    @property
    def steps(self) -> int:
        return int(round(self.run.duration_s * self.plant.rate_hz))

    def to_dict(self) -> dict:
        return as_dict(self)


SECTIONS = ("run", "plant", "controller", "link", "timing", "faults")


def _merge(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict:
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = _merge(out[k], v)
        else:
            out[k] = v
    return out


def resolve(data: Mapping[str, Any], overrides: Mapping[str, Any] | None = None) -> Scenario:
    """Build a Scenario from plain data plus command-line overrides (same nested shape)."""
    merged = _merge(data, overrides or {})
    for key in merged:
        require(key in SECTIONS, key, merged[key], f"unknown section (known: {', '.join(SECTIONS)})")
    run = build(RunConfig, merged.get("run"), "run")
    plant = build(PlantConfig, merged.get("plant"), "plant")
    ctrl = dict(merged.get("controller") or {})
    ctrl.setdefault("rate_hz", plant.rate_hz)
    kalman = dict(ctrl.get("kalman") or {})
    kalman.setdefault("measurement_std", [c.variance ** 0.5 for c in plant.sensors.channels()])
    ctrl["kalman"] = kalman
    controller = build(ControllerConfig, ctrl, "controller")
    if controller.rate_hz != plant.rate_hz:
        raise ConfigError("controller.rate_hz", controller.rate_hz,
                          f"must equal plant.rate_hz ({plant.rate_hz}) in lockstep")
    link = build(LinkConfig, merged.get("link"), "link")
    timing = build(TimingConfig, merged.get("timing"), "timing")
    faults = merged.get("faults") or []
    require(isinstance(faults, (list, tuple)), "faults", faults,
            "must be an array of tables ([[faults]])")
    return Scenario(run, plant, controller, link, timing, parse_rules(faults))
