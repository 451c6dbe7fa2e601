"""Entry points of the two real-time processes: `plant-rt` and `controller-rt`.

Each reads the whole scenario file and resolves it exactly as `hil` does (so both processes
agree on every derived value), then builds and runs only its own node. Everything that can be
wrong with the input is reported here, before any loop starts (exit code 2). A node writes
`<node>.json` and `<node>_trace.npz` into `--out` however its run ends.
"""
from __future__ import annotations

from suspension_hil.runtime.lifecycle import note_stop_signals

if __name__ == "__main__":   # as the launcher starts it: a stop during the imports below is kept
    note_stop_signals()

import argparse  # noqa: E402 (after the stop signals are noted)
import dataclasses
import logging
import os
import signal
import sys
import threading
from pathlib import Path

from suspension_hil.can.bus import add_bus_arguments, open_bus
from suspension_hil.sim.linked import build_controller_node, build_plant
from suspension_hil.config import ConfigError, load_toml, output_folder
from suspension_hil.runtime.lifecycle import (EXIT_BAD_INPUT, EXIT_CODES, EXIT_UNWRITTEN,
                                              LOG_LEVELS, STOPS, StopReason, ignore_stop_signals,
                                              on_stop_signals, setup_logging)

log = logging.getLogger(__name__)


def bus_overrides(a: argparse.Namespace) -> dict:
    bus = {k: getattr(a, k) for k in ("interface", "channel", "bitrate", "port")
           if getattr(a, k, None) is not None}
    return {"link": {"bus": bus}} if bus else {}


def start_trace(node, path: Path, recording_id: str, viewer_url: str | None,
                segment_s: float = 300.0):
    """The node's Rerun recorder, reading the node's own per-cycle arrays from a thread."""
    from suspension_hil.runtime.trace import TraceRecorder
    tr = node.trace
    recorder = TraceRecorder.create(path, recording_id, node.trace_signals(), tr["t"],
                                    tr["wall_time"], node.trace_rows, viewer_url=viewer_url,
                                    quiet=node.quiet_s, segment_s=segment_s)
    return recorder.start() if recorder is not None else None


def node_main(which: str, argv: list[str] | None = None) -> int:
    if signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:   # not yet (an entry-point start)
        note_stop_signals()      # a stop during start-up is kept for the node, not a traceback
    from suspension_hil.scenario import resolve
    ap = argparse.ArgumentParser(prog=f"{which}-rt", description=__doc__)
    ap.add_argument("--log-level", default="WARNING", type=str.upper, choices=LOG_LEVELS)
    ap.add_argument("--scenario", type=Path, required=True, help="scenario TOML file")
    ap.add_argument("--out", type=Path, required=True, help="folder for this node's files")
    ap.add_argument("--duration", type=float, help="override run.duration_s")
    ap.add_argument("--no-trace", action="store_true", help="write no Rerun recording")
    ap.add_argument("--recording-id", help="Rerun recording id (both nodes of a run share it)")
    ap.add_argument("--viewer-url", help="also stream to this Rerun viewer (rerun+http://...)")
    add_bus_arguments(ap)
    a = ap.parse_args(argv)
    setup_logging(a.log_level)
    try:
        overrides = bus_overrides(a)
        if a.duration is not None:
            overrides["run"] = {"duration_s": a.duration}
        scenario = resolve(load_toml(a.scenario), overrides)
        output_folder(a.out).mkdir(parents=True, exist_ok=True)
        bus = open_bus(dataclasses.replace(scenario.link.bus, sender=which))
    except (ConfigError, OSError) as err:
        print(f"{which}-rt: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:               # a lost or corrupt freshness store (SecOC) is named before any frame
        node = (build_plant if which == "plant" else build_controller_node)(scenario, bus)
    except ConfigError as err:
        bus.shutdown()
        print(f"{which}-rt: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    on_stop_signals(node.stop)
    if STOPS:                    # it came while the node was being built: it ends the run
        node.stop()
    recorder = None if a.no_trace else start_trace(node, a.out / f"{which}.rrd",
                                                   a.recording_id or a.out.name, a.viewer_url,
                                                   scenario.run.trace_segment_s)
    closed = True
    try:
        report = node.run()
    finally:
        if recorder is not None:
            closed = _close(recorder, which)
        bus.shutdown()
        saved = _save(node, a.out, which)
        ignore_stop_signals()          # all is written: a late stop must not change the code
    code = EXIT_UNWRITTEN if not saved else EXIT_CODES[node.stopped_by or StopReason.END_OF_RUN]
    if saved:
        log.info("%s-rt: %s", which, report["stop_detail"] or
                 (node.stopped_by or StopReason.END_OF_RUN).value)
    if not closed:                     # rerun-sdk's sink is stuck: its exit hooks would be too
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except OSError:
                pass
        os._exit(code)
    return code


def _close(recorder, which: str, timeout_s: float = 5.0) -> bool:
    """Close the Rerun recorder within `timeout_s`: on a full disk rerun-sdk's file sink can
    block for ever in its flush, and the node must still write its files and exit with its
    code (the launcher would otherwise kill it)."""
    done = threading.Thread(target=recorder.close, name="close-recorder", daemon=True)
    done.start()
    done.join(timeout_s)
    if done.is_alive():
        try:
            print(f"{which}-rt: error: the Rerun recording did not close within {timeout_s:g} s "
                  f"(a full disk?); it is left as it is", file=sys.stderr, flush=True)
        except OSError:
            pass
        return False
    return True


def _save(node, out: Path, which: str) -> bool:
    """The node's files; a full disk is said (if stderr still can be written), not raised."""
    try:
        node.save(out)
        return True
    except OSError as err:
        try:
            print(f"{which}-rt: error: writing its files to {out} failed: {err}",
                  file=sys.stderr, flush=True)
        except OSError:
            pass
        return False


def plant_main(argv: list[str] | None = None) -> int:
    return node_main("plant", argv)


def controller_main(argv: list[str] | None = None) -> int:
    return node_main("controller", argv)


if __name__ == "__main__":            # python -m suspension_hil.rig.nodes plant|controller ...
    if len(sys.argv) < 2 or sys.argv[1] not in ("plant", "controller"):
        print("usage: python -m suspension_hil.rig.nodes plant|controller --scenario FILE --out DIR",
              file=sys.stderr)
        sys.exit(EXIT_BAD_INPUT)
    sys.exit(node_main(sys.argv[1], sys.argv[2:]))
