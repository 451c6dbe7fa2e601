"""`hil bench --rig`: the rig in real time beside the machine's own floor, interleaved in one run.

Each round runs, one after the other and with the rig's real-time settings: the cyclictest-like
loop and the plain-UDP ping-pong pair (suspension_hil.bench.floor), then the rig on the lean
`hil_udp` transport, on python-can's `udp_multicast`, and on `hil_udp` with the plant's quarter
car as an FMU (its own export, FMI 2.0 co-simulation, built for the bench), on `hil_udp` with
every frame a SecOC secured PDU (a key and freshness stores made for the bench), and on
`hil_udp` with the nodes' CPUs left to halt when idle (`timing.idle = "os"`, beside the default
"poll"), the FMU plant so too; the cyclictest-like loop runs under each idle mode, and the pair
with its CPUs left to halt as well (the like-for-like floor of the halting rigs). Rounds repeat
(three by default), so a noisy minute of the machine hits every subject alike; the report
gives the medians over the rounds and judges the targets against the floor measured in the
same run.
"""
from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

from suspension_hil.runtime.realtime import IDLE_MODES
from suspension_hil.runtime.record import plain, write_json, write_text

TRANSPORTS = ("hil_udp", "udp_multicast")
FMU_SUBJECT = "hil_udp, FMU plant"
SECOC_SUBJECT = "hil_udp, SecOC"
IDLE_OS_SUBJECT = "hil_udp, CPUs halt when idle"
FMU_IDLE_OS_SUBJECT = "hil_udp, FMU plant, CPUs halt when idle"
TARGETS = {"miss_vs_floor": 2.0, "p99_vs_floor": 2.0, "p99_us": 500.0,
           "plant_cpu_work_us": 120.0, "controller_cpu_work_us": 80.0, "fmu_extra_cpu_us": 30.0}


def cpu_model() -> str:
    """The host's CPU as /proc/cpuinfo names it (figures differ 3-4x between hosts)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "unknown"


def _load() -> list[float]:
    return [round(v, 2) for v in os.getloadavg()]


def _floor(what: str, rate_hz: float, duration_s: float, port: int,
           idle: str | None = None) -> dict:
    r = subprocess.run([sys.executable, "-m", "suspension_hil.bench.floor", what, "--rate",
                        str(rate_hz), "--duration", str(duration_s), "--port", str(port),
                        *(["--idle", idle] if idle else [])],
                       capture_output=True, text=True, timeout=duration_s * 4 + 120)
    if r.returncode != 0:
        raise RuntimeError(f"floor {what} failed: {r.stderr[-2000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def _rig(transport: str, rate_hz: float, duration_s: float, folder: Path, port: int,
         fmu: Path | None = None, timing: dict | None = None, link: dict | None = None) -> dict:
    from suspension_hil.rig.launcher import launch
    from suspension_hil.scenario import resolve
    plant = {"road": "iso8608:C", "rate_hz": rate_hz, **({"fmu": str(fmu)} if fmu else {})}
    scenario = resolve({"run": {"duration_s": duration_s}, "plant": plant,
                        "controller": {"law": "fapismc-designed", "rate_hz": rate_hz},
                        "link": {"bus": {"interface": transport, "port": port}, **(link or {})},
                        **({"timing": timing} if timing else {})})
    o = launch(scenario, folder, live=False)
    t = o.timing
    assert t is not None, f"the rig in {folder} left no timing: {o.failure}"
    cpu = t.cpu_us or {}
    return {"exit_code": o.exit_code, "folder": str(folder), "cycles": max(t.cycles, 1),
            "miss_rate": t.miss_rate or 0.0,
            "latency_us": plain(t.sensor_to_command_us),
            "plant_lateness_us": t.plant_loop["lateness_us"],
            "plant_cpu_work_us": cpu["plant"]["work"]["p50"],
            "plant_cpu_wait_us": cpu["plant"]["wait"]["p50"],
            "controller_cpu_work_us": cpu["controller"]["work"]["p50"],
            "controller_cpu_per_frame_us": cpu["controller"]["total_per_frame_mean"],
            "logger_cpu_us_per_frame": o.bus["logger"]["cpu_us_per_frame"],
            # what the host took (steal, all CPUs) and whether the misses came at its period
            "host_steal_ms": None if t.host_steal_s is None else t.host_steal_s * 1e3,
            "miss_period_s": (t.miss_period or {}).get("period_s"),
            "rig_vs_sim_max": max((abs(v) for v in (o.rig_vs_sim or {}).values()),
                                  default=None)}


def _secoc_link(folder: Path) -> dict:
    """A fresh key and both nodes' stores for the bench's SecOC rigs: their [link] lines."""
    import shutil

    from suspension_hil.can.secoc import init_stores, load_keys, make_key_file
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir(parents=True)
    make_key_file(folder / "key.hex")
    ring = load_keys(str(folder / "key.hex"))
    assert ring is not None
    init_stores(ring, folder / "stores")
    return {"secoc_key_file": str(folder / "key.hex"), "secoc_store_dir": str(folder / "stores")}


def _periodic(g: dict) -> str:
    """'1/3': of the rounds, those whose misses came at one period of the host's."""
    at, of = g.get("runs_at_a_period") or ("—", "—")
    return f"{at}/{of}"


def _median(runs: list[dict], *path: str):
    values = []
    for r in runs:
        v = r
        for key in path:
            v = v[key]
        values.append(v)
    return statistics.median(values) if values else float("nan")


def rig_bench(duration_s: float = 30.0, rate_hz: float = 1000.0, rounds: int = 3,
              out: Path | None = None) -> dict:
    out = Path(out or "runs/bench-rig")
    out.mkdir(parents=True, exist_ok=True)
    port = 42000 + os.getpid() % 5000
    result: dict = {"rate_hz": rate_hz, "duration_s": duration_s, "rounds": rounds,
                    "started": time.strftime("%Y-%m-%d %H:%M:%S %Z"), "cores": os.cpu_count(),
                    "cpu": cpu_model(),
                    "load_average_start": _load(),
                    "floor": {"cyclic": [], "pingpong": [], "pingpong_idle_os": [],
                              "cyclic_by_idle": {m: [] for m in IDLE_MODES}},
                    "rig": {t: [] for t in (*TRANSPORTS, FMU_SUBJECT, SECOC_SUBJECT,
                                            IDLE_OS_SUBJECT, FMU_IDLE_OS_SUBJECT)}}
    from suspension_hil.fmu.build import build_fmu, quarter_car_spec
    fmu = build_fmu(quarter_car_spec(), out / "quarter_car.fmu", "2.0")
    secoc = _secoc_link(out / "secoc")
    for i in range(rounds):
        print(f"bench --rig: round {i + 1}/{rounds} (load average {_load()})", flush=True)
        result["floor"]["cyclic"].append(_floor("cyclic", rate_hz, duration_s, port))
        for mode in IDLE_MODES:
            result["floor"]["cyclic_by_idle"][mode].append(
                _floor("cyclic", rate_hz, duration_s, port, mode))
        result["floor"]["pingpong"].append(_floor("pingpong", rate_hz, duration_s, port + 1))
        result["floor"]["pingpong_idle_os"].append(_floor("pingpong", rate_hz, duration_s,
                                                          port + 1, "os"))
        for t in TRANSPORTS:
            result["rig"][t].append(_rig(t, rate_hz, duration_s, out / f"{t}-{i + 1}", port + 2))
        result["rig"][FMU_SUBJECT].append(_rig("hil_udp", rate_hz, duration_s,
                                               out / f"fmu-{i + 1}", port + 2, fmu))
        result["rig"][SECOC_SUBJECT].append(_rig("hil_udp", rate_hz, duration_s,
                                                 out / f"secoc-{i + 1}", port + 2, link=secoc))
        result["rig"][IDLE_OS_SUBJECT].append(_rig("hil_udp", rate_hz, duration_s,
                                                   out / f"idle-os-{i + 1}", port + 2,
                                                   timing={"idle": "os"}))
        result["rig"][FMU_IDLE_OS_SUBJECT].append(_rig("hil_udp", rate_hz, duration_s,
                                                       out / f"fmu-idle-os-{i + 1}", port + 2,
                                                       fmu, timing={"idle": "os"}))
    result["load_average_end"] = _load()
    result["summary"] = summarise(result)
    write_json(out / "rig_bench.json", result)
    write_text(out / "rig_bench.md", report(result))
    print(report(result))
    return result


def summarise(r: dict) -> dict:
    cyc, pp = r["floor"]["cyclic"], r["floor"]["pingpong"]
    floor = {"cyclic_late_share": _median(cyc, "late_share"),
             "cyclic_lateness_p99_us": _median(cyc, "lateness_us", "p99"),
             "pingpong_miss_rate": _median(pp, "miss_rate"),
             "pingpong_rtt_p50_us": _median(pp, "rtt_us", "p50"),
             "pingpong_rtt_p99_us": _median(pp, "rtt_us", "p99"),
             "pingpong_idle_os_miss_rate": _median(r["floor"].get("pingpong_idle_os", []),
                                                   "miss_rate"),
             "cyclic_by_idle": {m: {"late_share": _median(runs, "late_share"),
                                    "lateness_p99_us": _median(runs, "lateness_us", "p99"),
                                    "lateness_max_us": _median(runs, "lateness_us", "max")}
                                for m, runs in r["floor"].get("cyclic_by_idle", {}).items()}}
    rigs = {}
    for t, runs in r["rig"].items():
        rigs[t] = {key: _median(runs, key) for key in (
            "miss_rate", "plant_cpu_work_us", "plant_cpu_wait_us", "controller_cpu_work_us",
            "controller_cpu_per_frame_us", "logger_cpu_us_per_frame")}
        rigs[t]["latency_p50_us"] = _median(runs, "latency_us", "p50")
        rigs[t]["latency_p99_us"] = _median(runs, "latency_us", "p99")
        rigs[t]["rig_vs_sim_max"] = _median([x for x in runs if x["rig_vs_sim_max"] is not None],
                                            "rig_vs_sim_max")
        rigs[t]["host_steal_ms"] = _median([x for x in runs if x.get("host_steal_ms") is not None],
                                           "host_steal_ms")
        rigs[t]["runs_at_a_period"] = [sum(x.get("miss_period_s") is not None for x in runs),
                                       len(runs)]
    lean, fmu, secoc = rigs["hil_udp"], rigs.get(FMU_SUBJECT), rigs.get(SECOC_SUBJECT)
    miss_floor = max(floor["pingpong_miss_rate"], 1.0 / (r["rate_hz"] * r["duration_s"]))
    targets = {
        "miss rate <= 2x the floor pair's": (lean["miss_rate"] <= TARGETS["miss_vs_floor"] * miss_floor),
        "latency p99 <= 2x the floor pair's RTT p99": (
            lean["latency_p99_us"] <= TARGETS["p99_vs_floor"] * floor["pingpong_rtt_p99_us"]),
        "latency p99 <= 500 us": lean["latency_p99_us"] <= TARGETS["p99_us"],
        "plant CPU work p50 <= 120 us": lean["plant_cpu_work_us"] <= TARGETS["plant_cpu_work_us"],
        "controller CPU work p50 <= 80 us": (
            lean["controller_cpu_work_us"] <= TARGETS["controller_cpu_work_us"])}
    if fmu:
        targets["FMU plant: miss rate <= 2x the floor pair's"] = (
            fmu["miss_rate"] <= TARGETS["miss_vs_floor"] * miss_floor)
        targets["FMU plant: CPU work p50 <= the native plant's + 30 us"] = (
            fmu["plant_cpu_work_us"] <= lean["plant_cpu_work_us"] + TARGETS["fmu_extra_cpu_us"])
    if secoc:
        targets["SecOC: miss rate <= 2x the floor pair's"] = (
            secoc["miss_rate"] <= TARGETS["miss_vs_floor"] * miss_floor)
    fmu_os = rigs.get(FMU_IDLE_OS_SUBJECT)
    if fmu_os:
        targets["FMU plant, CPUs halting: miss rate <= 2x the floor pair's"] = (
            fmu_os["miss_rate"] <= TARGETS["miss_vs_floor"] * miss_floor)
    return {"floor": floor, "rig": rigs, "targets": targets}


def _f(v, spec=".1f"):
    return "—" if v is None or v != v else format(v, spec)


def report(r: dict) -> str:
    s = r["summary"]
    fl, rigs = s["floor"], s["rig"]
    lines = [f"# The rig beside the machine's floor ({r['rate_hz']:g} Hz, {r['rounds']} rounds "
             f"of {r['duration_s']:g} s each, interleaved)", "",
             f"{r['started']}; {r['cores']} cores ({r.get('cpu', 'unknown')}); "
             f"load average {r['load_average_start']} at "
             f"the start, {r.get('load_average_end')} at the end. Medians over the rounds; "
             f"regenerate with `hil bench --rig --rig-duration {r['duration_s']:g} --out DIR`.",
             "", "| floor (same real-time settings) | figure |", "|---|---|",
             f"| cyclictest-like loop, wake-ups > 500 µs late | {100 * fl['cyclic_late_share']:.3f} % |",
             f"| cyclictest-like loop, lateness p99 | {_f(fl['cyclic_lateness_p99_us'])} µs |",
             f"| plain-UDP ping-pong pair, misses by the rig's rule | {100 * fl['pingpong_miss_rate']:.3f} % |",
             f"| plain-UDP ping-pong pair, round trip p50 / p99 | {_f(fl['pingpong_rtt_p50_us'])} / "
             f"{_f(fl['pingpong_rtt_p99_us'])} µs |",
             f"| the same pair, CPUs left to halt (`idle = \"os\"`), misses | "
             f"{_f(100 * fl.get('pingpong_idle_os_miss_rate', float('nan')), '.3f')} % |",
             *[f"| cyclictest-like loop, `idle = \"{m}\"`: > 500 µs late / p99 / max | "
               f"{100 * g['late_share']:.3f} % / {_f(g['lateness_p99_us'])} / "
               f"{_f(g['lateness_max_us'], '.0f')} µs |"
               for m, g in fl.get("cyclic_by_idle", {}).items()], "",
             "| rig on | misses | sensor→command p50 / p99 µs | plant CPU work / wait p50 µs | "
             "controller CPU work p50 / per frame µs | CAN log µs/frame | max rig vs sim | "
             "steal ms (runs missing at a period) |",
             "|---|---|---|---|---|---|---|---|"]
    for t, g in rigs.items():
        lines.append(f"| {t} | {100 * g['miss_rate']:.3f} % | {_f(g['latency_p50_us'], '.0f')} / "
                     f"{_f(g['latency_p99_us'], '.0f')} | {_f(g['plant_cpu_work_us'])} / "
                     f"{_f(g['plant_cpu_wait_us'])} | {_f(g['controller_cpu_work_us'])} / "
                     f"{_f(g['controller_cpu_per_frame_us'])} | {_f(g['logger_cpu_us_per_frame'])} | "
                     f"{_f(100 * g['rig_vs_sim_max'] if g['rig_vs_sim_max'] == g['rig_vs_sim_max'] else None)} % | "
                     f"{_f(g.get('host_steal_ms'), '.0f')} ({_periodic(g)}) |")
    lines += ["", "| target (hil_udp; the FMU plant's and SecOC's beside the plain rig's) | reached |",
              "|---|---|"]
    lines += [f"| {name} | {'yes' if ok else '**no**'} |" for name, ok in s["targets"].items()]
    return "\n".join(lines) + "\n"
