"""The run folder of a plant on a user's contract (`hil rig --dbc --map --controller external`).

What the quarter-car run folder says that means something here: exit codes and failure, the
nodes' lives, the plant loop's timing, the link (the plant's receive counts) and its verdict,
the CAN log against what the plant sent, the FMU's step cost, every mapped signal's statistics
(`signals.MESSAGE.SIGNAL.STAT`, which `[[checks]]` can name) and the files. There is no
quarter car to compare with `hil sim`, so no physical metrics.
"""
from __future__ import annotations

from pathlib import Path

from suspension_hil.checks import evaluate, signal_statistics, table_md
from suspension_hil.rig.lives import early_stop, lives
from suspension_hil.rig.outcome import Json, Lifecycle, Link, NodeLink, RigOutcome, Timing
from suspension_hil.rig.report import file_states, finish_folder, log_counts, _load
from suspension_hil.rig.verdict import link_verdict
from suspension_hil.runtime.record import save_npz
from suspension_hil.mapping import Mapping
from suspension_hil.scenario import Scenario


def write_mapped_folder(out: Path, scenario: Scenario, codes: Json, failure: str, bus_kwargs: Json,
                        logger: Json | None, traced: bool, memory: Json | None,
                        extra_files: tuple[Path, ...] = (), stops: list[str] | None = None,
                        ) -> RigOutcome:
    from suspension_hil.sim.linked import load_mapping
    mapping = load_mapping(scenario)
    plant = _load(out / "plant.json")
    trace = _load(out / "plant_trace.npz")
    o = RigOutcome(codes, failure or None, "external ECU",
                   {k: str(v) for k, v in bus_kwargs.items()},
                   contract={"dbc": mapping.dbc, "map": mapping.map_file})
    o.bus = _bus(out, mapping, plant, logger)
    if plant:
        _plant_sections(o, plant)
        o.fail(early_stop(plant, None, scenario.plant.rate_hz))
        o.complete = plant.get("cycles") == scenario.steps
    if trace is not None:
        o.signals = signal_statistics({c: trace[c] for c in mapping.columns() if c in trace})
        try:
            save_npz(out / "traces.npz", trace)
        except OSError:
            pass
    _judge(o, scenario, plant)
    o.memory = memory
    files = file_states(out, traced, extra_files, external=True)
    o.files = {k: v for k, v in files.items() if k not in ("plots/signals.png",
                                                           "plots/kf_estimate.png")}
    return finish_folder(out, o, stops, lambda outcome: report_md(scenario, outcome))


def _bus(out: Path, mapping: Mapping, plant: Json | None, logger: Json | None) -> Json:
    """The CAN log against what the plant sent, per mapped message."""
    from suspension_hil.can.codec import Codec
    codec = Codec.from_file(mapping.dbc, protected=mapping.protected())
    observed = log_counts(out / "can.log")
    per = {}
    for name, n in ((plant or {}).get("link") or {}).get("sent", {}).items():
        msg = codec.message(name)
        fid = f"{msg.frame_id:08X}" if msg.is_extended_frame else f"{msg.frame_id:03X}"
        per[name] = {"sent": n, "logged": observed.get(fid, 0),
                     "missing": max(n - observed.get(fid, 0), 0)}
    missing = sum(p["missing"] for p in per.values())
    return {"observed_frames": observed, "logger": logger,
            "log": {"messages": per, "missing": missing,
                    "verdict": "complete" if not missing else
                    f"incomplete: {missing} of the {sum(p['sent'] for p in per.values())} "
                    f"frames the plant sent are not in can.log"}}


def _plant_sections(o: RigOutcome, plant: Json) -> None:
    # the plant loop's own figures: its reception of commands is the ECU's to time
    o.timing = Timing(plant["loop"], plant["realtime"],
                      plant_deadline_misses=plant.get("deadline_misses", 0))
    o.link = Link(NodeLink.from_dict(plant["link"]))
    o.faults, o.fmu, o.lives = plant["faults"], plant.get("fmu"), lives(plant, None)
    o.lifecycle = Lifecycle.from_nodes(plant, None, with_controller=False)


def _judge(o: RigOutcome, scenario: Scenario, plant: Json | None) -> None:
    """The link verdict and the [[checks]] (on mapped signals and rig quantities)."""
    o.link_verdict = link_verdict(o.link, o.faults, o.lifecycle, o.complete,
                                  scenario.link.monitor.max_errors, o.bus["log"]["verdict"])
    o.fail(o.link_verdict.failure)
    quantities = {}
    if o.timing is not None and o.timing.miss_rate is not None:
        quantities["miss_rate"] = o.timing.miss_rate
    quantities["frames_nobody_injected"] = o.link_verdict.nobody_injected
    o.checks = evaluate(scenario.checks, {}, {**(o.signals or {}), **quantities})
    if o.failed_checks:
        o.fail(f"checks failed: {', '.join(o.failed_checks)}")


def report_md(scenario: Scenario, m: RigOutcome) -> str:
    c = m.contract or {}
    fmu = m.fmu or {}
    plant = "an FMU" if fmu.get("path") else "the native quarter car"
    lines = [f"# Rig run: {plant} on {Path(c['dbc']).name} against an external ECU, "
             f"{scenario.plant.rate_hz:g} Hz, {scenario.run.duration_s:g} s", "",
             f"Mapping {c['map']}. Exit codes: {m.exit_codes}."
             + (f" **Failure: {m.failure}.**" if m.failure else ""), ""]
    if fmu.get("cost_us"):
        cost = fmu["cost_us"]
        what = (f"FMU {Path(fmu['path']).name} (FMI {fmu['fmi_version']} {fmu['interface']}"
                f"{', ' + fmu['solver'] if fmu.get('solver') else ''})" if fmu.get("path")
                else "The native quarter car")
        if fmu.get("cycles"):
            lines += [f"{what}: {fmu['cycles']} steps, set + step + get {cost['p50']:.1f} µs "
                      f"p50, {cost['p99']:.1f} µs p99 (wall time of the calls).", ""]
        else:                                  # no ECU came: nothing was stepped to time
            lines += [f"{what}: no step was made.", ""]
    v = m.link_verdict
    if v:
        lines += [f"**Link: {v.verdict}.** CAN log: {v.log}.", ""]
    stats = m.signals or {}
    names = sorted({k.rsplit(".", 1)[0] for k in stats})
    if names:
        lines += ["| signal | min | max | mean | rms |", "|---|---|---|---|---|"]
        for n in names:
            lines.append(f"| {n.removeprefix('signals.')} | "
                         + " | ".join(f"{stats[f'{n}.{s}']:.4g}" for s in
                                      ("min", "max", "mean", "rms")) + " |")
        lines.append("")
    lines += table_md(m.checks)
    return "\n".join(lines)
