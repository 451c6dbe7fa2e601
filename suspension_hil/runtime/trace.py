"""Rerun traces of a node, off its hot path.

The loop already writes every cycle into preallocated arrays (suspension_hil.runtime.record.Columns); a worker
thread reads the rows added since its last pass every `period_s` (0.2 s) and sends them with
`send_columns`, one call per entity (a group of named series, e.g. /ride: true and measured),
on a simulation timeline (`sim_time`) and the wall clock (`wall_time`, seconds since the epoch;
offline runs have none). So the loop pays nothing per sample; what the worker costs it (the
GIL) is what `hil bench --trace` measures. Both nodes of a run use one recording id, so the viewer merges
them. Rerun is optional: without rerun-sdk, `TraceRecorder.create` returns None and says why.

A file sink keeps an index entry per chunk in memory until its file is closed (the .rrd footer),
some 50 MiB an hour for a node's 1 kHz traces. So a long recording is written in segments of
`segment_s` (300 s) of simulated time: `plant.rrd`, `plant-part1.rrd`, ..., and the memory stays
flat (`parts` lists them; `rerun rrd merge` joins them, as the rig does). A switch of file holds
the GIL for about 1 ms, once a segment.

Every Rerun process the project starts runs with Rerun's analytics disabled
(`disable_analytics`, which is `rerun analytics disable` for this user, done once).
"""
from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

APP_ID = "suspension-hil"
log = logging.getLogger(__name__)


def rerun_available() -> bool:
    try:
        import rerun  # noqa: F401
        return True
    except ImportError:
        return False


def _analytics_config() -> Path:
    base = os.environ.get("XDG_CONFIG_HOME") or os.path.join(os.path.expanduser("~"), ".config")
    return Path(base) / "rerun" / "analytics.json"


def analytics_disabled() -> bool:
    try:
        return json.loads(_analytics_config().read_text()).get("analytics_enabled") is False
    except (OSError, ValueError):
        return False


def disable_analytics() -> bool:
    """Turn Rerun's analytics off for this user unless already off; True when off."""
    if analytics_disabled():
        return True
    subprocess.run(rerun_command() + ["analytics", "disable"],
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=60, check=False)
    return analytics_disabled()


def rerun_command() -> list[str]:
    """The `rerun` CLI binary of the rerun-sdk in this environment, run directly (its Python
    wrapper would leave the binary behind when the wrapper is terminated)."""
    import rerun_cli
    binary = Path(rerun_cli.__file__).parent / "rerun"
    return [str(binary)] if binary.is_file() else [sys.executable, "-m", "rerun_cli"]


class TraceRecorder:
    """Streams named arrays (row k = cycle k) to a .rrd file and optionally a live viewer."""

    def __init__(self, path: Path, recording_id: str,
                 signals: Mapping[str, Mapping[str, np.ndarray]],
                 sim_time: np.ndarray, wall_time: np.ndarray | None, rows: Callable[[], int],
                 viewer_url: str | None = None, period_s: float = 0.2, blueprint: Any = None,
                 quiet: Callable[[], float] | None = None, segment_s: float = 300.0) -> None:
        import rerun as rr
        self.rr = rr
        self.path = Path(path)
        # entity -> {series name -> array}: one send per entity, its series named in the viewer
        self.signals = {e: dict(series) for e, series in signals.items()}
        self.sim_time, self.wall_time = sim_time, wall_time
        self.rows = rows
        self.period_s = period_s
        # seconds the node's loop will stay idle from now (0: busy): a send holds the GIL for
        # up to ~100 µs, so it waits for a quiet window instead of delaying the loop
        self.quiet = quiet
        self.stream = rr.RecordingStream(APP_ID, recording_id=recording_id)
        self.viewer_url, self.blueprint = viewer_url, blueprint
        self.segment_s = segment_s
        self.parts: list[Path] = []
        self._segment_from: float | None = None   # sim time of the segment's first row
        self._open_part()
        self.sent = 0
        self.batches = 0
        self.cpu_s = 0.0          # CPU time the worker spent sending (its cost to the node)
        self.failure = ""
        self._stop = threading.Event()
        self._worker = threading.Thread(target=self._run, name="rerun-trace", daemon=True)
        # Name the series, and warm up: the first send of an entity costs ~1 ms (16 ms for a
        # node's set), paid here, before any loop runs, not by the worker while it does.
        empty = np.zeros(0)
        indexes = [rr.TimeColumn("sim_time", duration=empty)]
        if self.wall_time is not None:
            indexes.append(rr.TimeColumn("wall_time", timestamp=empty))
        for entity, series in self.signals.items():
            rr.log(entity, rr.SeriesLines(names=list(series)), static=True, recording=self.stream)
            rr.send_columns(entity, indexes=indexes,
                            columns=rr.Scalars.columns(scalars=np.zeros((0, len(series)))),
                            recording=self.stream)

    def _open_part(self) -> None:
        """Send from here on into a new file (the previous one is flushed and closed)."""
        rr = self.rr
        k = len(self.parts)
        path = self.path if k == 0 else self.path.with_name(
            f"{self.path.stem}-part{k}{self.path.suffix}")
        sinks = [rr.FileSink(str(path))]
        if self.viewer_url:
            sinks.append(rr.GrpcSink(self.viewer_url))
        self.stream.set_sinks(*sinks, default_blueprint=self.blueprint)
        self.parts.append(path)

    @classmethod
    def create(cls, *args: Any, **kwargs: Any) -> "TraceRecorder | None":
        if not rerun_available():
            log.warning("rerun-sdk is not installed; no .rrd is written")
            return None
        disable_analytics()
        return cls(*args, **kwargs)

    def start(self) -> "TraceRecorder":
        self._worker.start()
        return self

    def _run(self) -> None:
        """Every period: the new rows, one entity at a time with a pause between, so the GIL
        is never held for long (~50-100 µs a call); at the lowest CPU priority, so the
        scheduler prefers the loop."""
        try:
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), 19)
        except (OSError, AttributeError):
            pass
        while not self._stop.wait(self.period_s) and not self.failure:
            cpu = time.thread_time()
            self._guarded(self.flush, pause_s=self.period_s / (2 * max(len(self.signals), 1)))
            self.cpu_s += time.thread_time() - cpu

    def _guarded(self, call: Callable[..., Any], **kwargs: Any) -> None:
        """A recording that cannot be written (a full disk) is the recorder's failure, said
        once; the node's loop and its other files go on."""
        try:
            call(**kwargs)
        except (RuntimeError, OSError) as err:      # rerun-sdk raises RuntimeError
            if not self.failure:
                self.failure = f"{self.path.name}: {err}"
                log.error("Rerun recording stopped: %s", self.failure)

    def flush(self, pause_s: float = 0.0) -> None:
        """Send the rows added since the last call, one call per entity."""
        n = self.rows()
        lo = self.sent
        if n <= lo:
            return
        rr = self.rr
        indexes = [rr.TimeColumn("sim_time", duration=self.sim_time[lo:n])]
        if self.wall_time is not None:
            indexes.append(rr.TimeColumn("wall_time", timestamp=self.wall_time[lo:n]))
        for entity, series in self.signals.items():
            values = np.column_stack([a[lo:n] for a in series.values()])
            self._wait_quiet()
            rr.send_columns(entity, indexes=indexes, columns=rr.Scalars.columns(scalars=values),
                            recording=self.stream)
            if pause_s and not self._stop.is_set():
                time.sleep(pause_s)
        self.sent = n
        self.batches += 1
        if self._segment_from is None:          # the arrays are filled as the loop runs
            self._segment_from = float(self.sim_time[lo])
        if float(self.sim_time[n - 1]) - self._segment_from >= self.segment_s:
            self._segment_from = float(self.sim_time[n - 1])
            self._open_part()

    def _wait_quiet(self, need_s: float = 3e-4, patience_s: float = 0.05) -> None:
        """Until the loop has `need_s` of idle time ahead (or `patience_s` has passed)."""
        if self.quiet is None or self._stop.is_set():
            return
        give_up = time.perf_counter() + patience_s
        while self.quiet() < need_s and time.perf_counter() < give_up:
            time.sleep(1e-4)

    def close(self) -> None:
        """Stop the worker, send what is left, flush and close the file."""
        self._stop.set()
        if self._worker.is_alive():
            self._worker.join(5.0)
        if not self.failure:
            self._guarded(self.flush)
        self._guarded(self.stream.flush)
        self._guarded(self.stream.disconnect)


def merge(parts: list[Path], blueprint: Path, out: Path) -> Path:
    """One .rrd of a run: the nodes' recordings and a blueprint file (`rerun rrd merge`)."""
    existing = [str(p) for p in parts if Path(p).is_file()]
    with open(out, "wb") as fh:
        subprocess.run(rerun_command() + ["rrd", "merge", *existing, str(blueprint)], stdout=fh,
                       stderr=subprocess.PIPE, timeout=3600, check=True)     # an hour's: minutes
    return out


def verify(path: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(rerun_command() + ["rrd", "verify", str(path)], capture_output=True,
                          text=True, timeout=300)
