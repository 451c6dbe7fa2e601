"""`hil`: the rig's command line. `hil sim`, `hil rig`, `hil replay`, `hil campaign`, `hil view`,
`hil reproduce`, `hil bench`, `hil export-fmu`."""
from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path

from suspension_hil.config import ConfigError, load_toml, output_file, output_folder
from suspension_hil.runtime.lifecycle import (EXIT_INTERRUPTED, LOG_LEVELS, STOPS,
                                              note_stop_signals, raise_on_stop_signals,
                                              setup_logging)


# Command-line option -> where it goes in the scenario (an option may set several places).
OPTION_PATHS = {
    "duration": [("run", "duration_s")],
    "seed": [("run", "seed")],
    "road": [("plant", "road")],
    "speed": [("plant", "speed_kmh")],
    "rate": [("plant", "rate_hz"), ("controller", "rate_hz")],
    "sprung_mass_scale": [("plant", "sprung_mass_scale")],
    "tyre_contact": [("plant", "tyre_contact")],
    "controller": [("controller", "law")],
    "plant_fmu": [("plant", "fmu")],
    "dbc": [("link", "dbc")],
    "map": [("link", "map")],
}


def path_arg(text: str) -> Path:
    """A path option: an empty one names nothing (Path('') would be the current folder)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("is empty: name a file or folder")
    return Path(text)


def _sim_overrides(a: argparse.Namespace) -> dict:
    """Only what was given on the command line overrides the scenario file."""
    out: dict = {"run": {}, "plant": {}, "controller": {}, "link": {}}
    if getattr(a, "link", False):
        out["run"]["offline_link"] = True
    for option, paths in OPTION_PATHS.items():
        value = getattr(a, option, None)
        if option in ("plant_fmu", "dbc", "map") and value is not None:
            value = str(Path(value).resolve())     # the nodes read it from the run folder
        if value is not None:
            for section, key in paths:
                out[section][key] = value
    if a.adaptation is not None:
        bounded = a.adaptation == "bounded"
        for preset in ("fapismc_paper", "fapismc_designed"):
            out["controller"][preset] = {"adaptation": {"bounded": bounded}}
    return out


def add_scenario_options(p: argparse.ArgumentParser) -> None:
    from controller_rt.controller import LAWS
    from plant_rt.roads import ROAD_HELP
    p.add_argument("--scenario", type=path_arg, help="scenario TOML file (options below override it)")
    p.add_argument("--road", help=ROAD_HELP)
    p.add_argument("--controller", help=" | ".join(LAWS) + " | a plugin law's name"
                   + (" | external (an ECU of its own: only the plant is started)"
                      if p.prog.endswith("rig") else ""))
    p.add_argument("--duration", type=float, help="seconds of simulated time")
    p.add_argument("--seed", type=int, help="seed of the road and the sensor noise")
    p.add_argument("--rate", type=float, help="plant and control rate, Hz")
    p.add_argument("--speed", type=float, help="vehicle speed, km/h")
    p.add_argument("--sprung-mass-scale", type=float,
                   help="payload the controller does not know: plant ms times this")
    p.add_argument("--tyre-contact", choices=("unilateral", "linear"),
                   help="the paper's linear tyre (default), or one that pushes and never pulls")
    p.add_argument("--adaptation", choices=("literal", "bounded"),
                   help="adaptive law of both FAPISMC presets")
    p.add_argument("--plant-fmu", type=path_arg, metavar="FILE",
                   help="a vehicle FMU (FMI 2.0/3.0 co-simulation) in the quarter car's place")


def scenario_data(path: Path | None) -> dict:
    """A scenario file's tables, its plant's FMU path made absolute from the file's folder
    (the run folder's resolved scenario must find it from anywhere)."""
    data = load_toml(path) if path else {}
    for section, key in (("plant", "fmu"), ("link", "dbc"), ("link", "map")):
        table = data.get(section)
        value = table.get(key) if isinstance(table, dict) else None
        if isinstance(value, str) and value and not Path(value).is_absolute():
            table[key] = str((Path(path).parent / value).resolve())
    return data


def scenario_from_args(a: argparse.Namespace):
    from suspension_hil.scenario import resolve
    s = resolve(scenario_data(a.scenario), _sim_overrides(a))
    _check_fmu(s)
    return s


def _check_fmu(s) -> None:
    """A plant FMU is loaded, checked against its roles and instantiated once before a run."""
    if s.plant.fmu:
        from suspension_hil.fmu.vehicle import FmuVehicle
        FmuVehicle(s.plant, 1.0 / s.plant.rate_hz, 1).close()


def _note_preview(command: str, s) -> None:
    """What a preview law runs on, said before the run: no road ahead, the measured speed it
    places the road by, or the fixed speed it assumes instead (speed_source = "scenario")."""
    from controller_rt.controller import PREVIEW_LAWS
    law = s.controller.law
    if law not in PREVIEW_LAWS:
        return
    if not s.plant.preview.enabled:
        print(f"{command}: note: {law} sees no road ahead ([plant.preview] enabled "
              f"is false): it runs as its feedback law", file=sys.stderr)
        return
    p = s.controller.preview
    if p.speed_source == "bus":
        sensor = s.plant.speed_sensor
        print(f"{command}: note: {law} places the road ahead by the measured speed "
              f"(VehicleSpeed every {1e3 * sensor.period_s:g} ms, bias "
              f"{100 * sensor.bias_fraction:+.1f} %, noise {sensor.noise_std_kmh:g} km/h); "
              f"below {p.min_speed_kmh:g} km/h or without a valid speed for "
              f"{1e3 * p.speed_timeout_s:g} ms it runs as its feedback law", file=sys.stderr)
        return
    assumed, driven = p.speed_kmh, s.plant.speed_kmh
    if s.plant.varying_speed:
        import numpy as np
        v = s.plant.speeds_kmh(np.linspace(0.0, s.run.duration_s, 201), s.run.duration_s)
        print(f"{command}: note: {law} times its preview for {assumed:g} km/h "
              f"(controller.preview.speed_kmh, speed_source = \"scenario\") while the plant's "
              f"speed follows {s.plant.speed_profile} ({v.min():g}-{v.max():g} km/h): its "
              f"preview is off in time wherever the two differ", file=sys.stderr)
    elif assumed == driven:
        print(f"{command}: note: {law} times its preview for {assumed:g} km/h, the scenario's "
              f"speed (plant.speed_kmh, speed_source = \"scenario\")", file=sys.stderr)
    else:
        print(f"{command}: note: {law} times its preview for {assumed:g} km/h "
              f"(controller.preview.speed_kmh, speed_source = \"scenario\") while the plant "
              f"drives {driven:g} km/h: its preview comes {100 * (driven / assumed - 1):+.1f} % "
              f"off in time", file=sys.stderr)


def cmd_sim(a: argparse.Namespace) -> int:
    from suspension_hil.checks import evaluate, failed, table_md, write_junit
    from suspension_hil.sim.metrics import scenario_metrics
    from suspension_hil.rig.runfolder import write_run
    from suspension_hil.runtime.record import dumps_json, write_json
    from suspension_hil.sim.lockstep import simulate
    s = scenario_from_args(a)
    _note_preview("hil sim", s)
    if a.out:
        output_folder(a.out)
    if a.junit:
        output_file(a.junit, "junit")
    from suspension_hil.fmu.model import FmuStepError
    from suspension_hil import kernel
    kernel.for_run(s.steps)          # one short run: its source as Python beats loading numba
    try:
        trace = simulate(s)
    except FmuStepError as err:
        print(f"hil sim: the plant's FMU failed: {err}", file=sys.stderr)
        return 1
    result = {"metrics": scenario_metrics(trace, s), "scenario": s.to_dict()}
    result["checks"] = evaluate(s.checks, result["metrics"])          # offline: metrics only
    if a.junit:
        write_junit(a.junit, f"hil sim {s.controller.law}", result["checks"])
    if a.out:
        write_run(a.out, s.to_dict(), result["metrics"], trace)
        if s.plant.fmu:
            from suspension_hil.fmu.vehicle import FmuVehicle
            vehicle = FmuVehicle(s.plant, 1.0 / s.plant.rate_hz, 1)
            write_json(a.out / "fmu.json", vehicle.model.info.to_dict())
            vehicle.close()
        if not a.no_trace:
            from suspension_hil.rig.launcher import recording_id
            from suspension_hil.sim.lockstep import record
            record(trace, a.out / "recording.rrd", recording_id(a.out))
    if a.json:
        print(dumps_json(result))
    else:
        for k, v in result["metrics"].items():
            print(f"{k:22s} {v:.6g}")
        print("\n".join(table_md(result["checks"])), end="")
        if a.out:
            print(f"run folder: {a.out}")
    return 1 if failed(result["checks"]) else 0


def cmd_reproduce(a: argparse.Namespace) -> int:
    from suspension_hil.reports.reproduce import reproduce
    path = reproduce(output_folder(a.out), seed=a.seed, quick=a.quick)
    print(f"report: {path}")
    return 0


def cmd_rig(a: argparse.Namespace) -> int:
    import time
    from suspension_hil.rig.launcher import run_rig
    from suspension_hil.rig.nodes import bus_overrides
    from suspension_hil.scenario import _merge
    external = a.controller == "external"     # an ECU of its own, not a node of the rig
    if external:
        a.controller = None
    a_overrides = _sim_overrides(a)
    data = scenario_data(a.scenario)
    if a.faults:
        faults = load_toml(a.faults, "faults")
        if set(faults) != {"faults"}:
            raise ConfigError("faults", str(a.faults),
                              "a faults file holds [[faults]] tables and nothing else")
        data = {**data, "faults": faults.get("faults", [])}
    from suspension_hil.scenario import resolve
    s = resolve(data, _merge(a_overrides, bus_overrides(a)))
    if s.link.map:
        _check_mapping(s, external)
    else:
        _check_fmu(s)
    from suspension_hil.rig.canlog import check_desk_log
    for path in a.log or ():
        check_desk_log(path)
    from controller_rt.controller import LAWS, build_controller
    _note_preview("hil rig", s)
    if external:
        from suspension_hil.can.bus import resolve as resolve_bus
        where = " ".join(f"{k}={v}" for k, v in resolve_bus(s.link.bus).items())
        print(f"hil rig: the plant waits {s.link.peer_timeout_s:g} s (link.peer_timeout_s) for "
              f"an ECU on {where}", file=sys.stderr)
    elif s.controller.law not in LAWS:    # a plugin law: loaded and probed before any start
        build_controller(s.controller)
    out = output_folder(a.out or Path("runs") / time.strftime("rig-%Y%m%d-%H%M%S"))
    _check_rig_outputs(out, a.junit, a.log or ())
    from suspension_hil.can.bus import probe
    probe(s.link.bus)                     # the bus opens (an interface scope, say) or is named
    viewer = None
    if a.viewer:
        from suspension_hil.runtime.viewer import grpc_url, serve, web_url
        viewer = serve(grpc_port=a.viewer_port, web_port=a.viewer_web_port)
        print(f"live viewer: {web_url(a.viewer_port, a.viewer_web_port)}", file=sys.stderr)
    try:
        if STOPS:                         # before anything of the run exists
            raise KeyboardInterrupt(STOPS[0])
        try:
            code = run_rig(s, out, live=not a.quiet, trace=not a.no_trace,
                           log_level=a.log_level,
                           viewer_url=grpc_url(a.viewer_port) if viewer else None,
                           junit=a.junit, desk_logs=tuple(a.log or ()), external=external)
        except OSError as err:            # the folder cannot be written (a full disk, say)
            print(f"hil: error: {err if err.filename is None else _os_error(err)}",
                  file=sys.stderr)
            return 1
        print(f"run folder: {out}")
        if viewer:
            print("viewer still serving the run; Ctrl-C to stop it", file=sys.stderr)
            _wait_for_interrupt(viewer)
    finally:
        if viewer:
            from suspension_hil.runtime.viewer import stop
            stop(viewer)
    return code


def _check_mapping(s, external: bool) -> None:
    """A plant on a user's contract: the mapping against its DBC and FMU, the FMU instantiated
    once, every [[checks]] signal mapped; the ECU is the user's own."""
    if not external:
        raise ConfigError("--controller", s.controller.law, "the plant on a user's DBC "
                          "(--dbc, --map) runs against their ECU: --controller external")
    from plant_rt.mapped import build_model
    from suspension_hil.sim.linked import load_mapping
    m = load_mapping(s)
    build_model(m, s, 1).close()
    columns = set(m.columns())
    for i, c in enumerate(s.checks):
        if c.quantity.startswith("signals."):
            column = c.quantity.removeprefix("signals.").rsplit(".", 1)[0]
            if column not in columns:
                raise ConfigError(f"checks[{i}].quantity", c.quantity,
                                  f"{column} is not mapped (mapped: {', '.join(sorted(columns))})")


def _check_rig_outputs(out: Path, junit: Path | None, desk_logs) -> None:
    """Every file the run will write after it, checked writable before it starts."""
    if junit is not None:
        output_file(junit, "junit")
    for log in desk_logs:
        path = out / log                  # relative ones go into the run folder
        if path.parent.is_dir():
            output_file(path, "--log")
        else:
            output_folder(path.parent, "--log")


def cmd_secoc_init(a: argparse.Namespace) -> int:
    """A new key file (where none is) and the freshness stores of both nodes for it."""
    from suspension_hil.can.secoc import (default_store_dir, init_stores, load_keys,
                                          make_key_file)
    made = not a.key.exists()
    if made:
        output_file(a.key, "key")
        make_key_file(a.key)
    ring = load_keys(str(a.key))
    assert ring is not None
    from suspension_hil.dbc import contract_senders
    ring.check_contract(contract_senders())
    stores = init_stores(ring, a.store_dir or default_store_dir())
    print(f"hil secoc init: {'made the key file ' if made else 'key file '}{a.key} "
          f"(key id {ring.key_id}); freshness stores: {', '.join(map(str, stores))}")
    return 0


def cmd_export_fmu(a: argparse.Namespace) -> int:
    from fmpy.validation import validate_fmu
    from suspension_hil.fmu.build import FmuBuildError, build_fmu, quarter_car_spec
    output_file(a.out, "out")
    try:
        path = build_fmu(quarter_car_spec(), a.out, a.fmi_version)
    except FmuBuildError as err:
        print(f"hil export-fmu: error: {err}", file=sys.stderr)
        return 1
    problems = validate_fmu(str(path))
    print(f"{path}: the quarter car as an FMI {a.fmi_version} co-simulation FMU; validated by "
          f"FMPy: {'no problems' if not problems else '; '.join(problems)}")
    return 1 if problems else 0


def cmd_campaign(a: argparse.Namespace) -> int:
    from suspension_hil.campaign import run as runner, spec, summary
    campaign = spec.load(a.spec)                 # every point resolved: bad input fails here
    scheduler = spec.check_executor(a.workers, a.scheduler, a.batch)
    out = output_folder(a.out)
    result = runner.run(campaign, out, workers=a.workers, scheduler=scheduler,
                        batch=a.batch or None)
    figures = summary.write_folder(out, campaign, result)
    print(f"campaign {campaign.name}: {figures['rows']} runs ({figures['run']} run now, "
          f"{figures['skipped']} already done): {out / 'summary.md'}")
    from suspension_hil.seeds import seeds_note
    print(f"campaign {campaign.name}: {seeds_note(p.seed for p in campaign.points)}")
    return 0


def cmd_replay(a: argparse.Namespace) -> int:
    import numpy as np
    from suspension_hil.rig.replay import read_log, replay, replay_line
    from suspension_hil.runtime.record import dumps_json, save_npz, write_json
    from suspension_hil.scenario import resolve
    from suspension_hil.config import regular_file
    regular_file(a.log, "log")             # a FIFO or a device is refused unread
    scenario_path = a.scenario or a.log.parent / "scenario.toml"
    if not scenario_path.is_file():
        raise ConfigError("--scenario", str(scenario_path),
                          "no scenario beside the log: name the run's scenario.toml")
    overrides = {"controller": {"law": a.controller}} if a.controller else {}
    data = load_toml(scenario_path)
    # a secured run's frames are spent by design: the replay takes their authentic PDUs, keyless
    secured = (data.get("link") or {}).pop("secoc_key_file", None) is not None
    s = resolve(data, overrides)
    contents = read_log(a.log)
    if secured:
        print("hil replay: a SecOC run: its frames are replayed as their authentic PDUs, "
              "unverified", file=sys.stderr)
    if s.link.map:
        return _replay_plant(a, s, contents)
    from controller_rt.controller import build_controller
    build_controller(s.controller)         # a bad law or plugin is named before the replay
    print(f"hil replay: {contents.summary(a.log)}", file=sys.stderr)
    result = replay(contents.frames, s, pace=a.pace)
    summary = {k: v for k, v in result.items() if not k.endswith("_force")}
    summary["log"] = {"frames": len(contents.frames), "lines": contents.lines,
                      "cut_last_line": contents.cut or None}
    if a.out:
        output_folder(a.out).mkdir(parents=True, exist_ok=True)
        write_json(a.out / "replay.json", summary)
        save_npz(a.out / "replay.npz", {"recorded_force": np.array(result["recorded_force"]),
                                        "replayed_force": np.array(result["replayed_force"])})
    if a.json:
        print(dumps_json(summary))
    else:
        print(replay_line(s.controller.law, summary))
    if a.tolerance is not None:
        off = summary["only_recorded"] or summary["only_replayed"] \
            or not summary["compared"] or summary["max_abs_diff_n"] > a.tolerance
        return 1 if off else 0
    return 0


def _replay_plant(a: argparse.Namespace, s, contents) -> int:
    """A run on a user's contract: the recorded ECU frames into the mapped plant."""
    from suspension_hil.rig.replay_plant import contract_cycles, recorded_taken, replay_plant
    from suspension_hil.runtime.record import dumps_json, write_json
    from suspension_hil.sim.linked import load_mapping
    if a.controller:
        raise ConfigError("--controller", a.controller, "a run on a user's contract (link.map) "
                          "replays the plant against the recorded ECU frames, not a law")
    cycles = contract_cycles(a.log.parent, s)
    taken = recorded_taken(a.log.parent, load_mapping(s))
    print(f"hil replay: {contents.summary(a.log)}; the plant of {s.link.map} over "
          f"{cycles} cycles, placed by "
          f"{'the plant trace beside it' if taken else 'its timestamps (no plant trace)'}",
          file=sys.stderr)
    summary = replay_plant(contents.frames, s, cycles, taken)
    summary["log"] = {"frames": len(contents.frames), "lines": contents.lines,
                      "cut_last_line": contents.cut or None}
    if a.out:
        output_folder(a.out).mkdir(parents=True, exist_ok=True)
        write_json(a.out / "replay.json", summary)
    if a.json:
        print(dumps_json(summary))
    else:
        print(f"plant: {summary['identical']} of {summary['recorded']} recorded frames "
              f"identical ({summary['replayed']} replayed); max |d signal| "
              f"{summary['max_abs_diff']:.6g}")
        for name, p in summary["messages"].items():
            print(f"  {name}: {p['identical']} of {p['recorded']} identical"
                  + (f", first difference at frame {p['first_difference']}: "
                     + ", ".join(f"{k} {v:.6g}" for k, v in p["max_abs_diff"].items())
                     if p["first_difference"] is not None else ""))
    if a.tolerance is not None:
        off = summary["recorded"] != summary["replayed"] or summary["max_abs_diff"] > a.tolerance
        return 1 if off else 0
    return 0


def _os_error(err: OSError) -> str:
    return f"cannot write {err.filename}: {err.strerror}"


def _wait_for_interrupt(proc) -> None:
    """Until Ctrl-C or SIGTERM (either ends the wait; the caller stops the viewer)."""
    import signal

    def interrupt(_signum, _frame):
        raise KeyboardInterrupt
    signal.signal(signal.SIGTERM, interrupt)
    try:
        proc.wait()
    except KeyboardInterrupt:
        pass


def cmd_view(a: argparse.Namespace) -> int:
    from suspension_hil.runtime.viewer import serve, web_url
    path = a.run / "recording.rrd" if a.run.is_dir() else a.run
    if not path.is_file():
        raise ConfigError("run", str(a.run), "has no recording.rrd (was it run with --no-trace?)")
    from suspension_hil.runtime.viewer import stop
    proc = serve([path], a.port, a.web_port)
    print(f"viewer: {web_url(a.port, a.web_port)}  (Ctrl-C to stop)", flush=True)
    try:
        _wait_for_interrupt(proc)
    finally:
        stop(proc)
    return 0


def cmd_bench(a: argparse.Namespace) -> int:
    if a.trace:
        from suspension_hil.bench.measures import trace_bench
        trace_bench(2000 if a.quick else 5000, 3.0 if a.quick else 20.0)
        return 0
    if a.steps_against is not None and not Path(a.steps_against, "plant_rt").is_dir():
        raise ConfigError("--steps-against", a.steps_against, "is no checkout of this project "
                          "(no plant_rt folder in it)")
    if a.steps:
        from suspension_hil.bench.steps import run
        out = a.out or Path("runs/bench-steps")
        run(out, a.quick, a.steps_against)
        print(f"bench: {out / 'steps.md'} and steps.json")
        return 0
    if a.rig:
        from suspension_hil.bench.rigbench import rig_bench
        r = rig_bench(a.rig_duration, a.rate or 1000.0, a.rounds, a.out)
        return 1 if any(x["exit_code"] for runs in r["rig"].values() for x in runs) else 0
    from suspension_hil.bench.suite import run_suite
    out = a.out or Path("runs/bench")
    run_suite(a.quick, out)
    print(f"bench: {out / 'bench.md'} and bench.json")
    return 0


def main(argv: list[str] | None = None) -> int:
    """SIGINT and SIGTERM are noted from main's first line (the heavy imports come after): a
    stop before a run has begun ends `hil` with exit 130 and a word, no traceback. `hil rig`
    acts on them where it can write its folder; the other commands are interrupted at once.
    As the process's command (no `argv`), the signals are ignored once it has its exit code,
    so that one during the interpreter's shutdown (which resets Python-level handlers, but not
    SIG_IGN) cannot turn a finished run into a kill; an in-process caller (`argv` given) gets
    its handlers back."""
    STOPS.clear()
    old = note_stop_signals()
    try:
        return _main(argv)
    except KeyboardInterrupt as stop:
        print(f"hil: interrupted{f' by {stop}' if str(stop) else ''}", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:               # `hil sim | head`: the reader left, nothing to say
        import os
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1
    finally:
        if argv is not None:
            for s, handler in old.items():
                signal.signal(s, handler)
        else:
            for s in old:
                signal.signal(s, signal.SIG_IGN)


def _main(argv: list[str] | None) -> int:
    ap = argparse.ArgumentParser(prog="hil", description=__doc__)
    ap.add_argument("--log-level", default="WARNING", type=str.upper, choices=LOG_LEVELS,
                    help="diagnostics on stderr (the live status line stays); default WARNING")
    sub = ap.add_subparsers(dest="command", required=True)
    p = sub.add_parser("sim", help="offline lockstep simulation (no bus, no clock)")
    add_scenario_options(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--link", action="store_true",
                   help="through the rig's link: the DBC's quantization, the monitors, the "
                        "scenario's [[faults]] (both nodes in lockstep; some 35x slower)")
    p.add_argument("--out", type=path_arg, help="write the run folder here")
    p.add_argument("--no-trace", action="store_true", help="no recording.rrd in the run folder")
    p.add_argument("--junit", type=path_arg, help="the scenario's [[checks]] as JUnit XML here")
    p.set_defaults(func=cmd_sim)
    p = sub.add_parser("reproduce", help="every preset on the paper's roads, with report.md")
    p.add_argument("--out", type=path_arg, required=True)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--quick", action="store_true", help="shorter runs (for tests)")
    p.set_defaults(func=cmd_reproduce)
    p = sub.add_parser("rig", help="both nodes as real-time processes over CAN")
    add_scenario_options(p)
    p.add_argument("--faults", type=path_arg, help="TOML file of [[faults]] rules (plant's bus)")
    p.add_argument("--out", type=path_arg, help="run folder (default runs/rig-<time>)")
    p.add_argument("--quiet", action="store_true", help="no live status line")
    p.add_argument("--no-trace", action="store_true", help="no Rerun recording")
    p.add_argument("--viewer", action="store_true",
                   help="serve Rerun's web viewer on 127.0.0.1 and stream the run into it")
    p.add_argument("--viewer-port", type=int, default=9876, help="its gRPC port")
    p.add_argument("--viewer-web-port", type=int, default=9090, help="its HTTP port")
    from suspension_hil.can.settings import add_bus_arguments
    add_bus_arguments(p)
    p.add_argument("--junit", type=path_arg, help="the scenario's [[checks]] as JUnit XML here")
    p.add_argument("--dbc", type=path_arg, metavar="FILE",
                   help="a user's contract: the plant FMU's signals in this DBC (with --map)")
    p.add_argument("--map", type=path_arg, metavar="MAP.toml",
                   help="the FMU-to-DBC mapping (suspension_hil.mapping)")
    p.add_argument("--log", type=path_arg, action="append", metavar="FILE",
                   help="the bus also as FILE (.blf, .asc, .trc or .mf4, by python-can's "
                        "writers; relative to the run folder); repeatable")
    p.set_defaults(func=cmd_rig)
    p = sub.add_parser("campaign", help="many hil sim runs from one spec: a table, a summary "
                                        "over seeds, plots; a rerun resumes")
    p.add_argument("spec", type=path_arg, help="campaign TOML (base scenario, grid, Monte Carlo)")
    p.add_argument("--out", type=path_arg, required=True, help="the campaign folder")
    p.add_argument("--workers", type=int, help="local processes (default: every core)")
    p.add_argument("--scheduler", help="run on Dask: tcp://HOST:PORT of a scheduler whose "
                                       "workers have this package, or `local` for a "
                                       "LocalCluster of this machine's cores")
    p.add_argument("--batch", type=int, default=250,
                   help="vehicles per batch of the batched engine (0: every point through "
                        "hil sim's own loop; the table is the same); default 250")
    p.set_defaults(func=cmd_campaign)
    p = sub.add_parser("replay", help="a recorded run's sensor frames into a controller, its "
                                      "commands against the recorded ones (on a user's "
                                      "contract: the ECU's frames into the mapped plant)")
    p.add_argument("log", type=path_arg, help="can.log of a run folder, or a BLF/ASC/TRC/MF4 file")
    p.add_argument("--controller", help="the law to replay (default: the recorded run's)")
    p.add_argument("--scenario", type=path_arg, help="default: scenario.toml beside the log")
    p.add_argument("--pace", choices=("fast", "recorded"), default="fast",
                   help="as fast as possible (default) or with the recorded timing")
    p.add_argument("--tolerance", type=float,
                   help="exit 1 if a command differs by more than this many N (a mapped "
                        "plant's signal by more than this, in its unit), or one is missing; "
                        "without it the comparison is reported only")
    p.add_argument("--out", type=path_arg, help="folder for replay.json and replay.npz")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_replay)
    p = sub.add_parser("export-fmu", help="the plant's quarter car as an FMU any FMI tool loads")
    p.add_argument("out", type=path_arg, help="the .fmu file to write")
    p.add_argument("--fmi-version", choices=("2.0", "3.0"), default="2.0")
    p.set_defaults(func=cmd_export_fmu)
    p = sub.add_parser("secoc", help="SecOC keys and freshness stores: hil secoc init KEY")
    secoc = p.add_subparsers(dest="secoc_command", required=True)
    p = secoc.add_parser("init", help="a new key file (where none is) and both nodes' "
                                      "freshness stores for it (never over existing ones)")
    p.add_argument("key", type=path_arg, help="the key file ([link] secoc_key_file)")
    p.add_argument("--store-dir", type=path_arg,
                   help="where the stores go ([link] secoc_store_dir; default "
                        "$XDG_STATE_HOME/suspension-hil/secoc)")
    p.set_defaults(func=cmd_secoc_init)
    p = sub.add_parser("view", help="serve a run's recording.rrd in Rerun's web viewer")
    p.add_argument("run", type=path_arg, help="run folder (or an .rrd file)")
    p.add_argument("--port", type=int, default=9876, help="gRPC port")
    p.add_argument("--web-port", type=int, default=9090, help="HTTP port of the web viewer")
    p.set_defaults(func=cmd_view)
    p = sub.add_parser("bench", help="every figure beside its baseline: bench.json, bench.md")
    p.add_argument("--quick", action="store_true")
    p.add_argument("--trace", action="store_true",
                   help="instead: what the Rerun recorder adds to the loop and to the rig")
    p.add_argument("--rig", action="store_true",
                   help="instead: hil rig in real time, deadline misses and latency")
    p.add_argument("--steps", action="store_true",
                   help="instead: the plant's and the controller's step per law (steps.md)")
    p.add_argument("--steps-against", metavar="DIR",
                   help="with --steps: also time them in this checkout (an earlier revision)")
    p.add_argument("--rig-duration", type=float, default=30.0, help="seconds (with --rig)")
    p.add_argument("--rate", type=float, help="control rate, Hz (with --rig; default 1000)")
    p.add_argument("--out", type=path_arg,
                   help="where bench.json and bench.md go (default runs/bench); with --rig, "
                        "rig_bench.json, rig_bench.md and the rigs' run folders (default "
                        "runs/bench-rig)")
    p.add_argument("--rounds", type=int, default=3,
                   help="with --rig: interleaved rounds of floor, hil_udp and udp_multicast")
    p.set_defaults(func=cmd_bench)
    try:
        a = ap.parse_args(argv)
    except SystemExit as done:            # argparse's usage error (exit 2) or --help (0)
        return done.code if isinstance(done.code, int) else 2
    setup_logging(a.log_level)
    if a.command != "rig":
        raise_on_stop_signals()
    elif STOPS:
        raise KeyboardInterrupt(STOPS[0])
    try:
        return a.func(a)
    except ConfigError as err:
        print(f"hil: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
