"""The measurements `hil bench` is made of (suspension_hil.bench.suite gathers them with their baselines):
×real time of the lockstep simulation, per-step time of the controller and the codec as
percentiles of perf_counter_ns samples, the rig in real time (`--rig`), and what the Rerun
recorder costs (`--trace`). Speed is printed and recorded, never asserted.
"""
from __future__ import annotations

import os
import statistics
import time

import numpy as np

from controller_rt.controller import build_controller
from suspension_hil.runtime.cycle import percentiles_us
from suspension_hil.scenario import resolve
from suspension_hil.sim.lockstep import simulate

SIM_LAWS = ("passive", "lqr", "fapismc-paper", "fapismc-designed")


def _scenario(law: str, duration: float):
    """ISO C at 1 kHz; a preview law with its sensor, at 50 km/h."""
    preview = {"speed_kmh": 50.0, "preview": {"enabled": True}} if law.endswith("-preview") \
        else {}
    return resolve({"run": {"duration_s": duration, "seed": 1},
                    "plant": {"road": "iso8608:C", "rate_hz": 1000.0, **preview},
                    "controller": {"law": law}})


def sim_speed(law: str, duration: float, repeats: int, engine=simulate) -> float:
    """Median ×real time of `simulate` (or `engine`) for `law`."""
    s = _scenario(law, duration)
    engine(s)  # warm: road synthesis is cached, imports done, the kernel compiled
    walls = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        engine(s)
        walls.append(time.perf_counter() - t0)
    return duration / statistics.median(walls)


def time_calls_us(fn, args) -> dict[str, float]:
    """Percentiles (µs) of `fn(a)` for each `a` in `args`, one perf_counter_ns pair each."""
    clock = time.perf_counter_ns
    samples = np.empty(len(args))
    for i, a in enumerate(args):
        t0 = clock()
        fn(a)
        samples[i] = clock() - t0
    return percentiles_us(samples / 1000.0)


def controller_step_us(law: str, steps: int) -> dict[str, float]:
    """Percentiles (µs) of one Controller.step on a recorded run's measurements."""
    s = _scenario(law, steps / 1000.0)
    ys = simulate(s).y_meas
    return time_calls_us(build_controller(s.controller).step, ys)


def codec_frame_us(frames: int) -> dict[str, dict[str, float]]:
    """µs per sensor frame: encode + E2E + decode + CRC/counter check, the same plus the
    receive monitor, and raw cantools encode(strict=False) + decode alone; and per
    ForceCommand, plain and as SecOC's secured PDU (AES-128-CMAC both ways, can.secoc)."""
    from suspension_hil.dbc import SUSPENSION_DBC
    from suspension_hil.can.codec import Codec
    from suspension_hil.can.monitor import Receiver
    codec = Codec.from_file(SUSPENSION_DBC)
    msg = codec.message("SensorFrame")
    values = {"BodyAcc": 1.234, "SuspTravel": -0.0123, "TyreDefl": 0.0021}
    raw_values = {**values, "SensorCRC": 0, "SensorCounter": 0, "SensorClipFlags": 0}
    monitor = Receiver(codec, {"SensorFrame": 0.001}).monitors["SensorFrame"]

    def ours(_):
        enc = codec.encode("SensorFrame", values)
        codec.decode(enc.frame_id, enc.data)

    def monitored(k):
        enc = codec.encode("SensorFrame", values)
        monitor.on_frame(codec.decode(enc.frame_id, enc.data), enc.data, k * 0.001)

    def raw(_):
        msg.decode(msg.encode(raw_values, strict=False))

    command = {"Force": 100.0, "CmdMode": 2, "CmdEchoCounter": 3}

    def command_path(secured: bool, store: str):
        sender, receiver = Codec.from_file(SUSPENSION_DBC), Codec.from_file(SUSPENSION_DBC)
        if secured:                  # a throwaway key and stores: what the nodes do per frame
            from suspension_hil.can.secoc import KeyRing, SecOC, init_stores
            ring = KeyRing("bench", {"default": bytes(range(16))})
            init_stores(ring, store)
            sender.secure(SecOC.open(ring, store, "CONTROLLER", sender.db))
            receiver.secure(SecOC.open(ring, store, "PLANT", receiver.db))

        def once(_):
            enc = sender.encode("ForceCommand", command)
            receiver.decode(enc.frame_id, enc.data)
        return once

    import tempfile
    with tempfile.TemporaryDirectory() as store:
        return {label: time_calls_us(fn, range(frames))
                for label, fn in (("codec", ours), ("codec_and_monitor", monitored),
                                  ("raw_cantools", raw), ("command", command_path(False, store)),
                                  ("command_authenticated", command_path(True, store)))}


def contract_bus_load(bitrates=(500_000,), secured: bool = False) -> dict[int, dict]:
    """The contract's load per nominal bitrate; `secured`: as SecOC's CAN FD frames, their
    data phase at 2 Mbit/s."""
    from suspension_hil.dbc import SUSPENSION_DBC
    from suspension_hil.can.busload import bus_load, contract_frames
    from suspension_hil.can.codec import Codec
    frames = contract_frames(Codec.from_file(SUSPENSION_DBC), secured=secured)
    return {b: bus_load(frames, b) for b in bitrates}


def _load() -> str:
    return " ".join(f"{v:.2f}" for v in os.getloadavg())


def rig_run(duration_s: float = 30.0, rate_hz: float = 1000.0, out=None,
              overrun: str = "catch_up", trace: bool = True) -> dict:
    """One `hil rig` run on the default transport: deadline-miss rate and latency percentiles."""
    import tempfile
    from pathlib import Path

    from suspension_hil.rig.launcher import run_rig
    scenario = resolve({"run": {"duration_s": duration_s},
                        "plant": {"road": "iso8608:C", "rate_hz": rate_hz},
                        "controller": {"law": "fapismc-designed", "rate_hz": rate_hz},
                        "timing": {"overrun": overrun}})
    before = _load()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(out) if out else Path(tmp) / "rig"
        code = run_rig(scenario, folder, live=False, trace=trace)
        import json
        m = json.loads((folder / "metrics.json").read_text())
    t = m["timing"]
    cycles = t["plant_loop"]["cycles"]
    result = {"exit_code": code, "rate_hz": rate_hz, "duration_s": duration_s, "overrun": overrun,
              "skipped_cycles": t["plant_loop"]["skipped_cycles"],
              "transport": m["transport"]["interface"], "cycles": cycles,
              "deadline_miss_rate": t["plant_deadline_misses"] / max(cycles, 1),
              "overruns": t["plant_loop"]["overruns"],
              "sensor_to_command_us": t["sensor_to_command_us"],
              "plant_lateness_us": t["plant_loop"]["lateness_us"],
              "plant_compute_us": t["plant_loop"]["compute_us"],
              "controller_compute_us": t["controller_compute_us"],
              "load_before": before, "load_after": _load()}
    lat = result["sensor_to_command_us"]
    print(f"rig, {rate_hz:g} Hz for {duration_s:g} s on {result['transport']}, overrun {overrun} "
          f"(load average {before} -> {result['load_after']}):")
    print(f"  deadline misses {t['plant_deadline_misses']} of {cycles} cycles "
          f"= {100 * result['deadline_miss_rate']:.3f} %, overruns {result['overruns']}, "
          f"skipped cycles {result['skipped_cycles']}")
    for label, d in (("sensor -> command latency", lat),
                     ("plant wake-up lateness", result["plant_lateness_us"]),
                     ("plant compute", result["plant_compute_us"]),
                     ("controller compute", result["controller_compute_us"])):
        print(f"  {label:26s} p50 {d['p50']:7.0f} µs  p99 {d['p99']:7.0f} µs  "
              f"p99.9 {d['p99.9']:7.0f} µs  max {d['max']:7.0f} µs")
    return result


def trace_overhead(cycles: int = 5000, repeats: int = 3) -> dict:
    """Loop time of both nodes stepped in one process on the virtual bus, with and without
    their Rerun recorders streaming from worker threads (median of `repeats` runs each)."""
    import tempfile
    import uuid
    from pathlib import Path

    import can

    from suspension_hil.bench.baselines import paced
    from suspension_hil.rig.nodes import start_trace
    from suspension_hil.sim.linked import build_controller_node, build_plant
    scenario = resolve({"run": {"duration_s": cycles / 1000.0}, "plant": {"road": "iso8608:C"},
                        "controller": {"law": "fapismc-designed"}})

    def one(traced: bool, folder: Path) -> np.ndarray:
        channel = uuid.uuid4().hex
        buses = [can.Bus(interface="virtual", channel=channel) for _ in range(2)]
        plant = build_plant(scenario, buses[0], frame_timestamps=False)
        ctrl = build_controller_node(scenario, buses[1], frame_timestamps=False)
        recorders = [start_trace(n, folder / f"{name}.rrd", "bench", None)
                     for n, name in ((plant, "plant"), (ctrl, "controller"))] if traced else []
        ctrl.service(0)
        plant.drain()
        times = np.empty(cycles)
        for k in paced(cycles, 1000.0):             # paced like the rig, so the worker runs
            t0 = time.perf_counter()
            plant.drain()
            plant.cycle(k)
            while ctrl.service(0):
                pass
            times[k] = (time.perf_counter() - t0) * 1e6
        for r in recorders:
            r.close()
        for b in buses:
            b.shutdown()
        worker_cpu_us.append(sum(r.cpu_s for r in recorders) * 1e6 / cycles if traced else 0.0)
        return times

    out, worker_cpu_us = {}, []
    with tempfile.TemporaryDirectory() as tmp:
        for traced in (False, True, False, True)[: 2 * repeats]:
            t = one(traced, Path(tmp))
            out.setdefault("traced" if traced else "plain", []).append(t)
    summary = {}
    for label, runs in out.items():
        all_t = np.concatenate(runs)
        summary[label] = {"mean": float(np.mean(all_t)), **percentiles_us(all_t)}
    summary["added_mean_fraction"] = summary["traced"]["mean"] / summary["plain"]["mean"] - 1
    cpu = max(worker_cpu_us)
    summary["recorder_cpu_us_per_cycle"] = cpu
    summary["recorder_cpu_fraction"] = cpu / summary["plain"]["mean"]
    return summary


def trace_bench(cycles: int = 5000, rig_duration_s: float = 20.0) -> dict:
    print(f"Rerun recorder cost, both nodes in one process, {cycles} cycles at 1 kHz "
          f"(load average {_load()}):")
    o = trace_overhead(cycles, repeats=2)
    for label in ("plain", "traced"):
        d = o[label]
        print(f"  {label:7s} loop compute mean {d['mean']:6.1f} µs  p50 {d['p50']:6.1f} µs  "
              f"p99 {d['p99']:7.1f} µs  max {d['max']:7.0f} µs")
    print(f"  the recorder's worker used {o['recorder_cpu_us_per_cycle']:.1f} µs of CPU per cycle "
          f"= {100 * o['recorder_cpu_fraction']:.1f} % of the loop's mean compute time "
          f"(target < 5 %); traced vs plain loop time, paired: "
          f"{100 * o['added_mean_fraction']:+.1f} % (noise here is ±15 %)")
    result = {"in_process": o, "rig": {}}
    for trace in (False, True):
        label = "traced" if trace else "plain"
        print(f"rig {'with' if trace else 'without'} the recorder:")
        result["rig"][label] = rig_run(rig_duration_s, 1000.0, trace=trace)
    return result


def plant_cycle_us(cycles: int, out_dir) -> dict:
    """Thread CPU time (µs) of one plant cycle (actuator, vehicle, sensors) with the native
    quarter car and with the same car as an FMI 2.0 and a 3.0 co-simulation FMU (built here),
    and as an FMI 2.0 model-exchange one (FMPy's forward Euler, one step a cycle),
    in interleaved blocks of 100 cycles with a 1 ms sleep before each, as in the real-time loop
    (caches are cold after the sleep). The FMU's cost over the native one is the difference of
    the medians, in this one run."""
    from pathlib import Path
    from plant_rt.plant import Plant
    from suspension_hil.fmu.build import build_fmu, quarter_car_spec
    out_dir = Path(out_dir)
    fmus = {v: build_fmu(quarter_car_spec(), out_dir / f"quarter_car{v[0]}.fmu", v)
            for v in ("2.0", "3.0")}
    fmus["me_2.0"] = build_fmu(quarter_car_spec(), out_dir / "quarter_car_me2.fmu", "2.0",
                               kind="me")
    s = _scenario("passive", cycles / 1000.0)
    plants = {"native": Plant(s.plant, s.run.seed, cycles)}
    for v, path in fmus.items():
        cfg = resolve({"plant": {"road": "iso8608:C", "fmu": str(path)},
                       "run": {"duration_s": cycles / 1000.0}}).plant
        plants[f"fmu_{v}"] = Plant(cfg, s.run.seed, cycles)
    samples = {k: np.empty(cycles) for k in plants}
    cpu = time.thread_time
    for block in range(0, cycles, 100):
        for name, plant in plants.items():
            for k in range(block, min(block + 100, cycles)):
                time.sleep(0.001)
                t0 = cpu()
                plant.cycle(100.0 * np.sin(k / 50.0))
                samples[name][k] = cpu() - t0
    for plant in plants.values():
        close = getattr(plant.car, "close", None)
        if close:
            close()
    res = {k: percentiles_us(v * 1e6) for k, v in samples.items()}
    for v in fmus:
        res[f"fmu_{v}"]["over_native_p50_us"] = res[f"fmu_{v}"]["p50"] - res["native"]["p50"]
    return res
