"""The run folder of a plant on a user's contract (`hil rig --dbc --map --controller external`).

What the quarter-car run folder says that means something here: exit codes and failure, the
nodes' lives, the plant loop's timing, the link (the plant's receive counts) and its verdict,
the CAN log against what the plant sent, the FMU's step cost, every mapped signal's statistics
(`signals.MESSAGE.SIGNAL.STAT`, which `[[checks]]` can name) and the files. There is no
quarter car to compare with `hil sim`, so no physical metrics.
"""
from __future__ import annotations

from pathlib import Path

from suspension_hil.checks import evaluate, failed, signal_statistics, table_md
from suspension_hil.rig.lives import early_stop, lives
from suspension_hil.rig.report import file_states, finish_folder, log_counts, _load
from suspension_hil.rig.verdict import link_verdict
from suspension_hil.runtime.record import save_npz


def write_mapped_folder(out: Path, scenario, codes: dict, failure: str, bus_kwargs: dict,
                        logger: dict | None, traced: bool, memory: dict | None,
                        extra_files: tuple[Path, ...] = (), stops: list | None = None) -> dict:
    from suspension_hil.sim.linked import load_mapping
    mapping = load_mapping(scenario)
    plant = _load(out / "plant.json")
    trace = _load(out / "plant_trace.npz")
    m: dict = {"exit_codes": codes, "failure": failure or None, "complete": False,
               "controller": "external ECU", "contract": {"dbc": mapping.dbc,
                                                          "map": mapping.map_file},
               "transport": {k: str(v) for k, v in bus_kwargs.items()}}
    m["bus"] = _bus(out, mapping, plant, logger)
    if plant:
        m.update(_plant_sections(plant))
        m["failure"] = m["failure"] or early_stop(plant, None, scenario.plant.rate_hz)
        m["complete"] = plant.get("cycles") == scenario.steps
    if trace is not None:
        m["signals"] = signal_statistics({c: trace[c] for c in mapping.columns() if c in trace})
        try:
            save_npz(out / "traces.npz", trace)
        except OSError:
            pass
    _judge(m, scenario, plant)
    m["memory"] = memory
    files = file_states(out, traced, extra_files, external=True)
    m["files"] = {k: v for k, v in files.items() if k not in ("plots/signals.png",
                                                              "plots/kf_estimate.png")}
    return finish_folder(out, m, stops, lambda metrics: report_md(scenario, metrics))


def _bus(out: Path, mapping, plant: dict | None, logger: dict | None) -> dict:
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


def _plant_sections(plant: dict) -> dict:
    return {"timing": {"plant_loop": plant["loop"], "plant_realtime": plant["realtime"]},
            "link": {"plant": plant["link"]}, "faults": plant["faults"],
            "fmu": plant.get("fmu"), "lives": lives(plant, None),
            "lifecycle": {"plant": {k: plant.get(k) for k in (
                "stopped_by", "fail_safe_engaged", "fail_safe_released", "events", "cycles")}}}


def _judge(m: dict, scenario, plant: dict | None) -> None:
    """The link verdict and the [[checks]] (on mapped signals and rig quantities)."""
    verdict = link_verdict(m.get("link") or {}, m.get("faults") or {}, m.get("lifecycle"),
                           m["complete"], scenario.link.monitor.max_errors)
    verdict["log"] = m["bus"]["log"]["verdict"]
    m["link_verdict"] = verdict
    m["failure"] = m["failure"] or verdict["failure"]
    m["checks"] = evaluate(scenario.checks, {}, {**(m.get("signals") or {}),
                                                 **_rig_quantities(m, plant)})
    bad = failed(m["checks"])
    if bad and not m["failure"]:
        m["failure"] = f"checks failed: {', '.join(bad)}"


def _rig_quantities(m: dict, plant: dict | None) -> dict:
    loop = (m.get("timing") or {}).get("plant_loop") or {}
    out = {}
    if loop.get("cycles"):
        out["miss_rate"] = (plant or {}).get("deadline_misses", 0) / loop["cycles"]
    if m.get("link_verdict"):
        out["frames_nobody_injected"] = sum(m["link_verdict"]["unexplained"].values())
    return out


def report_md(scenario, m: dict) -> str:
    c = m["contract"]
    fmu = m.get("fmu") or {}
    plant = "an FMU" if fmu.get("path") else "the native quarter car"
    lines = [f"# Rig run: {plant} on {Path(c['dbc']).name} against an external ECU, "
             f"{scenario.plant.rate_hz:g} Hz, {scenario.run.duration_s:g} s", "",
             f"Mapping {c['map']}. Exit codes: {m['exit_codes']}."
             + (f" **Failure: {m['failure']}.**" if m.get("failure") else ""), ""]
    if fmu.get("cost_us"):
        cost = fmu["cost_us"]
        what = (f"FMU {Path(fmu['path']).name} (FMI {fmu['fmi_version']} {fmu['interface']}"
                f"{', ' + fmu['solver'] if fmu.get('solver') else ''})" if fmu.get("path")
                else "The native quarter car")
        lines += [f"{what}: {fmu['cycles']} steps, set + step + get {cost.get('p50', float('nan')):.1f} µs p50, "
                  f"{cost.get('p99', float('nan')):.1f} µs p99 of thread CPU.", ""]
    v = m.get("link_verdict")
    if v:
        lines += [f"**Link: {v['verdict']}.** CAN log: {v['log']}.", ""]
    stats = m.get("signals") or {}
    names = sorted({k.rsplit(".", 1)[0] for k in stats})
    if names:
        lines += ["| signal | min | max | mean | rms |", "|---|---|---|---|---|"]
        for n in names:
            lines.append(f"| {n.removeprefix('signals.')} | "
                         + " | ".join(f"{stats[f'{n}.{s}']:.4g}" for s in
                                      ("min", "max", "mean", "rms")) + " |")
        lines.append("")
    lines += table_md(m.get("checks") or [])
    return "\n".join(lines)
