"""The campaign figures of `hil bench`: the batched kernel's throughput in one process, and a
whole campaign (spec, runs on every core, table, summary, plots) with its wall time and memory.
Throughput is vehicle-seconds simulated per wall second (×real time over all runs)."""
from __future__ import annotations

import os
import resource
import tempfile
import time
from pathlib import Path

from suspension_hil.scenario import resolve
from suspension_hil.sim import batch

CAMPAIGN = """
[campaign]
duration_s = {duration}
seeds = 10
[grid]
controller = ["passive", "skyhook", "lqr-comfort", "fapismc-designed"]
[monte_carlo]
samples = {samples}
seed = 1
[monte_carlo.ranges]
sprung_mass_scale = [0.8, 1.3]
speed_kmh = [30.0, 90.0]
"""


def kernel_throughput(vehicles: int, duration_s: float, repeats: int = 3) -> dict:
    """fapismc-designed at 1 kHz on ISO C, `vehicles` in one batch, one process, stepped on one
    thread and on one per core (sim.batch's ranges), the two interleaved: the best and median
    of `repeats` each (roads are synthesised before the clock starts, as a campaign's batches
    share them)."""
    points = [resolve({"run": {"duration_s": duration_s, "seed": i % 5 + 1},
                       "plant": {"road": "iso8608:C", "sprung_mass_scale": 0.8 + 0.5 * i / vehicles},
                       "controller": {"law": "fapismc-designed"}}) for i in range(vehicles)]
    cores = os.cpu_count() or 1
    batch.batch_metrics(points[:2])                 # compile (or load the cache), roads
    batch.batch_metrics(points[:2], threads=cores)  # and the threads' pool
    runs: dict[int, list] = {1: [], cores: []}
    for _ in range(repeats):
        for threads in runs:
            spent: dict = {}
            t0 = time.perf_counter()
            batch.batch_metrics(points, timings=spent, threads=threads)
            runs[threads].append((time.perf_counter() - t0, spent))
    total = vehicles * duration_s

    def figures(measured: list) -> dict:
        walls = sorted(wall for wall, _ in measured)
        kernels = sorted(spent["kernel"] for _, spent in measured)
        stepping = sorted(spent["kernel"] + spent["noise"] for _, spent in measured)
        mid = len(walls) // 2
        return {"x_realtime_best": total / walls[0], "x_realtime_median": total / walls[mid],
                "kernel_x_realtime_best": total / kernels[0],
                "kernel_x_realtime_median": total / kernels[mid],
                "stepping_x_realtime_median": total / stepping[mid],
                "last_split_s": measured[-1][1]}
    return {"vehicles": vehicles, "duration_s": duration_s, **figures(runs[1]),
            "cores": cores, "all_cores": figures(runs[cores])}


def campaign_run(samples: int, duration_s: float) -> dict:
    """A campaign of 4 controllers × `samples` Monte Carlo draws × 10 seeds through `hil
    campaign`'s own code, on every core; wall time from the spec to the plots, peak memory."""
    from suspension_hil.campaign import run as runner, spec, summary
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.toml"
        path.write_text(CAMPAIGN.format(duration=duration_s, samples=samples))
        t0 = time.perf_counter()
        c = spec.load(path)
        result = runner.run(c, Path(tmp) / "out")
        summary.write_folder(Path(tmp) / "out", c, result)
        wall = time.perf_counter() - t0
    me = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    worker = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    workers = os.cpu_count() or 1
    return {"runs": len(c.points), "duration_s": duration_s, "wall_s": wall,
            "x_realtime": len(c.points) * duration_s / wall, "workers": workers,
            "peak_rss_mib": {"launcher": me, "largest_worker": worker,
                             "bound_total": me + workers * worker}}
