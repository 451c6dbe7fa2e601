"""`hil rig`: both nodes as separate processes on one bus, in real time, and their run folder.

The launcher validates the scenario before anything starts, writes it resolved into the run
folder (both nodes read that file), records the bus into `can.log` (candump -l format) from a
third socket, shows a live status line, and watches the nodes: a node that exits with an error
or a bus that goes silent stops the other, and the failure is written to the run folder and
the exit code. SIGINT/SIGTERM to the launcher stop both nodes cleanly; the folder is written
whatever ended the run. A signal that comes after the run but before metrics.json is written is
recorded there as the interruption it is (exit 130); one after it changes nothing.
"""
from __future__ import annotations

import dataclasses
import logging
import secrets
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from suspension_hil import kernel
from suspension_hil.can.bus import LEAN, open_bus, resolve as resolve_bus
from suspension_hil.rig.canlog import CanLog
from suspension_hil.rig.memory import MemorySampler
from suspension_hil.rig.outcome import RigOutcome
from suspension_hil.rig.runfolder import write_scenario
from suspension_hil.rig.watcher import BusWatcher
from suspension_hil.runtime.lifecycle import STOPS, note_stop_signals
from suspension_hil.scenario import Scenario

log = logging.getLogger(__name__)

NODES = ("controller", "plant")      # the controller first: the plant waits for it
HANG_S = 5.0                        # no frame on the bus this long while running: hung
LOG_BUFFER_BYTES = 8 << 20          # the CAN log's receive buffer per socket


@dataclass(frozen=True)
class RigRun:
    """One `hil rig` run as asked for: the scenario, the folder and the launcher's options."""
    scenario: Scenario
    out: Path
    nodes: tuple[str, ...]
    live: bool = True
    trace: bool = True
    viewer_url: str | None = None
    log_level: str = "WARNING"
    junit: Path | None = None
    desk_logs: tuple[Path, ...] = ()
    stops: list[str] = dataclasses.field(default_factory=list)   # signals noted, not raised


def run_rig(scenario: Scenario, out: Path, live: bool = True, trace: bool = True,
            viewer_url: str | None = None, log_level: str = "WARNING",
            junit: Path | None = None, desk_logs: tuple[Path, ...] = (),
            external: bool = False) -> int:
    """`launch`, and the exit code its outcome gives (what `hil rig` exits with)."""
    return launch(scenario, out, live, trace, viewer_url, log_level, junit, desk_logs,
                  external).exit_code


def launch(scenario: Scenario, out: Path, live: bool = True, trace: bool = True,
           viewer_url: str | None = None, log_level: str = "WARNING",
           junit: Path | None = None, desk_logs: tuple[Path, ...] = (),
           external: bool = False) -> RigOutcome:
    """Run both nodes; returns the run's outcome, as metrics.json has it. `scenario` is already
    resolved and valid.
    `trace`: each node records Rerun traces, merged into `recording.rrd` at the end;
    `viewer_url`: the nodes also stream to that live viewer; `junit`: the checks' verdicts
    as JUnit XML there; `desk_logs`: the bus also in these files (canlog.DESK_FORMATS),
    relative ones inside the run folder; `external`: no controller node is started, the
    plant waits (`link.peer_timeout_s`) for any ECU that speaks the DBC on the bus."""
    nodes = ("plant",) if external else NODES
    scenario.link.check_stores(n.upper() for n in nodes)   # SecOC: no node starts on a lost one
    if not scenario.link.run_id:          # both nodes' identity on the bus: another rig's differs
        scenario = dataclasses.replace(scenario, link=dataclasses.replace(
            scenario.link, run_id=1 + secrets.randbelow(0xFFFF)))
    old = note_stop_signals()             # from here to the folder written: noted, not raised
    try:
        return _run(RigRun(scenario, out, nodes, live, trace, viewer_url, log_level, junit,
                           tuple(out / p for p in desk_logs), STOPS))
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)


def _run(run: RigRun) -> RigOutcome:
    """Start, supervise, stop, then the post-run steps: the folder whatever ended the run."""
    scenario, out = run.scenario, run.out
    out.mkdir(parents=True, exist_ok=True)
    bus_kwargs = resolve_bus(scenario.link.bus)        # a bad transport fails before any start
    scenario_file = write_scenario(out, scenario.to_dict())
    _cache_kernel()             # nodes that compile get ready too far apart to meet
    # the logger's sockets hold seconds of frames, so a busy moment of its threads loses none
    log_bus = open_bus(scenario.link.bus, **({"receive_buffer_bytes": LOG_BUFFER_BYTES}
                                             if bus_kwargs["interface"] == LEAN else {}))
    # the log's channel is the logger's own: the SocketCAN device, else can0 for canplayer
    channel = bus_kwargs["channel"] if bus_kwargs["interface"] == "socketcan" else "can0"
    watcher = BusWatcher(scenario.plant.rate_hz)
    can_log = CanLog(log_bus, out / "can.log", channel, watcher, desk=run.desk_logs).start()
    procs: dict[str, subprocess.Popen[bytes]] = {}
    stderr: dict[str, IO[str]] = {}
    memory = None
    failure = ""
    try:
        start = time.monotonic()
        for name in run.nodes:
            stderr[name] = open(out / f"{name}.stderr.txt", "w")
            procs[name] = _start_node(run, name, scenario_file, stderr[name])
        memory = MemorySampler({n: p.pid for n, p in procs.items()})
        failure = _supervise(run, procs, watcher, can_log, memory, start)
    finally:
        codes = _stop(procs)
        for f in stderr.values():
            f.close()
        if run.live:
            sys.stderr.write("\n")
        logger = can_log.stop()
        log_bus.shutdown()
    return _after_run(run, codes, failure, bus_kwargs, logger, memory, watcher)


def _cache_kernel() -> None:
    """Load (the first time on a machine, compile) the nodes' kernel here, before they start,
    so that each of them loads it in a second instead of compiling it for up to 20 s."""
    began = time.monotonic()
    try:
        report = kernel.ensure_cached()
    except (RuntimeError, OSError, subprocess.TimeoutExpired) as err:   # the nodes will say more
        print(f"hil rig: warning: {err}", file=sys.stderr)
        return
    if report and report["compiled"]:
        print(f"hil rig: compiled the kernel for this machine ({report['compiled']} functions, "
              f"{time.monotonic() - began:.0f} s); later runs load it", file=sys.stderr)


def _start_node(run: RigRun, name: str, scenario_file: Path,
                stderr: IO[str]) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [sys.executable, "-m", "suspension_hil.rig.nodes", name, "--scenario",
         str(scenario_file), "--out", str(run.out), "--recording-id", recording_id(run.out),
         "--log-level", run.log_level]
        + ([] if run.trace else ["--no-trace"])
        + (["--viewer-url", run.viewer_url] if run.viewer_url else []),
        stdout=subprocess.DEVNULL, stderr=stderr)


def _supervise(run: RigRun, procs: dict[str, subprocess.Popen[bytes]], watcher: BusWatcher,
               can_log: CanLog, memory: MemorySampler, start: float) -> str:
    """Watch the nodes until the run ends; returns why it failed ('' if it ended well).
    Starting (imports, design) is timed apart from the run: a slow machine may take long to
    start and still run in real time once it has."""
    scenario, interrupted = run.scenario, run.stops
    startup_limit = scenario.link.startup_timeout_s
    run_limit = scenario.run.duration_s + 2 * scenario.link.peer_timeout_s + 30
    while True:
        time.sleep(0.2)
        if not watcher.plant_stopped:
            memory.poll()
        if run.live:
            sys.stderr.write("\r" + watcher.line(scenario.run.duration_s))
            sys.stderr.flush()
        codes = {n: p.poll() for n, p in procs.items()}
        if interrupted:
            return f"interrupted by {interrupted[0]}"
        if can_log.failure:                       # a full disk, say: the record is lost
            return f"CAN log: {can_log.failure}"
        bad = [n for n, c in codes.items() if c not in (None, 0)]
        if bad:
            return f"{bad[0]} node exited with code {codes[bad[0]]}" + _said(run.out, bad[0])
        if all(c == 0 for c in codes.values()):
            return ""
        late = _overdue(watcher, codes, start, startup_limit, run_limit)
        if late:
            return late


def _overdue(watcher: BusWatcher, codes: dict[str, int | None], start: float,
             startup_limit: float, run_limit: float) -> str:
    """A bus gone silent under a running node, no node after the start-up limit, or a run
    past its limit; '' while none of these."""
    now = time.monotonic()
    if watcher.frames and now - watcher.last_frame > HANG_S \
            and any(c is None for c in codes.values()) and not watcher.plant_stopped:
        return f"bus silent for {HANG_S:g} s while a node was running (hung)"
    if watcher.first_frame is None and now - start > startup_limit:
        return (f"no node on the bus within {startup_limit:g} s of starting them "
                f"(link.startup_timeout_s)")
    if watcher.first_frame is not None and now - watcher.first_frame > run_limit:
        return f"run took longer than {run_limit:.0f} s"
    return ""


def _after_run(run: RigRun, codes: dict[str, int | None], failure: str,
               bus_kwargs: dict[str, Any], logger: dict[str, Any],
               memory: MemorySampler | None, watcher: BusWatcher) -> RigOutcome:
    """The post-run steps: memory, traces merged, the folder, JUnit."""
    from suspension_hil.rig.report import write_rig_folder
    scenario, out, trace = run.scenario, run.out, run.trace
    # the reference run and the metrics' filter: for a short run, the kernel's source as Python
    # (the same bits) beats loading numba and its cache here (1.2 s of a 1 s rig's 6 s)
    kernel.for_run(scenario.steps)
    if memory is not None:
        try:
            memory.write_csv(out / "memory.csv")
        except OSError as err:
            log.error("memory.csv not written: %s", err)
    if trace:                             # whatever ended the run, from what the nodes wrote
        merged = merge_traces(out)
        failure = failure or merged
    if failure:
        log.warning("rig run failed: %s", failure)
    failure = failure or (f"CAN log: {logger['failure']}" if logger["failure"] else "")
    mem = memory.summary(running_since=watcher.first_frame) if memory else None
    if scenario.link.map:                 # a user's contract: its own folder of figures
        from suspension_hil.rig.mapped_report import write_mapped_folder
        outcome = write_mapped_folder(out, scenario, codes, failure, bus_kwargs, logger, trace,
                                      mem, run.desk_logs, run.stops)
    else:
        external = "controller" not in run.nodes
        outcome = write_rig_folder(out, scenario, codes, failure, bus_kwargs, logger,
                                   traced=trace, memory=mem, extra_files=run.desk_logs,
                                   external=external, stops=run.stops,
                                   reference=None if external else lambda: _reference(scenario))
    if run.junit is not None:
        from suspension_hil.checks import write_junit
        write_junit(run.junit, f"hil rig {out.name}", outcome.checks)
    return outcome


def _reference(scenario: Scenario) -> dict[str, float]:
    """The run's reference: `hil sim` of the same scenario, which the rig is compared with
    (the scenario's own law; an external ECU's is not known, so it has none)."""
    from suspension_hil.sim.lockstep import simulate
    from suspension_hil.sim.metrics import scenario_metrics
    return scenario_metrics(simulate(scenario), scenario)


def _said(out: Path, node: str, wait_s: float = 2.0) -> str:
    """What a node that failed said of its stop in its report (it may still be writing it)."""
    import json
    path = out / f"{node}.json"
    end = time.monotonic() + wait_s
    while time.monotonic() < end:
        try:
            detail = json.loads(path.read_text()).get("stop_detail")
            return f": {detail}" if detail else ""
        except (OSError, ValueError):
            time.sleep(0.05)
    return ""


def recording_id(out: Path) -> str:
    """One id for both nodes' recordings, from the run folder, so a rerun of it gets the same."""
    return f"suspension-hil/{Path(out).resolve().name}"


def merge_traces(out: Path) -> str:
    """The nodes' recordings that verify, and the default blueprint, into `recording.rrd`;
    '' if all went well, else what failed (a part that does not verify, say of a node that was
    killed, is kept beside it, unmerged)."""
    from suspension_hil.runtime.trace import APP_ID, merge, rerun_available, verify
    from suspension_hil.signals import blueprint
    parts = [p for node in NODES for p in sorted(out.glob(f"{node}*.rrd"))]   # and segments
    if not rerun_available() or not parts:
        return ""
    good = [p for p in parts if verify(p).returncode == 0]
    try:
        bp = out / "blueprint.rbl"
        blueprint().save(APP_ID, str(bp))
        if good:
            merge(good, bp, out / "recording.rrd")
    except (subprocess.SubprocessError, OSError, RuntimeError) as err:   # rerun-sdk: RuntimeError
        (out / "blueprint.rbl").unlink(missing_ok=True)
        return f"merging the Rerun recordings failed: {err}"
    for p in good + [bp]:
        p.unlink(missing_ok=True)
    bad = [p.name for p in parts if p not in good]
    return f"{', '.join(bad)} did not verify and were not merged" if bad else ""


def _stop(procs: dict[str, subprocess.Popen[bytes]], grace_s: float = 10.0) -> dict[str, int | None]:
    """SIGTERM to every node still running, then SIGKILL after `grace_s`."""
    for p in procs.values():
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + grace_s
    for p in procs.values():
        try:
            p.wait(max(deadline - time.monotonic(), 0.1))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
    return {n: p.returncode for n, p in procs.items()}
