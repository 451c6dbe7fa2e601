"""report.md of a `hil rig` run folder: the outcome in metrics.json, as a reader takes it in,
one section per part of it (the physics against `hil sim`, timing, the receive cycles, the
nodes' lives, the faults and the link's verdict, the checks, memory, files, the bus)."""
from __future__ import annotations

from typing import Any

from suspension_hil.checks import table_md
from suspension_hil.rig.outcome import RigOutcome, Spread
from suspension_hil.scenario import Scenario


def _fmt(v: Any, spec: str = ".4g") -> str:
    return "—" if v is None else format(v, spec)


def report_md(scenario: Scenario, m: RigOutcome) -> str:
    """report.md of a run folder from its outcome: one section per part of it, each left out
    when the run has none of it."""
    lines = [f"# Rig run: {m.controller} on {scenario.plant.road}, "
             f"{scenario.plant.rate_hz:g} Hz, {scenario.run.duration_s:g} s",
             "", f"Transport: {m.transport.get('interface')} {m.transport.get('channel', '')}."
             f" Exit codes: {m.exit_codes}." + (f" **Failure: {m.failure}.**"
                                               if m.failure else ""), ""]
    for section in (_metrics_md, _timing_md, _cycles_md, _lifecycle_md, _verdict_md):
        lines += section(m)
    lines += table_md(m.checks)
    for section in (_memory_md, _files_md, _bus_md):
        lines += section(m)
    return "\n".join(lines)


def _metrics_md(m: RigOutcome) -> list[str]:
    if m.metrics is None:
        return []
    lines = ["| metric | rig | hil sim | rig / sim − 1 |", "|---|---|---|---|"]
    ref, diff = m.sim_reference or {}, m.rig_vs_sim or {}
    for k, v in m.metrics.items():
        lines.append(f"| {k} | {_fmt(v)} | {_fmt(ref.get(k))} | "
                     f"{_fmt(diff.get(k), '+.2%') if k in diff else ''} |")
    return lines + [""]


def _timing_md(m: RigOutcome) -> list[str]:
    t = m.timing
    if t is None:
        return []
    loop = t.plant_loop or {}
    lines = ["| timing | p50 | p99 | p99.9 | max |", "|---|---|---|---|---|"]
    for label, d in (("sensor → command latency, µs", t.sensor_to_command_us),
                     ("plant wake-up lateness, µs", Spread.from_dict(loop.get("lateness_us"))),
                     ("plant compute, µs", Spread.from_dict(loop.get("compute_us"))),
                     ("controller compute, µs", t.controller_compute_us)):
        if d:
            lines.append(f"| {label} | {_fmt(d.p50, '.0f')} | {_fmt(d.p99, '.0f')} | "
                         f"{_fmt(d.p99_9, '.0f')} | {_fmt(d.max, '.0f')} |")
    cycles = max(t.cycles, 1)
    misses = t.plant_deadline_misses or 0
    lines += ["", f"Plant deadline misses: {misses} of {cycles} cycles "
              f"({100 * misses / cycles:.3f} %); overruns "
              f"{loop.get('overruns', 0)}; controller deadline misses "
              f"{t.controller_deadline_misses}.", ""]
    if t.miss_period:
        mp = t.miss_period
        lines += [f"The misses came at a period of {mp['period_s'] * 1e3:.0f} ms: "
                  f"{mp['at_phase']} of {mp['episodes']} episodes began within a cycle of one "
                  "phase of it. "
                  "That is a period of the host's, not of the rig's (a hypervisor's CPU quota "
                  "is enforced per period): where the idle pollers keep every CPU busy "
                  "(`timing.idle = \"poll\"`), try `timing.idle = \"os\"` "
                  "(docs/rig.md of the project, \"The CPUs never halt\").", ""]
    if t.host_steal_s is not None:
        lines += [f"CPU time the host took from this machine during the run (steal, all "
                  f"CPUs): {t.host_steal_s * 1e3:.0f} ms.", ""]
    cpu = t.cpu_us or {}
    rows = [(f"{node} {part}", d) for node in ("plant", "controller")
            for part, d in (cpu.get(node) or {}).items() if isinstance(d, dict)]
    if rows:
        lines += ["| thread CPU time per cycle, µs | mean | p50 | p99 | max |",
                  "|---|---|---|---|---|"]
        lines += [f"| {label} | {_fmt(d['mean'], '.1f')} | {_fmt(d['p50'], '.1f')} | "
                  f"{_fmt(d['p99'], '.1f')} | {_fmt(d['max'], '.0f')} |" for label, d in rows]
        sampled = [(d["n"], d["cycles"]) for _, d in rows if d.get("cycles")]
        if sampled:
            lines += ["", f"Sampled cycles: {sampled[0][0]} of {sampled[0][1]} "
                          "(`timing.cpu_sample_every`: the CPU clock is a system call)."]
        lines.append("")
    return lines


def _cycles_md(m: RigOutcome) -> list[str]:
    sides = m.link.nodes() if m.link else {}
    cycles = [(node, name, r.cycle) for node, side in sides.items()
              for name, r in side.received.items() if r.cycle is not None]
    if not cycles:
        return []
    lines = ["| receiver | message | cycle ms | intervals | mean ms | std ms | max ms | "
             "> 1.5 cycles |", "|---|---|---|---|---|---|---|---|"]
    lines += [f"| {node} | {name} | {c['cycle_ms']:g} | {c['intervals']} | "
              f"{_fmt(c['mean_ms'], '.4f')} | {_fmt(c['std_ms'], '.4f')} | "
              f"{_fmt(c['max_ms'], '.3f')} | {c['over_1_5_cycles']} |"
              for node, name, c in cycles]
    return lines + [""]


def _lifecycle_md(m: RigOutcome) -> list[str]:
    lc = m.lifecycle
    if lc is None or lc.controller is None:
        return []
    plant, ctrl = lc.plant, lc.controller
    lines = [f"Plant: {plant.stopped_by}; fail-safe engaged {plant.fail_safe_engaged}×, "
             f"released {plant.fail_safe_released}×. Controller: {ctrl.stopped_by}; degraded "
             f"{ctrl.degraded_entered}×, recovered {ctrl.recovered}×.", ""]
    preview = ctrl.preview
    if preview:
        guard = preview.get("tyre_guard_cycles")
        lines += [f"Preview: {preview['frames']} frames taken, {preview['readings_missing']} "
                  f"cycles without a reading, fell back to feedback {preview['lost']}×"
                  + (f", the tyre guard acting on {guard} cycles" if guard is not None else "")
                  + ".", ""]
    speed = ctrl.speed
    if speed:
        lines += [f"Vehicle speed: {speed['frames']} frames taken, {speed['invalid']} marked "
                  f"invalid, the preview's speed lost {speed['losses']}×.", ""]
    return lines


def _verdict_md(m: RigOutcome) -> list[str]:
    lines = []
    if m.faults:
        injected = {k: sum(v.values()) for k, v in m.faults.items() if v}
        lines += [f"Faults injected: {injected or 'none'}.", ""]
    v = m.link_verdict
    if v:
        lines += [f"**Link: {v.verdict}.** Seen: {v.seen}; not explained by the injected "
                  f"faults: {v.unexplained}"
                  + (f"; control touched: {', '.join(v.control_touched)}"
                     if v.control_touched else "") + ".", ""]
    return lines + _secoc_md(m)


def _secoc_md(m: RigOutcome) -> list[str]:
    """What SecOC did: each node's trip, the trip it locked its peer on, what it refused."""
    secured = {n: side for n, side in (m.link.nodes() if m.link else {}).items() if side.secoc}
    if not secured:
        return []
    parts = []
    for name, side in secured.items():
        sec = side.secoc or {}
        refused = {f"{msg} {kind}": r[kind] for msg, r in side.received.items()
                   for kind in ("bad_mac", "not_fresh", "other_rig") if r[kind]}
        parts.append(f"{name} trip {sec['trip']}, peer locked on {sec['peer_trips'] or 'none'}, "
                     f"refused {refused or 'none'}")
    sec = next(iter(secured.values())).secoc or {}
    return [f"**SecOC:** every frame a {sec['frame_bytes']}-byte CAN FD secured PDU "
            f"(AES-128-CMAC, {sec['mac_bits']}-bit MAC, key id {sec['key_id']}); "
            + "; ".join(parts) + ".", ""]


def _memory_md(m: RigOutcome) -> list[str]:
    mem = m.memory or {}
    if not any(mem.values()):
        return []
    lines = ["| node memory (RSS) | after start-up MiB | at the loop's end MiB | "
             "growth MiB/h | fitted slope MiB/h |", "|---|---|---|---|---|"]
    lines += [f"| {node} | {d['first_mib']:.1f} | {d['last_mib']:.1f} | "
              f"{_fmt(d['growth_mib_per_h'], '.1f')} | {_fmt(d.get('slope_mib_per_h'), '.1f')} |"
              for node, d in mem.items() if d]
    return lines + [""]


def _files_md(m: RigOutcome) -> list[str]:
    missing = [name for name, state in m.files.items() if state != "written"
               and not state.startswith("present")]
    if not missing:
        return []
    return [f"Files missing or empty: {', '.join(missing)} (see the nodes' stderr files).", ""]


def _bus_md(m: RigOutcome) -> list[str]:
    lines = [f"Bus load at {m.bus['bitrate'] / 1000:g} kbit/s (worst-case stuffing): "
             f"{100 * m.bus['load']:.1f} %.", ""]
    logger = m.bus.get("logger") or {}
    if logger.get("cpu_us_per_frame"):
        lines += [f"CAN log: {logger['frames']} frames received, {logger.get('written')} "
                  f"written, {logger['cpu_us_per_frame']:.1f} µs of the logger's CPU per frame; "
                  f"against what the nodes sent: **{m.bus['log']['verdict']}**"
                  + "".join(f"; {name}: {n} frames" for name, n in
                            (logger.get("desk_written") or {}).items()) + ".", ""]
    return lines
