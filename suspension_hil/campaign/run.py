"""Running a campaign: every point not yet done, on local processes, resumable.

Each finished point is appended to `points.jsonl` in the campaign folder at once (its key, axis
values, seed and metrics), so an interrupted campaign loses only the points under way, and a
rerun skips every key it finds there. Points go to the workers in chunks (one `hil sim` each:
the same `simulate` and `physical_metrics`, so a row equals `hil sim` of its point). A progress
line with an ETA on a terminal, a plain line per tenth in CI.
"""
from __future__ import annotations

import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

from suspension_hil.campaign.spec import Campaign, Point
from suspension_hil.runtime.record import plain


def _run_points(points: list[Point]) -> list[dict]:
    from suspension_hil.sim.lockstep import simulate
    from suspension_hil.sim.metrics import physical_metrics
    out = []
    for p in points:
        metrics = physical_metrics(simulate(p.scenario), p.scenario.plant.rate_hz)
        out.append({"key": p.key, **p.row(), "metrics": metrics})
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


def run(campaign: Campaign, out: Path, workers: int | None = None, chunk: int = 4) -> dict:
    """Run what is not done yet; returns {"run": n, "skipped": n, "rows": [...]}."""
    out.mkdir(parents=True, exist_ok=True)
    results = out / "points.jsonl"
    done = done_keys(results)
    todo = [p for p in campaign.points if p.key not in done]
    workers = max(1, workers or os.cpu_count() or 1)
    progress = Progress(len(todo))
    with open(results, "a") as sink:
        if todo:
            chunks = [todo[i:i + chunk] for i in range(0, len(todo), chunk)]
            if workers == 1:
                finished = (_run_points(c) for c in chunks)
                for rows in finished:
                    _append(sink, rows, done)
                    progress.advance(len(rows))
            else:
                with ProcessPoolExecutor(max_workers=workers) as pool:
                    for future in as_completed([pool.submit(_run_points, c) for c in chunks]):
                        rows = future.result()
                        _append(sink, rows, done)
                        progress.advance(len(rows))
    rows = [done[p.key] for p in campaign.points]
    return {"run": len(todo), "skipped": len(campaign.points) - len(todo), "rows": rows}


def _append(sink, rows: list[dict], done: dict) -> None:
    for row in rows:
        sink.write(json.dumps(plain(row), sort_keys=True) + "\n")
        done[row["key"]] = row
    sink.flush()
