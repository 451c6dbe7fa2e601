"""`hil bench [--quick] [--out DIR]`: every figure of the project in one run, each beside what a
user would use instead, measured in the same run; written to bench.json and bench.md.

Nothing is hard-coded: every number is a ratio or a percentile of samples taken here and now,
with the machine, its load and the library versions recorded beside them.
"""
from __future__ import annotations

import os
import platform
import threading
import time
import uuid
from importlib import metadata
from pathlib import Path

import numpy as np

from controller_rt.controller import FEEDBACK_LAWS as LAWS
from suspension_hil.runtime.cycle import percentiles_us
from suspension_hil.bench import baselines as B
from suspension_hil.bench.rigbench import cpu_model
from suspension_hil.bench.measures import codec_frame_us, controller_step_us, rig_run, sim_speed

LIBRARIES = ("numpy", "scipy", "control", "python-can", "cantools", "autosar-e2e", "rerun-sdk")


def machine() -> dict:
    versions = {}
    for lib in LIBRARIES:
        try:
            versions[lib] = metadata.version(lib)
        except metadata.PackageNotFoundError:
            versions[lib] = None
    return {"machine": platform.machine(), "cpu": cpu_model(), "cores": os.cpu_count(),
            "kernel": platform.release(), "python": platform.python_version(),
            "load_average": list(os.getloadavg()), "libraries": versions,
            "started": time.strftime("%Y-%m-%d %H:%M:%S %Z")}


# -- sections ---------------------------------------------------------------------------------

def simulation(duration_s: float, repeats: int) -> dict:
    # numba loaded first: `simulate` then runs the kernel at any length (sim.lockstep: a short
    # run in a fresh process steps the objects, whose cost the start-up section shows)
    from suspension_hil.sim import batch  # noqa: F401
    out = {"duration_s": duration_s, "agreement": {}, "x_realtime": {}}
    for law in ("passive", "lqr"):
        walls = {}
        for _ in range(repeats):
            runs = B.baseline_trajectories(B.ideal_scenario(law, duration_s))
            for name, (_, wall) in runs.items():
                walls.setdefault(name, []).append(wall)
        ref = runs["hil_sim"][0]
        scale = float(np.max(np.abs(ref)))
        out["agreement"][law] = {name: float(np.max(np.abs(x - ref)) / scale)
                                 for name, (x, _) in runs.items() if name != "hil_sim"}
        out["x_realtime"][law] = {name: duration_s / float(np.median(w)) for name, w in walls.items()
                                  if name != "hil_sim"}
    # hil sim's own speed, every law alike: runs back to back (a 3 ms run between
    # python-control's 65 ms ones starts with cold caches, and measured the passive law slowest)
    for law in ("passive", "lqr", "fapismc-paper", "fapismc-designed", "lqr-preview",
                "fapismc-preview"):
        out["x_realtime"].setdefault(law, {})["hil_sim"] = sim_speed(law, duration_s, repeats)
    from suspension_hil.sim.lockstep import simulate_objects
    for law in out["x_realtime"]:               # the objects the nodes run, stepped in Python
        out["x_realtime"][law]["objects"] = sim_speed(law, duration_s, repeats, simulate_objects)
    return out


def campaigns(quick: bool) -> dict:
    from suspension_hil.bench.campaigns import campaign_run, kernel_throughput
    # the campaign first: its launcher's peak memory is the bench process's so far, and the
    # workers it forks count the pages they inherit, so the kernel's batches (two threads'
    # at once) would be counted in a campaign's memory
    campaign = campaign_run(5 if quick else 25, 2.0 if quick else 10.0)
    return {"kernel": kernel_throughput(50 if quick else 250, 2.0 if quick else 10.0),
            "campaign": campaign}


def controller_steps(steps: int) -> dict:
    return {law: controller_step_us(law, steps) for law in LAWS}


def _rtt_on(interface: str, n: int, rate_hz: float) -> dict:
    """Round trips through an echo node on `interface` at `rate_hz`."""
    import subprocess
    import sys

    import can

    from suspension_hil.can.bus import LOOPBACK_GROUP, BusConfig, open_bus
    from suspension_hil.bench.echo import STOP_ID, serve
    port = 42000 + os.getpid() % 10000
    proc = thread = None
    if interface == "virtual":
        config = BusConfig("virtual", channel=uuid.uuid4().hex)
        far = open_bus(config)
        thread = threading.Thread(target=lambda: (serve(far, 5.0), far.shutdown()))
        thread.start()
    else:
        channel = LOOPBACK_GROUP if interface in ("udp_multicast", "hil_udp") else "vcan0"
        config = BusConfig(interface, channel=channel, port=port, sender="plant")
        proc = subprocess.Popen([sys.executable, "-m", "suspension_hil.bench.echo", "-i", interface, "-c", channel,
                                 "--port", str(port)], stdout=subprocess.PIPE, text=True)
        proc.stdout.readline()
    bus = open_bus(config)
    msg = can.Message(arbitration_id=0x100, data=bytes(8), is_extended_id=False)
    for _ in range(100):                         # until the echo answers (multicast join)
        bus.send(msg)
        if bus.recv(0.05) is not None:
            break
    while bus.recv(0.05) is not None:
        pass
    rtt, lost = [], 0
    for _ in B.paced(n, rate_hz):
        t0 = time.perf_counter()
        bus.send(msg)
        if bus.recv(0.5) is None:
            lost += 1
        else:
            rtt.append((time.perf_counter() - t0) * 1e6)
    bus.send(can.Message(arbitration_id=STOP_ID, data=b"", is_extended_id=False))
    bus.recv(1.0)
    bus.shutdown()
    if proc:
        proc.wait(15)
        proc.stdout.close()
    if thread:
        thread.join(10)
    return {**percentiles_us(rtt), "lost": lost}


def transports(n: int) -> dict:
    from suspension_hil.can.bus import has_netdev, kernel_has_can
    out = {"rate_hz": 1000.0, "plain_udp": percentiles_us(B.udp_ping_pong_us(n))}
    for interface in ("virtual", "udp_multicast", "hil_udp"):
        out[interface] = _rtt_on(interface, n, 1000.0)
    if kernel_has_can() and has_netdev("vcan0"):
        out["socketcan"] = _rtt_on("socketcan", n, 1000.0)
    else:
        out["socketcan"] = {"n": 0, "note": "no SocketCAN in this kernel or no vcan0"}
    return out


def loop_timing(n: int) -> dict:
    from suspension_hil.runtime.cycle import PeriodicLoop, TimingConfig
    from suspension_hil.runtime.trace import TraceRecorder, rerun_available

    def periodic(recorder: bool) -> dict:
        arrays = {"/bench": {f"s{i}": np.zeros(n) for i in range(8)}}
        t = np.arange(n) / 1000.0
        rows = [0]
        rec = None
        if recorder and rerun_available():
            import tempfile
            tmp = tempfile.mkdtemp()
            rec = TraceRecorder.create(Path(tmp) / "b.rrd", "bench", arrays, t, t + time.time(),
                                       lambda: rows[0]).start()
        loop = PeriodicLoop(0.001, TimingConfig(gc_freeze=False), n)

        def work(k, _due):
            for a in arrays["/bench"].values():
                a[k] = k
            rows[0] = k + 1
        stats = loop.run(work)
        if rec:
            rec.close()
        return percentiles_us(stats.lateness_us[: stats.cycles])
    return {"sleep_loop": percentiles_us(B.sleep_loop_lateness_us(n)),
            "periodic_loop": periodic(False),
            "periodic_loop_with_recorder": periodic(True)}


def plant_cycle(cycles: int, out: Path) -> dict:
    from suspension_hil.bench.measures import plant_cycle_us
    return plant_cycle_us(cycles, out / "fmus")


def rig_rates(duration_s: float) -> dict:
    out = {}
    for rate in (500.0, 1000.0, 2000.0):
        r = rig_run(duration_s, rate)
        out[f"{rate:g}"] = {k: r[k] for k in ("deadline_miss_rate", "overruns", "cycles",
                                               "sensor_to_command_us", "plant_lateness_us",
                                               "transport", "load_before", "load_after")}
    return out


def bus_loads() -> dict:
    from suspension_hil.bench.measures import contract_bus_load
    rates = (125_000, 250_000, 500_000, 1_000_000)
    return {**{str(b): {"load": v["load"], "bit_s": v["bit_s"]}
               for b, v in contract_bus_load(rates).items()},
            "secured": {str(b): {"load": v["load"], "data_bitrate": v["data_bitrate"]}
                        for b, v in contract_bus_load(rates, secured=True).items()}}


# -- the run and its report ------------------------------------------------------------------

def run_suite(quick: bool, out: Path) -> dict:
    n = 500 if quick else 3000
    res = {"quick": quick, "machine": machine()}
    from suspension_hil.bench.startup import startup
    steps = [("startup", lambda: startup(2 if quick else 5)),
             ("simulation", lambda: simulation(2.0 if quick else 10.0, 1 if quick else 7)),
             ("controller_step_us", lambda: controller_steps(2000 if quick else 10000)),
             ("codec_frame_us", lambda: codec_frame_us(2000 if quick else 10000)),
             ("transport_rtt_us", lambda: transports(n)),
             ("loop_lateness_us", lambda: loop_timing(n)),
             ("rig", lambda: rig_rates(2.0 if quick else 10.0)),
             ("campaigns", lambda: campaigns(quick)),
             ("plant_cycle_us", lambda: plant_cycle(2000 if quick else 10000, out)),
             ("bus_load", bus_loads)]
    for name, fn in steps:
        print(f"bench: {name} ...", flush=True)
        res[name] = fn()
    res["machine"]["load_average_end"] = list(os.getloadavg())
    out.mkdir(parents=True, exist_ok=True)
    from suspension_hil.runtime.record import write_json, write_text
    write_json(out / "bench.json", res)
    write_text(out / "bench.md", report(res))
    return res


def _f(v, spec=".1f"):
    return "—" if v is None or (isinstance(v, float) and not np.isfinite(v)) else format(v, spec)


def report(r: dict) -> str:
    m = r["machine"]
    L = [f"# Benchmarks{' (quick)' if r['quick'] else ''}", "",
         f"{m['started']}; {m['machine']}, {m['cores']} cores, kernel {m['kernel']}, Python "
         f"{m['python']}; load average {' '.join(f'{x:.2f}' for x in m['load_average'])} at the "
         f"start, {' '.join(f'{x:.2f}' for x in m['load_average_end'])} at the end.",
         "Libraries: " + ", ".join(f"{k} {v}" for k, v in m["libraries"].items()) + ".",
         "Every figure below was measured in this run; regenerate with `hil bench --out DIR`.", ""]
    if "startup" in r:
        from suspension_hil.bench.startup import report as startup_report
        L += startup_report(r["startup"])
    for section in (_simulation_md, _controller_step_md, _codec_md, _transport_md, _lateness_md, _campaigns_md, _plant_cycle_md, _rig_md):
        L += section(r)
    return "\n".join(L) + "\n"


def _simulation_md(r: dict) -> list[str]:
    """The offline simulation against python-control and scipy."""
    L: list[str] = []
    s = r["simulation"]
    L += ["## Offline simulation, 1 kHz, ISO 8608 C", "",
          "| closed loop | hil sim ×RT | the objects ×RT | python-control ×RT | scipy dlsim ×RT "
          "| scipy lsim ×RT | max deviation vs hil sim |",
          "|---|---|---|---|---|---|---|"]
    for law, x in s["x_realtime"].items():
        agree = s["agreement"].get(law)
        dev = (f"{max(agree.values()):.1e} (relative)" if agree else "no LTI equivalent")
        L.append(f"| {law} | {_f(x['hil_sim'])} | {_f(x.get('objects'))} | "
                 f"{_f(x.get('python_control'))} | {_f(x.get('scipy_dlsim'))} | "
                 f"{_f(x.get('scipy_lsim'))} | {dev} |")
    lq = s["x_realtime"]["lqr"]
    worst = min(x["hil_sim"] for law, x in s["x_realtime"].items()
                if not law.endswith("-preview"))
    worst_all = min(x["hil_sim"] for x in s["x_realtime"].values())
    L += ["", f"Agreement: passive and LQR (plant + KF + gain + one-step delay written as one LTI "
          f"system) with ideal sensors and actuator; scipy `lsim` (continuous plant, road velocity "
          f"held over each step) for the passive plant only; tolerance stated: 1e-6 relative. "
          f"`hil sim` runs the compiled lockstep (`kernel.run_batch`, `run_preview_batch` for "
          f"the preview laws, a batch of one, design and trace included); *the objects* are "
          f"the plant's and controller's objects the real-time nodes run, stepped one cycle at a time from Python (`simulate_objects`), "
          f"calling the same compiled functions (`suspension_hil.kernel`), to the same bits "
          f"(tests/test_batch.py); the preview laws with their sensor at 50 km/h. Target "
          f"≥ 3000× on the slowest built-in law: of the feedback laws {_f(worst, '.0f')}×, "
          f"**{'met' if worst >= 3000 else 'missed'}**; preview laws included "
          f"{_f(worst_all, '.0f')}×, **{'met' if worst_all >= 3000 else 'missed'}**; ahead of "
          f"python-control: on LQR "
          f"{lq['hil_sim'] / lq['python_control']:.1f}× python-control's closed loop, "
          f"**{'ahead' if lq['hil_sim'] > lq['python_control'] else 'behind'}**; "
          f"the objects are {lq['hil_sim'] / lq['objects']:.0f}× slower than the kernel.", ""]
    return L


def _controller_step_md(r: dict) -> list[str]:
    """The controller's step, per law."""
    L: list[str] = []
    L += ["## Controller step (KF + law)", "", "| law | p50 µs | p99 µs | max µs |", "|---|---|---|---|"]
    for law, p in r["controller_step_us"].items():
        L.append(f"| {law} | {_f(p['p50'], '.2f')} | {_f(p['p99'], '.2f')} | {_f(p['max'])} |")
    return L


def _codec_md(r: dict) -> list[str]:
    """The codec per sensor frame, and SecOC's cost."""
    L: list[str] = []
    c = r["codec_frame_us"]
    L += ["", "## Codec, per sensor frame", "", "| path | p50 µs | p99 µs |", "|---|---|---|"]
    for k, label in (("codec", "encode + E2E + decode + check (project)"),
                     ("codec_and_monitor", "the same + receive monitor (project)"),
                     ("raw_cantools", "raw cantools encode(strict=False) + decode")):
        L.append(f"| {label} | {_f(c[k]['p50'], '.2f')} | {_f(c[k]['p99'], '.2f')} |")
    L += ["", f"**Behind** raw cantools by {c['codec']['p50'] / c['raw_cantools']['p50']:.2f}× "
          f"at the median: clamping and flagging in Python, the AUTOSAR E2E calls and result "
          f"tuples; raw cantools checks nothing.", ""]
    if "command_authenticated" in c:
        a, b = c["command"]["p50"], c["command_authenticated"]["p50"]
        L += [f"A ForceCommand encoded and decoded: {_f(a, '.2f')} µs; as SecOC's secured PDU "
              f"(AES-128-CMAC secured and verified, `[link] secoc_key_file`) {_f(b, '.2f')} µs, "
              f"+{_f(b - a, '.2f')} µs a frame (target: SecOC's part ≤ 10 µs).", ""]
    return L


def _transport_md(r: dict) -> list[str]:
    """Round trips per transport."""
    L: list[str] = []
    t = r["transport_rtt_us"]
    L += ["## Round trips at 1 kHz", "", "| transport | p50 µs | p99 µs | max µs | lost |",
          "|---|---|---|---|---|"]
    for k in ("plain_udp", "virtual", "udp_multicast", "hil_udp", "socketcan"):
        p = t[k]
        L.append(f"| {k} | {_f(p.get('p50'))} | {_f(p.get('p99'))} | {_f(p.get('max'))} | "
                 f"{p.get('lost', p.get('note', ''))} |")
    if t["udp_multicast"].get("p50"):
        L += ["", f"Both without busy-polling (blocking receives, as python-can's tools do; the rig "
              f"polls where a frame is due, see `hil bench --rig`): the lean `hil_udp` costs "
              f"{t['hil_udp']['p50'] / t['plain_udp']['p50']:.1f}× and python-can's loopback "
              f"multicast bus {t['udp_multicast']['p50'] / t['plain_udp']['p50']:.1f}× "
              f"a plain UDP ping-pong at the median: python-can's Bus layer and message objects on "
              f"both, and for python-can's bus msgpack framing and the own-frame filter as well."]
    return L


def _lateness_md(r: dict) -> list[str]:
    """Loop wake-up lateness."""
    L: list[str] = []
    lt = r["loop_lateness_us"]
    L += ["", "## Loop wake-up lateness at 1 kHz", "", "| loop | p50 µs | p99 µs | max µs |",
          "|---|---|---|---|"]
    for k, label in (("sleep_loop", "plain time.sleep(next - now)"),
                     ("periodic_loop", "suspension_hil.runtime.cycle.PeriodicLoop (sleep, then 50 µs spin)"),
                     ("periodic_loop_with_recorder", "PeriodicLoop + Rerun recorder thread")):
        p = lt[k]
        L.append(f"| {label} | {_f(p.get('p50'))} | {_f(p.get('p99'))} | {_f(p.get('max'))} |")
    L += ["", f"**Ahead:** the periodic loop wakes {lt['sleep_loop']['p50'] / max(lt['periodic_loop']['p50'], 1e-3):.0f}× "
          f"closer to its deadline at the median than the plain sleep loop (the kernel's timer "
          f"slack is spent spinning); the tail (p99, max) is the machine's scheduling, which "
          f"neither loop controls.", ""]
    return L


def _campaigns_md(r: dict) -> list[str]:
    """The batched kernel and a campaign."""
    L: list[str] = []
    k, c = r["campaigns"]["kernel"], r["campaigns"]["campaign"]
    mem = c["peak_rss_mib"]
    L += ["## Campaigns", "",
          "| what | figure | target |", "|---|---|---|",
          f"| batched kernel alone, one process, {k['vehicles']} × {k['duration_s']:g} s "
          f"fapismc-designed at 1 kHz (best / median of 3) | "
          f"{_f(k['kernel_x_realtime_best'], '.0f')}× / {_f(k['kernel_x_realtime_median'], '.0f')}×"
          f" | ≥ 10 000× |",
          f"| the same batch with its setup, noise draws and metrics | "
          f"{_f(k['x_realtime_best'], '.0f')}× / {_f(k['x_realtime_median'], '.0f')}× | |",
          *([f"| the batched kernel on {k['cores']} threads, one range of vehicles each "
             f"(best / median of 3) | {_f(a['kernel_x_realtime_best'], '.0f')}× / "
             f"{_f(a['kernel_x_realtime_median'], '.0f')}× | ≥ 50 000× on 2 cores |",
             f"| the same with the noise draws, on {k['cores']} threads | "
             f"{_f(a['stepping_x_realtime_median'], '.0f')}× (one thread "
             f"{_f(k['stepping_x_realtime_median'], '.0f')}×) | |",
             f"| the same with its setup and metrics, on {k['cores']} threads | "
             f"{_f(a['x_realtime_best'], '.0f')}× / {_f(a['x_realtime_median'], '.0f')}× | |"]
            if (a := k.get("all_cores")) else []),
          f"| a {c['runs']}-run × {c['duration_s']:g} s campaign on {c['workers']} local "
          f"processes, spec to plots | {_f(c['wall_s'])} s, {_f(c['x_realtime'], '.0f')}× | "
          f"{'≤ 120 s' if c['runs'] >= 1000 else ''} |",
          f"| its peak memory: launcher + {c['workers']} × largest worker | "
          f"{_f(mem['launcher'], '.0f')} + {c['workers']} × {_f(mem['largest_worker'], '.0f')} "
          f"≤ {_f(mem['bound_total'], '.0f')} MiB | ≤ 2048 MiB |", "",
          "Throughput is vehicle-seconds simulated per wall second; the campaign counts "
          "everything `hil campaign` does (resolving 4 controllers × Monte Carlo draws × 10 seeds, "
          "road synthesis, the runs, the table, summary and plots), and runs before the kernel's "
          "batches. The launcher's peak is the whole bench process's so far. The threads share one process's setup and metrics "
          "(Python, one at a time); a campaign's workers are processes, one a core, each "
          "stepping its batch on one thread.", ""]
    return L


def _plant_cycle_md(r: dict) -> list[str]:
    """A plant cycle, native and as an FMU."""
    L: list[str] = []
    pc = r.get("plant_cycle_us")
    if pc:
        L += ["## A plant cycle, native and as an FMU", "",
              "| vehicle | p50 µs | p99 µs | over native at p50 |", "|---|---|---|---|"]
        for k, label in (("native", "native quarter car (plant_rt.quarter_car)"),
                         ("fmu_2.0", "the same car, FMI 2.0 co-simulation FMU"),
                         ("fmu_3.0", "the same car, FMI 3.0 co-simulation FMU"),
                         ("fmu_me_2.0", "the same car, FMI 2.0 model exchange (FMPy's Euler, "
                                        "1 step a cycle; no target)")):
            if k not in pc:
                continue
            over = pc[k].get("over_native_p50_us")
            L.append(f"| {label} | {_f(pc[k]['p50'], '.1f')} | {_f(pc[k]['p99'], '.1f')} | "
                     f"{'' if over is None else _f(over, '+.1f') + ' µs'} |")
        worst = max(pc["fmu_2.0"]["over_native_p50_us"], pc["fmu_3.0"]["over_native_p50_us"])
        L += ["", f"Thread CPU per cycle (actuator, vehicle, sensors) after a 1 ms sleep, "
              f"interleaved blocks. Target: an FMU adds at most 30 µs per cycle: "
              f"+{_f(worst, '.1f')} µs, **{'met' if worst <= 30 else 'missed'}**.", ""]
    return L


def _rig_md(r: dict) -> list[str]:
    """The rig's quick figures and the contract's bus load."""
    L: list[str] = []
    L += ["## The rig", "", "| rate | deadline misses | sensor→command p50 / p99 µs | plant lateness p99 µs |",
          "|---|---|---|---|"]
    for rate, g in r["rig"].items():
        lat, late = g["sensor_to_command_us"], g["plant_lateness_us"]
        L.append(f"| {rate} Hz | {100 * g['deadline_miss_rate']:.3f} % | {_f(lat['p50'], '.0f')} / "
                 f"{_f(lat['p99'], '.0f')} | {_f(late['p99'], '.0f')} |")
    L += ["", "One run each on the default transport, with the default real-time settings; "
          "`hil bench --rig` sets the rig beside the machine's own floor, interleaved, and "
          "judges the targets there.", "", "## Bus load of the contract (worst-case stuffing)", "",
          "| nominal bitrate | load, classic frames | load, SecOC (CAN FD, data phase 2 Mbit/s) |",
          "|---|---|---|"]
    secured = r["bus_load"].get("secured", {})
    for b, v in r["bus_load"].items():
        if b == "secured":
            continue
        sec = secured.get(b)
        L.append(f"| {int(b) // 1000} kbit/s | {_load(v['load'])} | "
                 f"{_load(sec['load']) if sec else '—'} |")
    return L


def _load(share: float) -> str:
    return f"{100 * share:.1f} %{' (overloaded)' if share > 1 else ''}"
