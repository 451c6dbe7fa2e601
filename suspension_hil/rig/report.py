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
from typing import Callable

import numpy as np

from suspension_hil.dbc import SUSPENSION_DBC
from suspension_hil.can.busload import bus_load, contract_frames
from suspension_hil.can.preview import SAMPLES as PREVIEW_SAMPLES
from suspension_hil.can.codec import Codec
from suspension_hil.runtime.record import save_npz
from suspension_hil.checks import evaluate, failed
from suspension_hil.rig.lives import early_stop, lives
from suspension_hil.rig.report_md import report_md
from suspension_hil.rig.verdict import INTEGRITY, link_verdict
from suspension_hil.runtime.record import write_json, write_text
from suspension_hil.sim.metrics import scenario_metrics
from suspension_hil.sim.linked import merged_trace

log = logging.getLogger(__name__)

COMPARED = ("body_acc_rms", "body_acc_wk_rms", "susp_travel_max", "tyre_load_ratio_max",
            "force_rms")


def _load(path: Path):
    if path.suffix == ".json":
        return json.loads(path.read_text()) if path.is_file() else None
    return dict(np.load(path)) if path.is_file() else None


def log_completeness(observed: dict[str, int], logger: dict | None, plant: dict | None,
                     controller: dict | None) -> dict:
    """can.log against what the nodes sent, per message: the frames of the nodes that are not
    in the log (`missing`), with what the logger says of its own losses (the kernel's drops,
    frames received but not written). Frames the plant's fault bus dropped on sending never
    reached the bus, so they are allowed for; frames it added (duplicates, stale repeats) are
    not needed to explain a shortfall."""
    codec = Codec.from_file(SUSPENSION_DBC, observer=True)
    faults = (plant or {}).get("faults") or {}
    per: dict[str, dict] = {}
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


def write_rig_folder(out: Path, scenario, codes: dict, failure: str, bus_kwargs: dict,
                     logger: dict | None = None, traced: bool = True,
                     memory: dict | None = None, extra_files: tuple[Path, ...] = (),
                     external: bool = False, stops: list[str] | None = None,
                     reference: Callable[[], dict] | None = None) -> dict:
    """The run folder's metrics.json and report.md from what the nodes wrote. `external`: the
    controller was an ECU of its own, so there is no controller report. `reference`: the
    launcher's `hil sim` of the scenario, called once the run is complete (None: no
    comparison, as with an external ECU, whose law is not the scenario's). `stops`: the stop
    signals the launcher has noted, read just before metrics.json is written (a signal while
    the folder is written is an interruption of the run, said there)."""
    plant_report, ctrl_report = _load(out / "plant.json"), _load(out / "controller.json")
    plant_trace, ctrl_trace = _load(out / "plant_trace.npz"), _load(out / "controller_trace.npz")
    metrics: dict = {"exit_codes": codes, "failure": failure or None, "complete": False,
                     "controller": "external ECU" if external else scenario.controller.law,
                     "transport": {k: str(v) for k, v in bus_kwargs.items()}}
    metrics["bus"] = _bus(out, scenario, logger, plant_report, ctrl_report)
    if plant_report:
        metrics.update(_node_sections(plant_report, ctrl_report))
        _fail(metrics, early_stop(plant_report, ctrl_report, scenario.plant.rate_hz))
    unwritten = _physics(out, scenario, metrics, plant_trace, ctrl_trace, reference)
    metrics["memory"] = memory
    if plant_report:
        metrics["timing"]["plant_windows"] = windows(plant_trace, plant_report["loop"])
    _judge(metrics, scenario, plant_trace)
    if unwritten:
        _fail(metrics, f"writing the run folder {out} failed: {unwritten}")
    metrics["files"] = file_states(out, traced, extra_files, external)
    return finish_folder(out, metrics, stops, lambda m: report_md(scenario, m))


def finish_folder(out: Path, metrics: dict, stops: list | None,
                  render: Callable[[dict], str]) -> dict:
    """The last step of a run folder: a stop signal noted while it was written makes the run
    interrupted, then metrics.json and report.md; a folder that cannot be written is a
    RunFolderError that says what the run was."""
    metrics["interrupted"] = (stops or [None])[0]
    if metrics["interrupted"] and "interrupted" not in (metrics["failure"] or ""):
        metrics["failure"] = (f"interrupted by {metrics['interrupted']} while the run folder was "
                              f"written" + (f"; {metrics['failure']}" if metrics["failure"] else ""))
    try:
        write_json(out / "metrics.json", metrics)
        write_text(out / "report.md", render(metrics))
    except OSError as err:
        raise RunFolderError(f"writing the run folder {out} failed: {err.strerror or err} "
                             f"(metrics.json, report.md); the run: "
                             f"{metrics['failure'] or 'no failure'}; exit codes "
                             f"{metrics['exit_codes']}") from err
    return metrics


def _fail(metrics: dict, why: str | None) -> None:
    """The run's failure is the first one found."""
    if why and not metrics["failure"]:
        metrics["failure"] = why


def _bus(out: Path, scenario, logger, plant_report, ctrl_report) -> dict:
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


def _node_sections(plant_report: dict, ctrl_report: dict | None) -> dict:
    """timing, link, faults, lifecycle and lives, from the nodes' reports."""
    ctrl = ctrl_report or {}
    return {
        "timing": {
            "plant_loop": plant_report["loop"], "sensor_to_command_us": plant_report["latency_us"],
            "plant_deadline_misses": plant_report["deadline_misses"],
            "plant_realtime": plant_report["realtime"],
            "controller_compute_us": ctrl.get("compute_us"),
            # thread CPU time per cycle: the plant's work from wake-up to its frame sent (and
            # its wait and spin), the controller's from a frame's receive to its command sent
            "cpu_us": {"plant": plant_report["loop"].get("cpu_us"),
                       "controller": ctrl.get("cpu_us")},
            "controller_deadline_misses": ctrl.get("deadline_misses"),
            "controller_realtime": ctrl.get("realtime")},
        "link": {"plant": plant_report["link"], "controller": ctrl.get("link")},
        "faults": plant_report["faults"],
        "lifecycle": {
            "plant": {k: plant_report[k] for k in ("stopped_by", "fail_safe_engaged",
                                                   "fail_safe_released", "events", "cycles")},
            "controller": {k: ctrl.get(k) for k in (
                "stopped_by", "degraded_entered", "recovered", "events", "frames_answered",
                "predictions_only", "preview", "speed")}},
        "lives": lives(plant_report, ctrl_report)}


def _physics(out: Path, scenario, metrics: dict, plant_trace, ctrl_trace,
             reference: Callable[[], dict] | None) -> str:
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
    metrics["metrics"] = scenario_metrics(trace, scenario)
    metrics["complete"] = len(trace.t) == scenario.steps
    if metrics["complete"] and reference is not None:
        ref = metrics["sim_reference"] = reference()
        metrics["rig_vs_sim"] = {k: metrics["metrics"][k] / ref[k] - 1 for k in COMPARED
                                 if ref[k]}
    return _attempt(unwritten, "plots", lambda: run_plots(trace, out / "plots"))


def _judge(metrics: dict, scenario, plant_trace) -> None:
    """The link verdict, the quantities [[checks]] can name, and the checks; each may fail the
    run."""
    verdict = link_verdict(metrics.get("link") or {}, metrics.get("faults") or {},
                           metrics.get("lifecycle"), metrics["complete"],
                           scenario.link.monitor.max_errors)
    verdict["log"] = metrics["bus"]["log"]["verdict"]
    metrics["link_verdict"] = verdict
    _fail(metrics, verdict["failure"])
    metrics["rig_quantities"] = rig_quantities(metrics, plant_trace)
    metrics["checks"] = evaluate(scenario.checks, metrics.get("metrics") or {},
                                 metrics["rig_quantities"])
    bad_checks = failed(metrics["checks"])
    if bad_checks:
        _fail(metrics, f"checks failed: {', '.join(bad_checks)}")


# who receives each frame of the contract: its corruptions are that node's to catch
RECEIVER = {"SensorFrame": "controller", "PlantStatus": "controller", "ForceCommand": "plant",
            "ControllerStatus": "plant"}


def rig_quantities(m: dict, plant_trace: dict | None) -> dict:
    """The link and timing quantities [[checks]] can name (suspension_hil.checks)."""
    out: dict = {}
    loop = (m.get("timing") or {}).get("plant_loop") or {}
    if loop.get("cycles"):
        out["miss_rate"] = m["timing"]["plant_deadline_misses"] / loop["cycles"]
    if m.get("link") and m.get("link_verdict"):
        codec = Codec.from_file(SUSPENSION_DBC, observer=True)
        accepted = 0
        for fid, n in ((m.get("faults") or {}).get("corrupt") or {}).items():
            name = codec.decode(int(fid, 16), b"").name
            counts = ((m["link"].get(RECEIVER.get(name, "")) or {}).get("received") or {}).get(
                name, {})
            caught = sum(counts.get(k, 0) for k in INTEGRITY)
            accepted += max(n - caught, 0)
        out["corrupt_accepted"] = accepted
        out["frames_nobody_injected"] = sum(m["link_verdict"]["unexplained"].values())
    if plant_trace is not None and len(plant_trace["t"]):
        out.update(fail_safe_episodes(plant_trace["deadline_miss"], plant_trace["fail_safe"]))
    return out


def fail_safe_episodes(miss: np.ndarray, fail_safe: np.ndarray) -> dict:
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


def _attempt(unwritten: str, name: str, write) -> str:
    """Run one write of the folder; a full or unwritable disk is noted, not raised, so that
    what can still be written is."""
    try:
        write()
    except OSError as err:
        log.error("%s not written: %s", name, err)
        return unwritten or f"{name}: {err.strerror or err}"
    return unwritten


def windows(plant_trace: dict | None, loop: dict, count: int = 10) -> list[dict] | None:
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
            window["cpu_work_p50_us"] = float(np.median(plant_trace["loop_cpu_work_us"][a:b]))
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
