"""Running a campaign: every point not yet done, batched, on local processes or a Dask cluster,
resumable.

Each finished point is appended to `points.jsonl` in the campaign folder at once (its key, axis
values, seed and metrics), so an interrupted campaign loses only the points under way, and a
rerun skips every key it finds there. Points go to the workers in tasks: points the batched
engine can run (sim.batch: built-in laws, no link) in batches of up to `batch` vehicles of one
length, sorted so that a batch shares its roads; the others a few at a time through `simulate`.
Either way a row equals `hil sim` of its point, so the executor and the batching change nothing
in the table. A progress line with an ETA on a terminal, a plain line per tenth in CI.
"""
from __future__ import annotations

import json
import logging
import math
import os
import sys
import time
from pathlib import Path

from controller_rt.controller import PREVIEW_LAWS
from suspension_hil.campaign.spec import Campaign, Point
from suspension_hil.runtime.record import plain
from suspension_hil.sim import batch as batched

POINT_TASK = 4                       # points per task of the point-by-point path


def run_task(points: list[Point], use_batch: bool) -> list[dict]:
    """One task's rows (what a worker runs, local or on Dask)."""
    if use_batch:
        metrics = batched.batch_metrics([p.scenario for p in points])
    else:
        from suspension_hil.sim.lockstep import simulate
        from suspension_hil.sim.metrics import scenario_metrics
        metrics = [scenario_metrics(simulate(p.scenario), p.scenario)
                   for p in points]
    return [{"key": p.key, **p.row(), "metrics": m} for p, m in zip(points, metrics)]


def tasks(points: list[Point], workers: int, batch: int | None = 250) -> list[tuple[list, bool]]:
    """The points as (points, batched) tasks: batches of one length and of preview laws or
    none, roads kept together, at least a task per worker where there are enough points;
    `batch=None` runs all one by one."""
    fast = [p for p in points if batch and batched.batchable(p.scenario)]
    fast_keys = {p.key for p in fast}
    slow = [p for p in points if p.key not in fast_keys]
    out = []
    by_length: dict[tuple[int, bool], list[Point]] = {}
    for p in fast:
        previews = p.scenario.controller.law in PREVIEW_LAWS
        by_length.setdefault((p.scenario.steps, previews), []).append(p)
    for (steps, _), group in sorted(by_length.items()):
        # a seed's road is one synthesis (plant_rt.roads caches a few): keep its points together
        group.sort(key=lambda p: (p.scenario.plant.road, p.scenario.run.seed))
        size = min(batched.batch_size(steps, batch), max(1, math.ceil(len(group) / workers)))
        out += [(group[i:i + size], True) for i in range(0, len(group), size)]
    out += [(slow[i:i + POINT_TASK], False) for i in range(0, len(slow), POINT_TASK)]
    return out


def done_keys(path: Path) -> dict[str, dict]:
    """The points already in `points.jsonl`; a line cut short by an interruption is dropped."""
    done = {}
    if path.is_file():
        for line in path.read_text().splitlines():
            try:
                row = json.loads(line)
            except ValueError:
                continue
            done[row["key"]] = row
    return done


class Progress:
    def __init__(self, total: int, stream=sys.stderr):
        self.total, self.stream = total, stream
        self.done = 0
        self.t0 = time.monotonic()
        self.tty = stream.isatty()
        self._next_tenth = 1

    def advance(self, n: int) -> None:
        self.done += n
        elapsed = time.monotonic() - self.t0
        eta = elapsed / self.done * (self.total - self.done) if self.done else 0.0
        line = f"campaign: {self.done}/{self.total} points, {elapsed:.0f} s, ETA {eta:.0f} s"
        if self.tty:
            self.stream.write("\r" + line + ("\n" if self.done == self.total else ""))
            self.stream.flush()
        elif self.total and self.done * 10 >= self._next_tenth * self.total:
            self._next_tenth = self.done * 10 // self.total + 1
            print(line, file=self.stream, flush=True)


def _local(work, workers: int):
    """Rows of each task as it finishes, on `workers` local processes (1: this process)."""
    if workers == 1:
        for points, fast in work:
            yield run_task(points, fast)
        return
    from concurrent.futures import ProcessPoolExecutor, as_completed
    batched.warm()                            # the workers fork with the kernel loaded
    with ProcessPoolExecutor(max_workers=workers) as pool:
        for future in as_completed([pool.submit(run_task, p, f) for p, f in work]):
            yield future.result()


def run_points(points: list[Point], workers: int | None = None, batch: int = 250) -> list[dict]:
    """Rows of `points` (batched where the kernel can), on `workers` local processes (default
    the CPU count): a campaign without its folder, for reports that sweep points of their own."""
    workers = workers or os.cpu_count() or 1
    return [row for rows in _local(tasks(points, workers, batch), workers) for row in rows]


def _dask(work, scheduler: str):
    """The same on Dask: `local` starts a LocalCluster of this machine's cores (loopback only),
    anything else is a scheduler's address (tcp://HOST:PORT) whose workers have this package."""
    from distributed import Client, LocalCluster, as_completed
    cluster = None
    if scheduler == "local":
        cluster = LocalCluster(n_workers=os.cpu_count() or 1, threads_per_worker=1,
                               processes=True, host="127.0.0.1", dashboard_address=None,
                               silence_logs=logging.WARNING)
    try:
        with Client(cluster if cluster is not None else scheduler) as client:
            futures = [client.submit(run_task, p, f, pure=False) for p, f in work]
            for future in as_completed(futures):
                yield future.result()
    finally:
        if cluster is not None:
            cluster.close()


def run(campaign: Campaign, out: Path, workers: int | None = None, scheduler: str | None = None,
        batch: int | None = 250) -> dict:
    """Run what is not done yet; returns {"run": n, "skipped": n, "rows": [...]}."""
    out.mkdir(parents=True, exist_ok=True)
    results = out / "points.jsonl"
    done = done_keys(results)
    todo = [p for p in campaign.points if p.key not in done]
    workers = max(1, workers or os.cpu_count() or 1)
    work = tasks(todo, workers, batch)
    progress = Progress(len(todo))
    with open(results, "a") as sink:
        if work:
            for rows in (_dask(work, scheduler) if scheduler else _local(work, workers)):
                _append(sink, rows, done)
                progress.advance(len(rows))
    rows = [done[p.key] for p in campaign.points]
    return {"run": len(todo), "skipped": len(campaign.points) - len(todo), "rows": rows}


def _append(sink, rows: list[dict], done: dict) -> None:
    for row in rows:
        sink.write(json.dumps(plain(row), sort_keys=True) + "\n")
        done[row["key"]] = row
    sink.flush()
