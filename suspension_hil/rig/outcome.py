"""A rig run's outcome, typed: timing, the link as each node received it, the nodes' lives and
lifecycle, the link's verdict and the checks, read by attribute where they used to travel as
nested dicts read through `.get()` chains.

The post-run steps build a `RigOutcome` from the nodes' reports (plant.json, controller.json);
the verdict, the checks, report.md, JUnit and the benchmarks read it; metrics.json is its
serialisation (`to_dict`, the keys as they were) and `RigOutcome.from_dict` reads one back, so a
test or a benchmark holds the same type the launcher did. Sections a run has none of (no
controller, a plant that never reported) are None, and null in metrics.json.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Mapping

from suspension_hil.checks import CheckResult, failed
from suspension_hil.runtime.lifecycle import EXIT_INTERRUPTED, EXIT_OK
from suspension_hil.runtime.record import plain

EXIT_FAILED = 1                     # a node failed, the link or a check failed the run

Json = dict[str, Any]


@dataclass(frozen=True)
class Spread:
    """A distribution of µs figures (runtime.cycle.percentiles_us): NaN when it had none."""
    n: int
    p50: float
    p99: float
    p99_9: float
    max: float
    mean: float | None = None            # thread CPU figures keep their mean too

    @classmethod
    def from_dict(cls, d: Mapping[str, Any] | None) -> Spread | None:
        if not d:
            return None
        return cls(d.get("n", 0), d["p50"], d["p99"], d["p99.9"], d["max"], d.get("mean"))

    def to_dict(self) -> Json:
        out = {} if self.mean is None else {"mean": self.mean}
        return {**out, "n": self.n, "p50": self.p50, "p99": self.p99, "p99.9": self.p99_9,
                "max": self.max}


@dataclass(frozen=True)
class Receipt:
    """What a node's monitor counted of one message: every kind (monitor.FAULT_COUNTS and the
    frames, accepted, validity episodes), whether it ended valid, its first losses and the
    arrival intervals of its accepted frames."""
    name: str
    counts: dict[str, int]
    valid: bool = False
    losses: list[Any] = field(default_factory=list)
    cycle: dict[str, Any] | None = None

    def __getitem__(self, kind: str) -> int:
        return self.counts.get(kind, 0)

    def total(self, kinds: tuple[str, ...]) -> int:
        return sum(self[k] for k in kinds)

    @classmethod
    def from_dict(cls, name: str, d: Mapping[str, Any]) -> Receipt:
        counts = {k: v for k, v in d.items() if k not in ("valid", "losses", "cycle")}
        return cls(name, counts, bool(d.get("valid")), list(d.get("losses") or []),
                   d.get("cycle"))

    def to_dict(self) -> Json:
        return {**self.counts, "valid": self.valid, "losses": self.losses,
                **({"cycle": self.cycle} if self.cycle is not None else {})}


@dataclass(frozen=True)
class NodeLink:
    """One node's side of the link: frames sent per message, what it received per message,
    what its receiver and transport refused before any message (garbage, foreign sources,
    unknown IDs, error and remote frames), and SecOC's state where a key was configured."""
    sent: dict[str, int]
    received: dict[str, Receipt]
    receiver: dict[str, int]
    transport: dict[str, int]
    send_errors: int = 0
    secoc: dict[str, Any] | None = None

    @classmethod
    def from_dict(cls, d: Mapping[str, Any] | None) -> NodeLink | None:
        if d is None:
            return None
        received = dict(d.get("received") or {})
        receiver = received.pop("receiver", {}) or {}
        return cls(dict(d.get("sent") or {}),
                   {n: Receipt.from_dict(n, c) for n, c in received.items()
                    if isinstance(c, Mapping)},
                   dict(receiver), dict(d.get("transport") or {}), d.get("send_errors", 0),
                   d.get("secoc"))

    def to_dict(self) -> Json:
        return {"sent": self.sent, "send_errors": self.send_errors,
                "received": {"receiver": self.receiver,
                             **{n: r.to_dict() for n, r in self.received.items()}},
                "transport": self.transport,
                **({"secoc": self.secoc} if self.secoc is not None else {})}


@dataclass(frozen=True)
class Link:
    """Both nodes' sides (None: a node that did not report, as an external ECU)."""
    plant: NodeLink | None = None
    controller: NodeLink | None = None

    def nodes(self) -> dict[str, NodeLink]:
        return {n: s for n, s in (("plant", self.plant), ("controller", self.controller)) if s}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any] | None) -> Link | None:
        if d is None:
            return None
        return cls(NodeLink.from_dict(d.get("plant")), NodeLink.from_dict(d.get("controller")))



@dataclass(frozen=True)
class PlantLife:
    stopped_by: str | None = None
    fail_safe_engaged: int = 0
    fail_safe_released: int = 0
    events: list[Any] = field(default_factory=list)
    cycles: int = 0


@dataclass(frozen=True)
class ControllerLife:
    """None throughout for an external ECU, which reports nothing."""
    stopped_by: str | None = None
    degraded_entered: int | None = None
    recovered: int | None = None
    events: list[Any] | None = None
    frames_answered: int | None = None
    predictions_only: int | None = None
    preview: dict[str, Any] | None = None
    speed: dict[str, Any] | None = None


@dataclass(frozen=True)
class Lifecycle:
    """What each node went through: its stop, the plant's fail-safe, the controller's
    degradations, the preview and speed readings it took."""
    plant: PlantLife
    controller: ControllerLife | None = None

    @classmethod
    def from_nodes(cls, plant: Mapping[str, Any], controller: Mapping[str, Any] | None,
                   with_controller: bool = True) -> Lifecycle:
        given: dict[str, Any] = {f.name: plant.get(f.name) for f in dataclasses.fields(PlantLife)}
        p = PlantLife(**given)
        if not with_controller:
            return cls(p)
        c = controller or {}
        return cls(p, ControllerLife(**{f.name: c.get(f.name)
                                        for f in dataclasses.fields(ControllerLife)}))

    @classmethod
    def from_dict(cls, d: Mapping[str, Any] | None) -> Lifecycle | None:
        if d is None:
            return None
        return cls.from_nodes(d["plant"], d.get("controller"), "controller" in d)

    def to_dict(self) -> Json:
        out: Json = {"plant": plain(self.plant)}
        if self.controller is not None:
            out["controller"] = plain(self.controller)
        return out


@dataclass(frozen=True)
class Timing:
    """The plant loop's figures (cycles, overruns, lateness, compute, thread CPU), the
    sensor→command latency, both nodes' deadline misses, real-time setup and CPU per cycle, and
    the plant's timing in ten windows of the run."""
    plant_loop: dict[str, Any]
    plant_realtime: dict[str, Any]
    sensor_to_command_us: Spread | None = None
    plant_deadline_misses: int | None = None
    controller_compute_us: Spread | None = None
    cpu_us: dict[str, Any] | None = None
    controller_deadline_misses: int | None = None
    controller_realtime: dict[str, Any] | None = None
    plant_windows: list[dict[str, Any]] | None = None
    miss_period: dict[str, Any] | None = None     # misses at one period of the host's
    host_steal_s: float | None = None              # CPU the hypervisor took, all CPUs

    @property
    def cycles(self) -> int:
        return int(self.plant_loop.get("cycles", 0))

    @property
    def miss_rate(self) -> float | None:
        misses = self.plant_deadline_misses
        return misses / self.cycles if self.cycles and misses is not None else None

    @classmethod
    def from_nodes(cls, plant: Mapping[str, Any], controller: Mapping[str, Any] | None,
                   plant_windows: list[dict[str, Any]] | None = None,
                   miss_period: dict[str, Any] | None = None) -> Timing:
        c = controller or {}
        return cls(plant["loop"], plant["realtime"], Spread.from_dict(plant.get("latency_us")),
                   plant.get("deadline_misses"), Spread.from_dict(c.get("compute_us")),
                   # thread CPU time per cycle: the plant's work from wake-up to its frame sent
                   # (and its wait and spin), the controller's from a frame's receive to its
                   # command sent
                   {"plant": plant["loop"].get("cpu_us"), "controller": c.get("cpu_us")},
                   c.get("deadline_misses"), c.get("realtime"), plant_windows, miss_period,
                   plant.get("host_steal_s"))

    @classmethod
    def from_dict(cls, d: Mapping[str, Any] | None) -> Timing | None:
        if d is None:
            return None
        return cls(d["plant_loop"], d["plant_realtime"],
                   Spread.from_dict(d.get("sensor_to_command_us")),
                   d.get("plant_deadline_misses"), Spread.from_dict(d.get("controller_compute_us")),
                   d.get("cpu_us"), d.get("controller_deadline_misses"),
                   d.get("controller_realtime"), d.get("plant_windows"),
                   d.get("miss_period"), d.get("host_steal_s"))


@dataclass(frozen=True)
class LinkVerdict:
    """The link's word (verdict.CLEAN ...), what both receivers saw by kind, what the injected
    faults do not explain, what that could have done to control, the failure it makes (None if
    it makes none), and the CAN log's completeness."""
    verdict: str
    seen: dict[str, int]
    unexplained: dict[str, int]
    control_touched: list[str]
    failure: str | None
    log: str | None = None

    @property
    def nobody_injected(self) -> int:
        return sum(self.unexplained.values())

    @classmethod
    def from_dict(cls, d: Mapping[str, Any] | None) -> LinkVerdict | None:
        if d is None:
            return None
        return cls(d["verdict"], d["seen"], d["unexplained"], list(d["control_touched"]),
                   d["failure"], d.get("log"))


@dataclass
class RigOutcome:
    """Everything a `hil rig` run's folder says of it; metrics.json is `to_dict()`.

    Built in steps by the post-run code (rig.report, rig.mapped_report), so not frozen."""
    exit_codes: dict[str, int | None]
    failure: str | None
    controller: str
    transport: dict[str, str]
    complete: bool = False
    contract: dict[str, str] | None = None          # a user's DBC and mapping
    bus: dict[str, Any] = field(default_factory=dict)
    timing: Timing | None = None
    link: Link | None = None
    faults: dict[str, dict[str, int]] | None = None
    fmu: dict[str, Any] | None = None
    lifecycle: Lifecycle | None = None
    lives: dict[str, Any] | None = None
    metrics: dict[str, float] | None = None         # the physics, from the plant's truth
    sim_reference: dict[str, float] | None = None
    rig_vs_sim: dict[str, float] | None = None
    signals: dict[str, float] | None = None         # mapped signals' statistics
    memory: dict[str, Any] | None = None
    link_verdict: LinkVerdict | None = None
    rig_quantities: dict[str, Any] = field(default_factory=dict)
    checks: list[CheckResult] = field(default_factory=list)
    files: dict[str, str] = field(default_factory=dict)
    interrupted: str | None = None

    def fail(self, why: str | None) -> None:
        """The run's failure is the first one found."""
        if why and not self.failure:
            self.failure = why

    @property
    def exit_code(self) -> int:
        """What `hil rig` exits with: what metrics.json says (a signal after it was written
        changes neither)."""
        if self.interrupted:
            return EXIT_INTERRUPTED
        return EXIT_FAILED if self.failure else EXIT_OK

    @property
    def failed_checks(self) -> list[str]:
        return failed(self.checks)

    # sections a quarter-car run always writes, and those only some runs have
    _ALWAYS = ("exit_codes", "failure", "complete", "controller", "transport", "bus", "memory",
               "link_verdict", "rig_quantities", "checks", "files", "interrupted")

    def to_dict(self) -> Json:
        out: Json = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if value is not None or f.name in self._ALWAYS:
                out[f.name] = plain(value)
        return out

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> RigOutcome:
        """A metrics.json read back (of this version's rig; the mapped rig's too)."""
        return cls(
            exit_codes=d["exit_codes"], failure=d.get("failure"), controller=d["controller"],
            transport=d["transport"], complete=d.get("complete", False),
            contract=d.get("contract"), bus=d.get("bus") or {},
            timing=Timing.from_dict(d.get("timing")), link=Link.from_dict(d.get("link")),
            faults=d.get("faults"), fmu=d.get("fmu"),
            lifecycle=Lifecycle.from_dict(d.get("lifecycle")), lives=d.get("lives"),
            metrics=d.get("metrics"), sim_reference=d.get("sim_reference"),
            rig_vs_sim=d.get("rig_vs_sim"), signals=d.get("signals"), memory=d.get("memory"),
            link_verdict=LinkVerdict.from_dict(d.get("link_verdict")),
            rig_quantities=d.get("rig_quantities") or {},
            checks=[CheckResult.from_dict(c) for c in d.get("checks") or []],
            files=d.get("files") or {}, interrupted=d.get("interrupted"))
