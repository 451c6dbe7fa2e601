"""Many runs at once: the lockstep simulation (sim.lockstep) of N points in one compiled loop.

Why: a campaign wants thousands of runs, and a step is a few hundred tiny operations, which
Python pays for one by one. kernel.run_batch (kernel.run_preview_batch for preview laws)
steps N vehicles' rows (suspension_hil.kernel) with the very compiled cycle functions the
objects of plant_rt and controller_rt call, so a run of a batch is `hil sim` of its point by
construction; this module lays the vehicles out (the rows of each point's Plant and
Controller), draws their sensor noise in Sensors' blocks from the same seeded generators, and
keeps the records a trace or the metrics need.

What it does not do: plugin laws, a vehicle FMU and runs through the rig's link
(`run.offline_link`); those are not `batchable` and a campaign runs them one by one with
`simulate`. A batch's laws are all preview laws or none (campaign.run groups them so).
"""
from __future__ import annotations

import time

import numpy as np

from controller_rt.controller import LAWS, build_controller
from plant_rt.plant import Plant
from plant_rt.sensors import Sensors
from suspension_hil import kernel
from suspension_hil.kernel import QUANTITIES
from suspension_hil.sim.metrics import scenario_metrics
from suspension_hil.sim.trace import Trace

# the metrics (sim.metrics.physical_metrics) need these six of QUANTITIES
METRIC_RECORDS = ("y_true0", "x0", "x1", "x_hat1", "tyre_load_ratio", "force")
RECORD_BYTES = 200 * 2 ** 20         # a batch's records stay below this (vehicles per batch)


def batchable(scenario) -> bool:
    """Whether the kernel can run this point (built-in law, no link between the nodes)."""
    return (not scenario.run.offline_link and not scenario.plant.fmu
            and scenario.controller.law in LAWS)


def batch_size(steps: int, limit: int = 250) -> int:
    """Vehicles per batch: `limit`, or fewer where the records of long runs would be large."""
    return max(1, min(limit, RECORD_BYTES // (steps * len(METRIC_RECORDS) * 8)))


class _Vehicles:
    """Every vehicle's rows (suspension_hil.kernel), taken from the very objects `simulate`
    steps: their parameter rows and their fresh state rows, one row per vehicle; for preview
    laws also their preview rows and the plant's preview heights and speed readings."""

    def __init__(self, scenarios, keep_roads: bool = False):
        n = len(scenarios)
        self.roads = []                            # the road heights, where a trace needs them
        self.steps = steps = scenarios[0].steps
        self.plant_params = np.zeros((n, kernel.PLANT_PARAMS))
        self.plant_state = np.zeros((n, kernel.PLANT_STATE))
        self.ctrl_params = np.zeros((n, kernel.CONTROLLER_PARAMS))
        self.ctrl_state = np.zeros((n, kernel.CONTROLLER_STATE))
        self.road_velocity = np.zeros((n, steps))
        self.noise_rngs, self.noise_std = [], np.zeros((n, 3))
        previews, designs = [], {}
        self.ahead = self.speeds = np.zeros((n, 0))
        for i, s in enumerate(scenarios):
            if s.steps != steps:
                raise ValueError("a batch's runs share their length")
            plant = Plant(s.plant, s.run.seed, s.steps)
            self.plant_params[i], self.plant_state[i] = plant.param_row, plant.state_row
            self.road_velocity[i] = plant.road_velocity[:s.steps]
            if keep_roads:
                self.roads.append(plant.road[:s.steps])
            self.noise_rngs.append(plant.sensors._rng)
            self.noise_std[i] = plant.sensors._std
            key = repr(s.controller)               # a dataclass: every field, floats exact
            if key not in designs:                 # the design depends on the controller only
                designs[key] = build_controller(s.controller)
            ctrl = designs[key]
            if not (ctrl.compiled or ctrl.preview_row is not None):
                raise ValueError(f"law {s.controller.law} is not batchable")
            self.ctrl_params[i], self.ctrl_state[i] = ctrl.param_row, ctrl.state_row
            if ctrl.preview_row is not None:
                if not previews:
                    self.ahead, self.speeds = np.full((n, steps), np.nan), np.full((n, steps),
                                                                                  np.nan)
                previews.append(ctrl.preview_row)
                for row, readings in ((self.ahead[i], plant.preview),
                                      (self.speeds[i], plant.speed_readings)):
                    if readings is not None:
                        row[:] = readings[:steps]
        if previews and len(previews) != n:
            raise ValueError("a batch's laws are all preview laws or none")
        self.preview = np.zeros((n, max((len(r) for r in previews), default=0)))
        for i, row in enumerate(previews):     # each row's header says where its parts are
            self.preview[i, :len(row)] = row

    def noise(self, k0: int, k1: int, i0: int, i1: int) -> np.ndarray:
        """Sensor noise of steps k0..k1 (a block of Sensors.BLOCK) of vehicles i0..i1, as
        Sensors draws it (each vehicle its own generator, so ranges can draw side by side)."""
        out = np.empty((i1 - i0, k1 - k0, 3))
        for i in range(i0, i1):
            draw = self.noise_rngs[i].standard_normal((Sensors.BLOCK, 3))
            out[i - i0] = (draw * self.noise_std[i])[:k1 - k0]
        return out

    def step(self, i0: int, i1: int, kept: np.ndarray, rec: np.ndarray) -> dict[str, float]:
        """Every step of vehicles i0..i1 (rec: their records, vehicle-major), block by block;
        the wall seconds of the noise draws and of the kernel."""
        clock = time.perf_counter
        spent = {"noise": 0.0, "kernel": 0.0}
        rows = slice(i0, i1)
        for k0 in range(0, self.steps, Sensors.BLOCK):
            k1 = min(self.steps, k0 + Sensors.BLOCK)
            t0 = clock()
            noise = self.noise(k0, k1, i0, i1)
            t1 = clock()
            block = (k0, k1, noise, self.road_velocity[rows], self.plant_params[rows],
                     self.plant_state[rows], self.ctrl_params[rows], self.ctrl_state[rows])
            if self.preview.shape[1]:
                kernel.run_preview_batch(*block, self.preview[rows], self.ahead[rows],
                                         self.speeds[rows], kept, rec)
            else:
                kernel.run_batch(*block, kept, rec)
            spent["noise"] += t1 - t0
            spent["kernel"] += clock() - t1
        return spent


def warm() -> None:
    """Load the compiled kernel and the design's libraries (python-control imports matplotlib,
    some 0.7 s) once, so that workers forked after it start with both."""
    none = np.zeros((0, 0))
    rows = (0, 0, np.zeros((0, 1, 3)), none, np.zeros((0, kernel.PLANT_PARAMS)),
            np.zeros((0, kernel.PLANT_STATE)), np.zeros((0, kernel.CONTROLLER_PARAMS)),
            np.zeros((0, kernel.CONTROLLER_STATE)))
    kept, rec = np.zeros(0, np.int64), np.zeros((0, 0, 0))
    kernel.run_batch(*rows, kept, rec)
    kernel.run_preview_batch(*rows, none, none, none, kept, rec)
    import control  # noqa: F401


class _Records:
    """One run's recorded metric columns, as physical_metrics reads a trace."""

    def __init__(self, rec: np.ndarray):
        acc, travel, vel, vel_hat, self.tyre_load_ratio, self.force = rec
        self.y_true = acc[:, None]
        self.x = np.column_stack([travel, vel])
        self.x_hat = np.column_stack([np.full_like(vel_hat, np.nan), vel_hat])


def simulate_batch(scenarios, keep=METRIC_RECORDS, timings: dict | None = None,
                   vehicles: "_Vehicles | None" = None, threads: int = 1) -> np.ndarray:
    """The runs of `scenarios` (same length, each `batchable`): the quantities `keep` (names of
    QUANTITIES) as records (len(keep), N, steps). `threads` > 1 steps that many ranges of the
    vehicles side by side (the kernel releases the GIL; each vehicle draws its own noise, so
    the records are the same bits). `timings`, if given, gathers the wall seconds of the
    setup, the noise draws and the kernel (hil bench; with threads, the slowest range's)."""
    clock = time.perf_counter
    t0 = clock()
    v = vehicles or _Vehicles(scenarios)
    n = len(scenarios)
    kept = np.array([QUANTITIES.index(name) for name in keep], np.int64)
    rec = np.empty((n, len(keep), v.steps))
    setup = clock() - t0
    bounds = np.linspace(0, n, max(1, min(threads, n)) + 1).astype(int)
    ranges = list(zip(bounds[:-1], bounds[1:]))
    if len(ranges) == 1:
        spent = v.step(0, n, kept, rec)
    else:
        from concurrent.futures import ThreadPoolExecutor
        with ThreadPoolExecutor(len(ranges)) as pool:
            parts = list(pool.map(lambda r: v.step(r[0], r[1], kept, rec[r[0]:r[1]]), ranges))
        spent = max(parts, key=lambda part: part["noise"] + part["kernel"])
    if timings is not None:
        for name, seconds in {"setup": setup, **spent}.items():
            timings[name] = timings.get(name, 0.0) + seconds
    return rec.transpose(1, 0, 2)


def simulate_one(scenario) -> Trace:
    """`hil sim`'s trace of one batchable point, from the kernel (a batch of one)."""
    v = _Vehicles([scenario], keep_roads=True)
    rec = dict(zip(QUANTITIES, simulate_batch([scenario], keep=QUANTITIES, vehicles=v)[:, 0]))
    n, road = scenario.steps, v.roads[0]

    def block(prefix, width):
        return np.column_stack([rec[f"{prefix}{i}"] for i in range(width)])
    return Trace(np.arange(n) / scenario.plant.rate_hz, road, block("x", 4), block("y_true", 3),
                 block("y_meas", 3), block("x_hat", 4), rec["force_cmd"], rec["force"],
                 rec["sigma"], rec["k_hat"], rec["tyre_load_ratio"], {})


def batch_metrics(scenarios, timings: dict | None = None,
                  threads: int = 1) -> list[dict[str, float]]:
    """physical_metrics of every run of the batch, as `hil sim` reports them."""
    rec = simulate_batch(scenarios, timings=timings, threads=threads)
    return [scenario_metrics(_Records(rec[:, i]), s)
            for i, s in enumerate(scenarios)]
