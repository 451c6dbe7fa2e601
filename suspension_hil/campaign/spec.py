"""A campaign's spec: a base scenario, axes as a grid and/or seeded Monte Carlo samples, seeds.

    [campaign]
    base = "../scenarios/rig_iso_c.toml"   # relative to the spec file; optional
    duration_s = 10.0
    seeds = 5                              # 1..5, or a list of seeds

    [grid]                                 # every combination of these values
    controller = ["passive", "lqr-comfort", "fapismc-designed"]
    road_class = ["B", "C", "D"]
    # or several [[grid]] tables naming the same axes: the union of their combinations, each
    # once (one axis at a time around `nominal = {axis = value, ...}` in [campaign])

    [monte_carlo]                          # optional: `samples` draws, uniform in each range
    samples = 20
    seed = 7
    [monte_carlo.ranges]
    sprung_mass_scale = [0.8, 1.3]

Each point (axis values and a seed) is a scenario resolved like any other, keyed by a hash of
that resolved scenario, so a rerun knows what is done. AXES says what each axis sets. The link
axes (`link`, `drop_rate`, `burst_drop_rate`, `delay_cycles`) run the point through the rig's
link (sim.linked: the DBC's quantization, the monitors, seeded [[faults]] on the control
frames), some 35 times slower than the plain simulation.
"""
from __future__ import annotations

import hashlib
import itertools
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from suspension_hil.config import ConfigError, build, load_toml, require
from suspension_hil.runtime.record import dumps_json
from suspension_hil.scenario import Scenario, _merge, resolve
from suspension_hil.vehicle.model import QuarterCarParams

CONTROL_FRAMES = [0x100, 0x101]     # SensorFrame, ForceCommand
BURST_EXIT = 0.3                    # Gilbert-Elliott: mean burst of 1/0.3 = 3.3 frames


def _link(**faults):
    """Through the rig's link (sim.linked), with these [[faults]] on the plant's side."""
    return {"run": {"offline_link": True}, "faults": [f for f in faults.values() if f]}


def _burst(rate: float) -> dict | None:
    """Losses in bursts whose long-run share is `rate`: P(good -> bad) from the stationary
    share of the bad state, every frame lost while bad."""
    require(0 <= rate < 1, "burst_drop_rate", rate, "must be from 0 to below 1")
    if rate == 0:
        return None
    return {"kind": "burst", "ids": CONTROL_FRAMES, "probability": 1.0,
            "p_enter": rate * BURST_EXIT / (1 - rate), "p_exit": BURST_EXIT}


# axis -> what it sets in a scenario: setter(value, control rate in Hz) -> overrides
AXES = {
    "controller": lambda v, _: {"controller": {"law": str(v)}},
    "road_class": lambda v, _: {"plant": {"road": f"iso8608:{v}"}},
    "road": lambda v, _: {"plant": {"road": str(v)}},
    "speed_kmh": lambda v, _: {"plant": {"speed_kmh": float(v)}},
    "speed_profile": lambda v, _: {"plant": {"speed_profile": str(v)}},
    # the speed sensor's scale error (VehicleSpeed reads 1 + bias times the speed)
    "speed_bias": lambda v, _: {"plant": {"speed_sensor": {"bias_fraction": float(v)}}},
    "tyre_contact": lambda v, _: {"plant": {"tyre_contact": str(v)}},
    "sprung_mass_scale": lambda v, _: {"plant": {"sprung_mass_scale": float(v)}},
    "tyre_stiffness_scale": lambda v, _: {"plant": {"params": {
        "kt_n_per_m": QuarterCarParams().kt_n_per_m * float(v)}}},
    # the preview sensor's conditions (docs/preview.md)
    "preview_noise_m": lambda v, _: {"plant": {"preview": {"noise_std_m": float(v)}}},
    "preview_dropout_rate": lambda v, _: {"plant": {"preview": {"dropout_rate": float(v)}}},
    # the link axes: the offline run goes through the rig's link (and its quantization)
    "link": lambda v, _: {"run": {"offline_link": bool(v)}},
    "drop_rate": lambda v, _: _link(drop={"kind": "drop", "ids": CONTROL_FRAMES,
                                          "probability": float(v)} if v else None),
    "burst_drop_rate": lambda v, _: _link(burst=_burst(float(v))),
    "delay_cycles": lambda v, rate: _link(delay={"kind": "delay", "ids": [0x101],
                                                 "delay_s": float(v) / rate} if v else None),
}
# what Monte Carlo can draw
NUMERIC = ("speed_kmh", "speed_bias", "sprung_mass_scale", "tyre_stiffness_scale", "drop_rate",
           "burst_drop_rate", "preview_noise_m", "preview_dropout_rate")


@dataclass(frozen=True)
class Point:
    axes: tuple[tuple[str, Any], ...]     # (axis, value) in the spec's order
    seed: int
    scenario: Scenario

    @cached_property
    def key(self) -> str:
        """Of the resolved scenario: the same run, whatever spec asked for it."""
        return hashlib.sha256(dumps_json(self.scenario.to_dict()).encode()).hexdigest()[:16]

    def row(self) -> dict:
        return {**dict(self.axes), "seed": self.seed}


@dataclass(frozen=True)
class Campaign:
    name: str
    axes: tuple[str, ...]
    points: tuple[Point, ...]
    resolved: dict                        # the spec as understood, for the campaign folder
    nominal: dict = field(default_factory=dict)   # axis -> value the others vary around


def _axis_check(name: str, where: str) -> None:
    require(name in AXES, where, name, f"unknown axis (known: {', '.join(AXES)})")


@dataclass(frozen=True)
class CampaignHead:
    """[campaign]: the base scenario (relative to the spec), the runs' length, the seeds (a
    count from 1, or a list), the name, and the axis values the others vary around."""

    base: str | None = None
    duration_s: float | None = None
    seeds: Any = 1
    name: str | None = None
    nominal: dict | None = None

    def __post_init__(self) -> None:
        seeds = self.seeds
        if isinstance(seeds, int) and not isinstance(seeds, bool):
            require(seeds >= 1, "seeds", seeds, "must be at least 1")
        else:
            require(isinstance(seeds, list) and bool(seeds)
                    and all(isinstance(s, int) and not isinstance(s, bool) and s >= 0
                            for s in seeds),
                    "seeds", seeds, "must be a count or a list of non-negative integers")

    @property
    def seed_list(self) -> list[int]:
        """The seeds: 1..N for a count N, else the list."""
        return list(range(1, self.seeds + 1)) if isinstance(self.seeds, int) else self.seeds


@dataclass(frozen=True)
class MonteCarlo:
    """[monte_carlo]: `samples` seeded draws, uniform in each of `ranges` (numeric axes)."""

    samples: int
    seed: int = 0
    ranges: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        require(self.samples >= 1, "samples", self.samples, "must be a positive integer")
        require(isinstance(self.ranges, dict), "ranges", self.ranges,
                "must be a table of axis = [low, high]")
        for name, span in self.ranges.items():
            _axis_check(name, f"ranges.{name}")
            require(name in NUMERIC, f"ranges.{name}", span,
                    f"only numeric axes are drawn ({', '.join(NUMERIC)})")
            require(isinstance(span, list) and len(span) == 2 and span[0] <= span[1],
                    f"ranges.{name}", span, "must be [low, high]")

    def draws(self) -> list[tuple]:
        rng = np.random.default_rng(self.seed)
        return [tuple((name, round(float(rng.uniform(*self.ranges[name])), 6))
                      for name in self.ranges) for _ in range(self.samples)]


@dataclass(frozen=True)
class CampaignSpec:
    """A spec file's sections, checked as a scenario's are (config.build)."""

    campaign: CampaignHead = field(default_factory=CampaignHead)
    grid: Any = None
    monte_carlo: MonteCarlo | None = None


def load(path: Path) -> Campaign:
    path = Path(path)
    raw = load_toml(path, "campaign")
    spec = build(CampaignSpec, raw)
    head = spec.campaign
    base = {}
    if head.base is not None:
        base = load_toml((path.parent / head.base).resolve())
    if head.duration_s is not None:
        base = _merge(base, {"run": {"duration_s": head.duration_s}})
    grid, combos = _grids(spec.grid or {})
    mc_axes: tuple[str, ...] = ()
    if spec.monte_carlo is not None:
        for name, span in spec.monte_carlo.ranges.items():
            require(name not in grid, f"monte_carlo.ranges.{name}", span, "is also a grid axis")
        combos = [c + d for c in combos for d in spec.monte_carlo.draws()]
        mc_axes = tuple(spec.monte_carlo.ranges)
    points = _points(base, combos, head.seed_list)
    axes = tuple(grid) + mc_axes
    nominal = _nominal(head.nominal, axes, combos)
    name = head.name or path.stem
    resolved = {"campaign": {"name": name, "seeds": head.seed_list, "base": head.base,
                             "duration_s": head.duration_s, "nominal": nominal},
                "grid": raw.get("grid") or {}, "monte_carlo": raw.get("monte_carlo") or {},
                "points": len(points)}
    return Campaign(name, axes, tuple(points), resolved, nominal)


def _points(base: dict, combos: list, seeds: list[int]) -> list[Point]:
    """Each combination of axis values at each seed, resolved as a scenario; a bad value is
    named with the point it came in."""
    points = []
    rate = float((base.get("plant") or {}).get("rate_hz", 1000.0))
    for combo in combos:
        overrides: dict = {}
        faults = list(base.get("faults") or [])
        for name, value in combo:
            setting = AXES[name](value, rate)
            faults += setting.pop("faults", [])
            overrides = _merge(overrides, setting)
        where = ", ".join(f"{n} = {v!r}" for n, v in combo) or "the base"
        for seed in seeds:
            try:
                scenario = resolve({**base, "faults": faults},
                                   _merge(overrides, {"run": {"seed": seed}}))
            except ConfigError as err:
                raise ConfigError(err.field, err.value, f"{err.why} (point: {where})") from None
            points.append(Point(combo, seed, scenario))
    return points


def _grids(spec) -> tuple[dict, list]:
    """The axes (name -> values, of the first grid) and every combination: of one [grid], or
    of several [[grid]] tables naming the same axes (one axis at a time, say), each combination
    once."""
    grids = spec if isinstance(spec, list) else [spec]
    combos: dict = {}
    for i, grid in enumerate(grids):
        where = "grid" if len(grids) == 1 else f"grid[{i}]"
        require(isinstance(grid, dict), where, grid, "must be a table of axes")
        for name, values in grid.items():
            _axis_check(name, f"{where}.{name}")
            require(isinstance(values, list) and values, f"{where}.{name}", values,
                    "must be a non-empty list of values")
        require(list(grid) == list(grids[0]), where, list(grid),
                f"must name the axes of the first grid, in its order: {list(grids[0])}")
        for values in itertools.product(*grid.values()):
            combos.setdefault(tuple(zip(grid, values)), None)
    return dict(grids[0]), list(combos)


def _nominal(nominal, axes, combos) -> dict:
    """[campaign] nominal: the value of each axis that the others are varied around; the
    summary then shows each axis alone, the others at these values."""
    if nominal is None:
        return {}
    require(isinstance(nominal, dict) and nominal, "campaign.nominal", nominal,
            "must be a table of axis = value")
    for name, value in nominal.items():
        require(name in axes, f"campaign.nominal.{name}", value, "is not an axis of the campaign")
        require(any(dict(c).get(name) == value for c in combos), f"campaign.nominal.{name}", value,
                "is not one of the axis's values")
    return dict(nominal)


def check_executor(workers, scheduler, batch) -> str | None:
    """The command line's executor settings, checked before any run."""
    require(workers is None or workers >= 1, "--workers", workers, "must be at least 1")
    require(batch >= 0, "--batch", batch, "must be 0 (no batching) or more")
    if scheduler is None:
        return None
    require(scheduler == "local" or scheduler.startswith(("tcp://", "tls://")), "--scheduler",
            scheduler, "must be tcp://HOST:PORT (or tls://) of a Dask scheduler, or local")
    require(workers is None, "--workers", workers, "applies to local processes, not to Dask")
    try:
        import distributed  # noqa: F401
    except ImportError:
        raise ConfigError("--scheduler", scheduler, "needs Dask: pip install "
                          "'suspension-hil[cluster]'") from None
    return scheduler
