"""A scenario: the run, plant and controller sections, read once, validated and frozen.

One TOML file can hold every section (run, plant, controller, link, timing, faults); each node
uses its own. `resolve` fills what the rig
knows and a node cannot: the controller's sample rate and its Kalman R from the plant's sensor
model (unless the file sets them), so both nodes agree.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping

from controller_rt.controller import PREVIEW_LAWS, ControllerConfig
from suspension_hil.config import ConfigError, as_dict, build, finite, require
from suspension_hil.runtime.cycle import TimingConfig
from suspension_hil.can.settings import FaultRule, LinkConfig, parse_rules
from suspension_hil.checks import Check, parse_checks
from plant_rt.plant import PlantConfig


@dataclass(frozen=True)
class RunConfig:
    duration_s: float = 3.0
    seed: int = 1
    trace_segment_s: float = 300.0    # a rig node's .rrd is written in files of this much
    offline_link: bool = False        # hil sim through the rig's link and [[faults]] (sim.linked)

    def __post_init__(self) -> None:
        finite("duration_s", self.duration_s, positive=True)
        finite("trace_segment_s", self.trace_segment_s, positive=True)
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
    checks: tuple[Check, ...] = ()         # the run's verdict (suspension_hil.checks)

    @property
    def steps(self) -> int:
        return int(round(self.run.duration_s * self.plant.rate_hz))

    def __post_init__(self) -> None:
        rate = self.plant.rate_hz
        require(self.steps >= 1, "run.duration_s", self.run.duration_s,
                f"gives no cycle at {rate:g} Hz (at least {1 / rate:g} s)")
        require(self.steps <= MAX_STEPS, "run.duration_s", self.run.duration_s,
                f"{self.steps} cycles: every node keeps its traces in memory (about "
                f"{TRACE_BYTES_PER_STEP} bytes a cycle), so a run is at most {MAX_STEPS} cycles "
                f"({MAX_STEPS / rate:.0f} s at {rate:g} Hz)")

    def to_dict(self) -> dict[str, Any]:
        return as_dict(self)


SECTIONS = ("run", "plant", "controller", "link", "timing", "faults", "checks")
ARRAYS = ("faults", "checks")            # arrays of tables: [[faults]], [[checks]]
# Each node preallocates its per-cycle records for the whole run (plant: ~30 float columns and
# the loop's 5; controller: ~20), so the bound keeps a node under ~2.5 GiB, `hil sim` likewise.
TRACE_BYTES_PER_STEP = 320
MAX_STEPS = 7_200_000           # two hours at 1 kHz


def _merge(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = _merge(out[k], v)
        else:
            out[k] = v
    return out


def _check_shapes(data: Mapping[str, Any], where: str = "") -> None:
    """Every section a table ([[faults]] an array of them), every table's tables too, before
    anything is merged: a scalar where a table belongs is an error, never replaced."""
    for key, value in data.items():
        field = f"{where}{key}"
        if not where and key in ARRAYS:
            require(isinstance(value, (list, tuple)), field, value,
                    f"must be an array of tables ([[{key}]])")
            for i, entry in enumerate(value):
                require(isinstance(entry, Mapping), f"{field}[{i}]", entry,
                        f"must be a table ([[{key}]])")
            continue
        if not where:
            require(isinstance(value, Mapping), field, value, f"must be a table ([{key}])")
        if isinstance(value, Mapping):
            _check_shapes(value, f"{field}.")


def resolve(data: Mapping[str, Any], overrides: Mapping[str, Any] | None = None) -> Scenario:
    """Build a Scenario from plain data plus command-line overrides (same nested shape)."""
    for source in (data, overrides or {}):
        _check_shapes(source)
    merged = _merge(data, overrides or {})
    for key in merged:
        require(key in SECTIONS, key, merged[key], f"unknown section (known: {', '.join(SECTIONS)})")
    run = build(RunConfig, merged.get("run"), "run")
    plant = build(PlantConfig, merged.get("plant"), "plant")
    ctrl = dict(merged.get("controller") or {})
    ctrl.setdefault("rate_hz", plant.rate_hz)
    require(isinstance(ctrl.get("kalman", {}), Mapping), "controller.kalman",
            ctrl.get("kalman"), "must be a table ([controller.kalman])")
    kalman = dict(ctrl.get("kalman") or {})
    kalman.setdefault("measurement_std", [c.variance ** 0.5 for c in plant.sensors.channels()])
    kalman.setdefault("tyre_contact", plant.tyre_contact)
    ctrl["kalman"] = kalman      # its speed stays a design point (the road noise it assumes)
    # with speed_source = "scenario", the speed a preview law assumes is the plant's unless a
    # scenario sets it apart (a speed-error experiment, which the commands then say)
    require(isinstance(ctrl.get("preview", {}), Mapping), "controller.preview",
            ctrl.get("preview"), "must be a table ([controller.preview])")
    ctrl["preview"] = {"speed_kmh": plant.speed_kmh, **(ctrl.get("preview") or {})}
    controller = build(ControllerConfig, ctrl, "controller")
    if controller.law in PREVIEW_LAWS and plant.preview.enabled \
            and controller.preview.speed_source == "bus":
        require(plant.sends_speed, "controller.preview.speed_source", "bus",
                "needs the VehicleSpeed frame, which [plant.speed_sensor] enabled = false turns "
                "off: turn it on, or set speed_source = \"scenario\" to assume "
                f"{controller.preview.speed_kmh:g} km/h")
    if controller.rate_hz != plant.rate_hz:
        raise ConfigError("controller.rate_hz", controller.rate_hz,
                          f"must equal plant.rate_hz ({plant.rate_hz}) in lockstep")
    link = build(LinkConfig, merged.get("link"), "link")
    timing = build(TimingConfig, merged.get("timing"), "timing")
    return Scenario(run, plant, controller, link, timing, parse_rules(merged.get("faults") or []),
                    parse_checks(merged.get("checks") or []))
