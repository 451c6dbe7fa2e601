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

import numpy as np

from suspension_hil.dbc import SUSPENSION_DBC
from suspension_hil.can.busload import bus_load, contract_frames
from suspension_hil.can.preview import SAMPLES as PREVIEW_SAMPLES
from suspension_hil.can.codec import Codec
from suspension_hil.runtime.record import save_npz
from suspension_hil.checks import evaluate, failed, table_md
from suspension_hil.rig.lives import early_stop, lives
from suspension_hil.rig.verdict import INTEGRITY, link_verdict
from suspension_hil.runtime.record import write_json, write_text
from suspension_hil.sim.metrics import scenario_metrics
from suspension_hil.sim.linked import merged_trace
from suspension_hil.sim.lockstep import simulate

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
    codec = Codec.from_file(SUSPENSION_DBC)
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
                     external: bool = False, stops: list[str] | None = None) -> dict:
    """The run folder's metrics.json and report.md from what the nodes wrote. `external`: the
    controller was an ECU of its own, so there is no controller report, and no `hil sim`
    reference (the scenario's law is not what ran). `stops`: the stop signals the launcher has
    noted, read just before metrics.json is written (a signal while the folder is written is
    an interruption of the run, said there)."""
    from suspension_hil.reports.plots import run_plots
    plant_report, ctrl_report = _load(out / "plant.json"), _load(out / "controller.json")
    plant_trace, ctrl_trace = _load(out / "plant_trace.npz"), _load(out / "controller_trace.npz")
    rate = scenario.plant.rate_hz
    unwritten = ""                  # the first file that could not be written, and why
    metrics: dict = {"exit_codes": codes, "failure": failure or None, "complete": False,
                     "controller": "external ECU" if external else scenario.controller.law,
                     "transport": {k: str(v) for k, v in bus_kwargs.items()}}
    frames = contract_frames(Codec.from_file(SUSPENSION_DBC),
                             {"SensorFrame": rate, "ForceCommand": rate,
                              "PreviewFrame": rate / PREVIEW_SAMPLES
                              if scenario.plant.preview.enabled else 0.0,
                              "VehicleSpeed": 1.0 / scenario.plant.speed_sensor.period_s
                              if scenario.plant.sends_speed else 0.0})
    observed = log_counts(out / "can.log")
    metrics["bus"] = {**bus_load(frames, scenario.link.nominal_bitrate),
                      "observed_frames": observed, "logger": logger,
                      "log": log_completeness(observed, logger, plant_report, ctrl_report)}
    if plant_report:
        metrics["timing"] = {
            "plant_loop": plant_report["loop"], "sensor_to_command_us": plant_report["latency_us"],
            "plant_deadline_misses": plant_report["deadline_misses"],
            "plant_realtime": plant_report["realtime"],
            "controller_compute_us": (ctrl_report or {}).get("compute_us"),
            # thread CPU time per cycle: the plant's work from wake-up to its frame sent (and
            # its wait and spin), the controller's from a frame's receive to its command sent
            "cpu_us": {"plant": plant_report["loop"].get("cpu_us"),
                       "controller": (ctrl_report or {}).get("cpu_us")},
            "controller_deadline_misses": (ctrl_report or {}).get("deadline_misses"),
            "controller_realtime": (ctrl_report or {}).get("realtime")}
        metrics["link"] = {"plant": plant_report["link"],
                           "controller": (ctrl_report or {}).get("link")}
        metrics["faults"] = plant_report["faults"]
        metrics["lifecycle"] = {
            "plant": {k: plant_report[k] for k in ("stopped_by", "fail_safe_engaged",
                                                   "fail_safe_released", "events", "cycles")},
            "controller": {k: (ctrl_report or {}).get(k) for k in (
                "stopped_by", "degraded_entered", "recovered", "events", "frames_answered",
                "predictions_only", "preview", "speed")}}
        metrics["lives"] = lives(plant_report, ctrl_report)
        stopped_early = early_stop(plant_report, ctrl_report, rate)
        if stopped_early and not metrics["failure"]:
            metrics["failure"] = stopped_early
    if plant_trace is not None:            # however short the run was (no cycle: no rows)
        trace = merged_trace(plant_trace, ctrl_trace)
        unwritten = _attempt(unwritten, "traces.npz",
                             lambda: save_npz(out / "traces.npz", trace.columns()))
    if plant_trace is not None and len(plant_trace["t"]) >= 1:
        metrics["metrics"] = scenario_metrics(trace, scenario)
        complete = len(trace.t) == scenario.steps
        metrics["complete"] = complete
        if complete and not external:
            ref = scenario_metrics(simulate(scenario), scenario)
            metrics["sim_reference"] = ref
            metrics["rig_vs_sim"] = {k: metrics["metrics"][k] / ref[k] - 1 for k in COMPARED
                                     if ref[k]}
        unwritten = _attempt(unwritten, "plots", lambda: run_plots(trace, out / "plots"))
    metrics["memory"] = memory
    if plant_report:
        metrics["timing"]["plant_windows"] = windows(plant_trace, plant_report["loop"])
    verdict = link_verdict(metrics.get("link") or {}, metrics.get("faults") or {},
                           metrics.get("lifecycle"), metrics["complete"],
                           scenario.link.monitor.max_errors)
    verdict["log"] = metrics["bus"]["log"]["verdict"]
    metrics["link_verdict"] = verdict
    if verdict["failure"] and not metrics["failure"]:
        metrics["failure"] = verdict["failure"]
    metrics["rig_quantities"] = rig_quantities(metrics, plant_trace)
    metrics["checks"] = evaluate(scenario.checks, metrics.get("metrics") or {},
                                 metrics["rig_quantities"])
    bad_checks = failed(metrics["checks"])
    if bad_checks and not metrics["failure"]:
        metrics["failure"] = f"checks failed: {', '.join(bad_checks)}"
    if unwritten and not metrics["failure"]:
        metrics["failure"] = f"writing the run folder {out} failed: {unwritten}"
    metrics["files"] = file_states(out, traced, extra_files, external)
    metrics["interrupted"] = (stops or [None])[0]
    if metrics["interrupted"] and "interrupted" not in (metrics["failure"] or ""):
        metrics["failure"] = (f"interrupted by {metrics['interrupted']} while the run folder was "
                              f"written" + (f"; {metrics['failure']}" if metrics["failure"] else ""))
    try:
        write_json(out / "metrics.json", metrics)
        write_text(out / "report.md", report_md(scenario, metrics))
    except OSError as err:
        raise RunFolderError(f"writing the run folder {out} failed: {err.strerror or err} "
                             f"(metrics.json, report.md); the run: "
                             f"{metrics['failure'] or 'no failure'}; exit codes {codes}") from err
    return metrics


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
        codec = Codec.from_file(SUSPENSION_DBC)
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


def _fmt(v, spec=".4g"):
    return "—" if v is None else format(v, spec)


def report_md(scenario, m: dict) -> str:
    lines = [f"# Rig run: {m.get('controller', scenario.controller.law)} on {scenario.plant.road}, "
             f"{scenario.plant.rate_hz:g} Hz, {scenario.run.duration_s:g} s",
             "", f"Transport: {m['transport'].get('interface')} {m['transport'].get('channel', '')}."
             f" Exit codes: {m['exit_codes']}." + (f" **Failure: {m['failure']}.**"
                                                  if m.get("failure") else ""), ""]
    if "metrics" in m:
        lines += ["| metric | rig | hil sim | rig / sim − 1 |", "|---|---|---|---|"]
        ref, diff = m.get("sim_reference", {}), m.get("rig_vs_sim", {})
        for k, v in m["metrics"].items():
            lines.append(f"| {k} | {_fmt(v)} | {_fmt(ref.get(k))} | "
                         f"{_fmt(diff.get(k), '+.2%') if k in diff else ''} |")
        lines.append("")
    t = m.get("timing")
    if t:
        lat, loop = t["sensor_to_command_us"], t["plant_loop"] or {}
        lines += ["| timing | p50 | p99 | p99.9 | max |", "|---|---|---|---|---|"]
        for label, d in (("sensor → command latency, µs", lat),
                         ("plant wake-up lateness, µs", loop.get("lateness_us")),
                         ("plant compute, µs", loop.get("compute_us")),
                         ("controller compute, µs", t["controller_compute_us"])):
            if d:
                lines.append(f"| {label} | {_fmt(d['p50'], '.0f')} | {_fmt(d['p99'], '.0f')} | "
                             f"{_fmt(d['p99.9'], '.0f')} | {_fmt(d['max'], '.0f')} |")
        cycles = max(loop.get("cycles", 0), 1)
        lines += ["", f"Plant deadline misses: {t['plant_deadline_misses']} of {cycles} cycles "
                  f"({100 * t['plant_deadline_misses'] / cycles:.3f} %); overruns "
                  f"{loop.get('overruns', 0)}; controller deadline misses "
                  f"{t['controller_deadline_misses']}.", ""]
        cpu = t.get("cpu_us") or {}
        rows = [(f"{node} {part}", d) for node in ("plant", "controller")
                for part, d in (cpu.get(node) or {}).items() if isinstance(d, dict)]
        if rows:
            lines += ["| thread CPU time per cycle, µs | mean | p50 | p99 | max |",
                      "|---|---|---|---|---|"]
            lines += [f"| {label} | {_fmt(d['mean'], '.1f')} | {_fmt(d['p50'], '.1f')} | "
                      f"{_fmt(d['p99'], '.1f')} | {_fmt(d['max'], '.0f')} |" for label, d in rows]
            lines.append("")
    link = m.get("link") or {}
    cycles = [(node, name, c["cycle"]) for node in ("plant", "controller")
              for name, c in ((link.get(node) or {}).get("received") or {}).items()
              if isinstance(c, dict) and "cycle" in c]
    if cycles:
        lines += ["| receiver | message | cycle ms | intervals | mean ms | std ms | max ms | "
                  "> 1.5 cycles |", "|---|---|---|---|---|---|---|---|"]
        lines += [f"| {node} | {name} | {c['cycle_ms']:g} | {c['intervals']} | "
                  f"{_fmt(c['mean_ms'], '.4f')} | {_fmt(c['std_ms'], '.4f')} | "
                  f"{_fmt(c['max_ms'], '.3f')} | {c['over_1_5_cycles']} |"
                  for node, name, c in cycles]
        lines.append("")
    lc = m.get("lifecycle")
    if lc:
        lines += [f"Plant: {lc['plant']['stopped_by']}; fail-safe engaged "
                  f"{lc['plant']['fail_safe_engaged']}×, released "
                  f"{lc['plant']['fail_safe_released']}×. Controller: "
                  f"{lc['controller']['stopped_by']}; degraded {lc['controller']['degraded_entered']}×,"
                  f" recovered {lc['controller']['recovered']}×.", ""]
        preview = lc["controller"].get("preview")
        if preview:
            lines += [f"Preview: {preview['frames']} frames taken, {preview['readings_missing']} "
                      f"cycles without a reading, fell back to feedback {preview['lost']}×.", ""]
        speed = lc["controller"].get("speed")
        if speed:
            lines += [f"Vehicle speed: {speed['frames']} frames taken, {speed['invalid']} marked "
                      f"invalid, the preview's speed lost {speed['losses']}×.", ""]
    if m.get("faults"):
        injected = {k: sum(v.values()) for k, v in m["faults"].items() if v}
        lines += [f"Faults injected: {injected or 'none'}.", ""]
    v = m.get("link_verdict")
    if v:
        lines += [f"**Link: {v['verdict']}.** Seen: {v['seen']}; not explained by the injected "
                  f"faults: {v['unexplained']}"
                  + (f"; control touched: {', '.join(v['control_touched'])}"
                     if v["control_touched"] else "") + ".", ""]
    lines += table_md(m.get("checks") or [])
    mem = m.get("memory") or {}
    if any(mem.values()):
        lines += ["| node memory (RSS) | after start-up MiB | at the loop's end MiB | "
                  "growth MiB/h | fitted slope MiB/h |", "|---|---|---|---|---|"]
        lines += [f"| {node} | {d['first_mib']:.1f} | {d['last_mib']:.1f} | "
                  f"{_fmt(d['growth_mib_per_h'], '.1f')} | {_fmt(d.get('slope_mib_per_h'), '.1f')} |"
                  for node, d in mem.items() if d]
        lines.append("")
    missing = [name for name, state in (m.get("files") or {}).items() if state != "written"
               and not state.startswith("present")]
    if missing:
        lines += [f"Files missing or empty: {', '.join(missing)} (see the nodes' stderr files).",
                  ""]
    lines += [f"Bus load at {m['bus']['bitrate'] / 1000:g} kbit/s (worst-case stuffing): "
              f"{100 * m['bus']['load']:.1f} %.", ""]
    logger = m["bus"].get("logger") or {}
    if logger.get("cpu_us_per_frame"):
        lines += [f"CAN log: {logger['frames']} frames received, {logger.get('written')} "
                  f"written, {logger['cpu_us_per_frame']:.1f} µs of the logger's CPU per frame; "
                  f"against what the nodes sent: **{m['bus']['log']['verdict']}**"
                  + "".join(f"; {name}: {n} frames" for name, n in
                            (logger.get("desk_written") or {}).items()) + ".", ""]
    return "\n".join(lines)
