"""The run folder of `hil rig`, from what the two nodes wrote.

metrics.json holds the physical metrics of `hil sim` (from the plant's truth) beside those of
`hil sim` on the same scenario (`sim_reference`, and the relative difference), `timing`, `link`,
`faults`, `bus`, the nodes' exit codes and any failure. traces.npz has the merged columns (the
controller's estimate aligned to the plant cycle it answered; NaN where it answered none).
"""
from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any, Callable

import numpy as np

from suspension_hil.dbc import SUSPENSION_DBC
from suspension_hil.can.busload import bus_load, contract_frames
from suspension_hil.can.preview import SAMPLES as PREVIEW_SAMPLES
from suspension_hil.can.codec import Codec
from suspension_hil.runtime.record import save_npz
from suspension_hil.checks import evaluate
from suspension_hil.rig.lives import early_stop, lives
from suspension_hil.rig.outcome import Json, Lifecycle, Link, NodeLink, RigOutcome, Timing
from suspension_hil.rig.report_md import report_md
from suspension_hil.rig.verdict import INTEGRITY, link_verdict
from suspension_hil.runtime.host import miss_period
from suspension_hil.runtime.record import write_json, write_text
from suspension_hil.scenario import Scenario
from suspension_hil.sim.metrics import scenario_metrics
from suspension_hil.sim.linked import merged_trace

log = logging.getLogger(__name__)

COMPARED = ("body_acc_rms", "body_acc_wk_rms", "susp_travel_max", "tyre_load_ratio_max",
            "force_rms")


def _load(path: Path) -> Any:
    if path.suffix == ".json":
        return json.loads(path.read_text()) if path.is_file() else None
    return dict(np.load(path)) if path.is_file() else None


def log_completeness(observed: dict[str, int], logger: Json | None, plant: Json | None,
                     controller: Json | None) -> Json:
    """can.log against what the nodes sent, per message: the frames of the nodes that are not
    in the log (`missing`), with what the logger says of its own losses (the kernel's drops,
    frames received but not written). Frames the plant's fault bus dropped on sending never
    reached the bus, so they are allowed for; frames it added (duplicates, stale repeats) are
    not needed to explain a shortfall."""
    codec = Codec.from_file(SUSPENSION_DBC, observer=True)
    faults = (plant or {}).get("faults") or {}
    per: dict[str, Json] = {}
    for node in (plant, controller):
        for name, n in ((node or {}).get("link") or {}).get("sent", {}).items():
            fid = f"{codec.message(name).frame_id:03X}"
            hexid = f"0x{codec.message(name).frame_id:X}"
            not_on_bus = sum((faults.get(k) or {}).get(hexid, 0) for k in ("drop", "burst"))
            logged = observed.get(fid, 0)
            per[name] = {"sent": n, "logged": logged,
                         "missing": max(n - not_on_bus - logged, 0)}
    missing = sum(p["missing"] for p in per.values())
    sent = sum(p["sent"] for p in per.values())
    logger = logger or {}
    verdict = "complete" if not missing and not logger.get("not_written") else (
        f"incomplete: {missing} of the {sent} frames the nodes sent are not in can.log"
        + (f" ({logger['kernel_drops']} dropped by the kernel)" if logger.get("kernel_drops")
           else "")
        + (f"; {logger['not_written']} received frames not written" if logger.get("not_written")
           else ""))
    return {"messages": per, "missing": missing, "verdict": verdict,
            "compared": bool(per)}


def log_counts(path: Path) -> dict[str, int]:
    """Frames per ID in a candump -l log (a cut last line, of a full disk, is not counted)."""
    counts: dict[str, int] = {}
    if path.is_file():
        text = path.read_text(errors="replace")
        whole = text[:text.rfind("\n") + 1]
        for line in whole.splitlines():
            parts = line.split()
            # (time) channel ID#DATA, and python-can 4.6 adds a fourth field (R or T)
            if len(parts) in (3, 4) and "#" in parts[2]:
                fid = parts[2].split("#")[0]
                counts[fid] = counts.get(fid, 0) + 1
    return counts


def write_rig_folder(out: Path, scenario: Scenario, codes: Json, failure: str, bus_kwargs: Json,
                     logger: Json | None = None, traced: bool = True,
                     memory: Json | None = None, extra_files: tuple[Path, ...] = (),
                     external: bool = False, stops: list[str] | None = None,
                     reference: Callable[[], Json] | None = None) -> RigOutcome:
    """The run folder's metrics.json and report.md from what the nodes wrote. `external`: the
    controller was an ECU of its own, so there is no controller report. `reference`: the
    launcher's `hil sim` of the scenario, called once the run is complete (None: no
    comparison, as with an external ECU, whose law is not the scenario's). `stops`: the stop
    signals the launcher has noted, read just before metrics.json is written (a signal while
    the folder is written is an interruption of the run, said there)."""
    plant_report, ctrl_report = _load(out / "plant.json"), _load(out / "controller.json")
    plant_trace, ctrl_trace = _load(out / "plant_trace.npz"), _load(out / "controller_trace.npz")
    o = RigOutcome(codes, failure or None, "external ECU" if external else scenario.controller.law,
                   {k: str(v) for k, v in bus_kwargs.items()})
    o.bus = _bus(out, scenario, logger, plant_report, ctrl_report)
    if plant_report:
        _node_sections(o, plant_report, ctrl_report, plant_trace, scenario.plant.rate_hz)
        o.fail(early_stop(plant_report, ctrl_report, scenario.plant.rate_hz))
    unwritten = _physics(out, scenario, o, plant_trace, ctrl_trace, reference)
    o.memory = memory
    _judge(o, scenario, plant_trace)
    if unwritten:
        o.fail(f"writing the run folder {out} failed: {unwritten}")
    o.files = file_states(out, traced, extra_files, external)
    return finish_folder(out, o, stops, lambda m: report_md(scenario, m))


def finish_folder(out: Path, o: RigOutcome, stops: list[str] | None,
                  render: Callable[[RigOutcome], str]) -> RigOutcome:
    """The last step of a run folder: a stop signal noted while it was written makes the run
    interrupted, then metrics.json and report.md; a folder that cannot be written is a
    RunFolderError that says what the run was."""
    o.interrupted = stops[0] if stops else None
    if o.interrupted and "interrupted" not in (o.failure or ""):
        o.failure = (f"interrupted by {o.interrupted} while the run folder was written"
                     + (f"; {o.failure}" if o.failure else ""))
    try:
        write_json(out / "metrics.json", o)
        write_text(out / "report.md", render(o))
    except OSError as err:
        raise RunFolderError(f"writing the run folder {out} failed: {err.strerror or err} "
                             f"(metrics.json, report.md); the run: "
                             f"{o.failure or 'no failure'}; exit codes {o.exit_codes}") from err
    return o


def _bus(out: Path, scenario: Scenario, logger: Json | None, plant_report: Json | None,
         ctrl_report: Json | None) -> Json:
    """The contract's nominal bus load, the frames the CAN log holds, and whether the log is
    complete against what the nodes sent."""
    rate = scenario.plant.rate_hz
    frames = contract_frames(Codec.from_file(SUSPENSION_DBC),
                             {"SensorFrame": rate, "ForceCommand": rate,
                              "PreviewFrame": rate / PREVIEW_SAMPLES
                              if scenario.plant.preview.enabled else 0.0,
                              "VehicleSpeed": 1.0 / scenario.plant.speed_sensor.period_s
                              if scenario.plant.sends_speed else 0.0})
    observed = log_counts(out / "can.log")
    return {**bus_load(frames, scenario.link.nominal_bitrate), "observed_frames": observed,
            "logger": logger, "log": log_completeness(observed, logger, plant_report, ctrl_report)}


def _node_sections(o: RigOutcome, plant_report: Json, ctrl_report: Json | None,
                   plant_trace: Json | None, rate_hz: float) -> None:
    """timing, link, faults, lifecycle and lives, from the nodes' reports."""
    o.timing = Timing.from_nodes(
        plant_report, ctrl_report, windows(plant_trace, plant_report["loop"]),
        None if plant_trace is None else miss_period(plant_trace["deadline_miss"], rate_hz))
    o.link = Link(NodeLink.from_dict(plant_report["link"]),
                  NodeLink.from_dict((ctrl_report or {}).get("link")))
    o.faults = plant_report["faults"]
    o.lifecycle = Lifecycle.from_nodes(plant_report, ctrl_report)
    o.lives = lives(plant_report, ctrl_report)


def _physics(out: Path, scenario: Scenario, o: RigOutcome, plant_trace: Json | None,
             ctrl_trace: Json | None, reference: Callable[[], Json] | None) -> str:
    """traces.npz, the physical metrics, the comparison with `hil sim` on a complete run, and
    the plots; returns the first file that could not be written, and why ("" if none)."""
    from suspension_hil.reports.plots import run_plots
    unwritten = ""
    if plant_trace is None:
        return unwritten
    trace = merged_trace(plant_trace, ctrl_trace)   # however short the run (no cycle: no rows)
    unwritten = _attempt(unwritten, "traces.npz",
                         lambda: save_npz(out / "traces.npz", trace.columns()))
    if len(plant_trace["t"]) < 1:
        return unwritten
    o.metrics = scenario_metrics(trace, scenario)
    o.complete = len(trace.t) == scenario.steps
    if o.complete and reference is not None:
        ref = o.sim_reference = reference()
        o.rig_vs_sim = {k: o.metrics[k] / ref[k] - 1 for k in COMPARED if ref[k]}
    return _attempt(unwritten, "plots", lambda: run_plots(trace, out / "plots"))


def _judge(o: RigOutcome, scenario: Scenario, plant_trace: Json | None) -> None:
    """The link verdict, the quantities [[checks]] can name, and the checks; each may fail the
    run."""
    o.link_verdict = link_verdict(o.link, o.faults, o.lifecycle, o.complete,
                                  scenario.link.monitor.max_errors, o.bus["log"]["verdict"])
    o.fail(o.link_verdict.failure)
    o.rig_quantities = rig_quantities(o, plant_trace)
    o.checks = evaluate(scenario.checks, o.metrics or {}, o.rig_quantities)
    if o.failed_checks:
        o.fail(f"checks failed: {', '.join(o.failed_checks)}")


# who receives each frame of the contract: its corruptions are that node's to catch
RECEIVER = {"SensorFrame": "controller", "PlantStatus": "controller", "ForceCommand": "plant",
            "ControllerStatus": "plant"}


def rig_quantities(o: RigOutcome, plant_trace: Json | None) -> Json:
    """The link and timing quantities [[checks]] can name (suspension_hil.checks)."""
    out: Json = {}
    if o.timing is not None and o.timing.miss_rate is not None:
        out["miss_rate"] = o.timing.miss_rate
    if o.link is not None and o.link_verdict is not None:
        codec = Codec.from_file(SUSPENSION_DBC, observer=True)
        sides = o.link.nodes()
        accepted = 0
        for fid, n in ((o.faults or {}).get("corrupt") or {}).items():
            name = codec.decode(int(fid, 16), b"").name
            side = sides.get(RECEIVER.get(name, ""))
            receipt = side.received.get(name) if side else None
            caught = receipt.total(INTEGRITY) if receipt else 0
            accepted += max(n - caught, 0)
        out["corrupt_accepted"] = accepted
        out["frames_nobody_injected"] = o.link_verdict.nobody_injected
    if plant_trace is not None and len(plant_trace["t"]):
        out.update(fail_safe_episodes(plant_trace["deadline_miss"], plant_trace["fail_safe"]))
    return out


def fail_safe_episodes(miss: np.ndarray, fail_safe: np.ndarray) -> Json:
    """The longest run of missed commands up to each fail-safe engagement, and the most cycles
    with commands back before each release (0 when it never engaged)."""
    miss, on = np.asarray(miss) > 0, np.asarray(fail_safe) > 0
    engage = np.flatnonzero(on[1:] & ~on[:-1]) + 1
    release = np.flatnonzero(~on[1:] & on[:-1]) + 1
    to_engage, to_release = [], []
    for e in engage:
        good = np.flatnonzero(~miss[:e + 1])
        to_engage.append(int(e - good[-1]) if good.size else int(e + 1))
        after = release[release > e]
        if after.size:
            back = np.flatnonzero(~miss[e:after[0] + 1])
            to_release.append(int(after[0] - (e + back[0])) if back.size else 0)
    return {"fail_safe_cycles": max(to_engage, default=0),
            "recovery_cycles": max(to_release, default=0)}


class RunFolderError(OSError):
    """The run folder cannot take its metrics (a full disk, say): the message says what the
    run was, since metrics.json cannot."""


def _attempt(unwritten: str, name: str, write: Callable[[], object]) -> str:
    """Run one write of the folder; a full or unwritable disk is noted, not raised, so that
    what can still be written is."""
    try:
        write()
    except OSError as err:
        log.error("%s not written: %s", name, err)
        return unwritten or f"{name}: {err.strerror or err}"
    return unwritten


def windows(plant_trace: Json | None, loop: Json, count: int = 10) -> list[Json] | None:
    """The plant's timing in `count` equal windows of the run (does anything grow over it?):
    misses, latency p99, wake-up lateness p99 and the loop's CPU work p50 per window."""
    if plant_trace is None or len(plant_trace["t"]) < count:
        return None
    n = len(plant_trace["t"])
    edges = np.linspace(0, n, count + 1).astype(int)
    out = []
    for a, b in zip(edges[:-1], edges[1:]):
        lat = plant_trace["latency_us"][a:b]
        lat = lat[np.isfinite(lat)]
        window = {"from_s": float(plant_trace["t"][a]), "cycles": int(b - a),
                  "misses": int(np.nansum(plant_trace["deadline_miss"][a:b])),
                  "latency_p99_us": float(np.percentile(lat, 99)) if lat.size else None}
        if "loop_cpu_work_us" in plant_trace:
            window["lateness_p99_us"] = float(np.percentile(plant_trace["loop_lateness_us"][a:b], 99))
            cpu = plant_trace["loop_cpu_work_us"][a:b]
            cpu = cpu[np.isfinite(cpu)]               # the cycles whose CPU was sampled
            window["cpu_work_p50_us"] = float(np.median(cpu)) if cpu.size else None
        out.append(window)
    return out


EXPECTED = ("scenario.toml", "can.log", "plant.json", "controller.json", "plant_trace.npz",
            "controller_trace.npz", "traces.npz", "plots/signals.png", "plots/kf_estimate.png",
            "memory.csv", "report.md", "metrics.json")


def file_states(out: Path, traced: bool, extra: tuple[Path, ...] = (),
                external: bool = False) -> dict[str, str]:
    """Every file a run folder should hold (and `extra` ones asked for): present (with its
    size), empty or missing (the node's stderr file says why one is missing). report.md and
    metrics.json are written last."""
    states = {}
    names = tuple(n for n in EXPECTED if not (external and n.startswith("controller")))
    names += ("recording.rrd",) if traced else ()
    names += tuple(str(p.relative_to(out)) if p.is_relative_to(out) else str(p) for p in extra)
    for name in names:
        path = out / name
        if name in ("report.md", "metrics.json"):
            states[name] = "written"
        elif not path.is_file():
            states[name] = "missing"
        else:
            size = path.stat().st_size
            states[name] = f"present ({size} bytes)" if size else "empty"
    return states
