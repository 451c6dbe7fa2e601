"""Many runs at once: the lockstep simulation (sim.lockstep) of N points in one compiled loop.

Why a kernel: `hil sim` steps the plant's and the controller's Python objects, some 70 times
real time; a campaign wants thousands of runs. The kernel below is that arithmetic written once
more over arrays of vehicles, compiled by numba (`hil bench`'s campaign section measures it
beside `hil sim`; numpy with a batch axis stayed below the target, since a step is a few hundred
tiny operations). It does each operation of plant_rt and controller_rt in their order, so a
run of a batch equals `hil sim` of its point (tests/test_batch.py: within 1e-9, and in practice
bit for bit): the actuator's lag, rate and force limits, the sensors' noise (drawn from the
same seeded generator, in the same blocks), bias, clipping and ADC rounding, the steady-state
Kalman filter, the built-in laws with their adaptation, the controller's force limit.

What it does not do: plugin laws, the preview laws, a vehicle FMU and runs through the rig's
link (`run.offline_link`); those are not `batchable` and a campaign runs them one by one with `simulate`.
"""
from __future__ import annotations

import json
import math
import time

import numpy as np

from controller_rt.controller import FEEDBACK_LAWS, build_controller
from controller_rt.laws import Fapismc, Passive, Skyhook, StateFeedback
from plant_rt.plant import Plant
from plant_rt.sensors import Sensors
from suspension_hil.sim.metrics import scenario_metrics
from suspension_hil.sim.trace import Trace

try:
    from numba import njit
except ImportError:                  # a platform without numba: everything runs on the objects
    njit = None

PASSIVE, FEEDBACK, SKYHOOK, FAPISMC = 0, 1, 2, 3
# What the kernel can record per step, in this order: a trace (sim.trace.Trace) needs them all,
# the metrics (sim.metrics.physical_metrics) the six of METRIC_RECORDS.
QUANTITIES = ("y_true0", "y_true1", "y_true2", "x0", "x1", "x2", "x3", "y_meas0", "y_meas1",
              "y_meas2", "x_hat0", "x_hat1", "x_hat2", "x_hat3", "force_cmd", "force", "sigma",
              "k_hat", "tyre_load_ratio")
METRIC_RECORDS = ("y_true0", "x0", "x1", "x_hat1", "tyre_load_ratio", "force")
RECORD_BYTES = 200 * 2 ** 20         # a batch's records stay below this (vehicles per batch)


def available() -> bool:
    return njit is not None


def batchable(scenario) -> bool:
    """Whether the kernel can run this point (built-in law, no link between the nodes)."""
    return (available() and not scenario.run.offline_link and not scenario.plant.fmu
            and scenario.controller.law in FEEDBACK_LAWS)


def batch_size(steps: int, limit: int = 250) -> int:
    """Vehicles per batch: `limit`, or fewer where the records of long runs would be large."""
    return max(1, min(limit, RECORD_BYTES // (steps * len(METRIC_RECORDS) * 8)))


class _Vehicles:
    """Every number the kernel needs, one row per vehicle, taken from the very objects
    `simulate` steps (so the two cannot drift apart)."""

    def __init__(self, scenarios, keep_roads: bool = False):
        n = len(scenarios)
        self.roads = []                            # the road heights, where a trace needs them
        self.steps = scenarios[0].steps
        self.plant_step = np.zeros((n, 4, 7))      # Ad | Bd | Ed | Gd rows
        self.plant_out = np.zeros((n, 3, 5))       # C | D rows
        self.actuator = np.zeros((n, 3))           # lag factor, max step, force limit
        self.sensor = np.zeros((n, 3, 3))          # bias, full scale, lsb per channel
        # kt / F_static, ct / F_static, F_static, unilateral tyre (1.0) or linear (0.0)
        self.ratio = np.zeros((n, 4))
        self.bump_stop = np.zeros((n, 3))          # on (1.0) or off, clearance, stiffness
        self.road_velocity = np.zeros((n, self.steps))
        self.kf_out = np.zeros((n, 3, 5))
        self.kf_gain = np.zeros((n, 4, 3))
        self.kf_step = np.zeros((n, 4, 5))
        # the filter's tyre: kt / F_static, ct / F_static, F_static, unilateral, then Gd
        self.kf_contact = np.zeros((n, 8))
        self.law = np.zeros(n, np.int64)
        self.feedback = np.zeros((n, 4))           # K of u = -K x, or c_sky in [1]
        self.smc_rows = np.zeros((n, 3, 4))        # alpha1 | dt alpha2 | equivalent-control row
        self.smc_innov = np.zeros((n, 3))
        self.smc_flags = np.zeros((n, 3), np.int64)     # innovation term, bounded, anti-windup
        # inv_a1b, dt, phi, w, gamma, k0, dead_zone, leakage, k_max, force limit
        self.smc = np.zeros((n, 10))
        self.noise_rngs, self.noise_std = [], np.zeros((n, 3))
        designs = {}
        for i, s in enumerate(scenarios):
            if s.steps != self.steps:
                raise ValueError("a batch's runs share their length")
            plant = Plant(s.plant, s.run.seed, s.steps)
            self.plant_step[i] = plant.car._step_rows
            self.plant_out[i] = plant.car._output_rows
            a = plant.actuator
            self.actuator[i] = a._alpha, a._max_step, a.config.force_limit_n
            sensors = plant.sensors
            self.sensor[i] = np.array([sensors._bias, sensors._fs, sensors._lsb]).T
            self.ratio[i] = plant.car.contact
            if plant.car.bump_stop is not None:
                self.bump_stop[i] = (1.0, *plant.car.bump_stop)
            self.road_velocity[i] = plant.road_velocity[:s.steps]
            if keep_roads:
                self.roads.append(plant.road[:s.steps])
            self.noise_rngs.append(sensors._rng)
            self.noise_std[i] = sensors._std
            key = json.dumps(s.to_dict()["controller"], sort_keys=True, default=str)
            if key not in designs:                 # the design depends on the controller only
                designs[key] = build_controller(s.controller)
            self._controller(i, designs[key])

    def _controller(self, i, ctrl) -> None:
        kf, law = ctrl.kf, ctrl.law
        self.kf_out[i], self.kf_gain[i], self.kf_step[i] = kf._out, kf._gain, kf._step
        if kf._contact is not None:
            self.kf_contact[i] = (*kf._contact[0], *kf._contact[1])
        self.smc[i, 9] = ctrl.limit
        if isinstance(law, Passive):
            self.law[i] = PASSIVE
        elif isinstance(law, StateFeedback):
            self.law[i], self.feedback[i] = FEEDBACK, law._k
        elif isinstance(law, Skyhook):
            self.law[i], self.feedback[i, 1] = SKYHOOK, law.c_sky
        elif isinstance(law, Fapismc):
            a = law.adapt
            self.law[i] = FAPISMC
            self.smc_rows[i] = law._rows
            if law._innov_row is not None:
                self.smc_innov[i], self.smc_flags[i, 0] = law._innov_row, 1
            self.smc_flags[i, 1] = int(a.bounded)
            self.smc_flags[i, 2] = int(law.force_limit is not None)
            if law.force_limit is not None and law.force_limit != ctrl.limit:
                raise ValueError("the kernel's anti-windup limit is the controller's")
            self.smc[i, :9] = (law._inv_a1b, law.dt, law.fuzzy.phi, law.fuzzy.w, a.gamma, a.k0,
                               a.dead_zone, a.leakage_per_s, a.k_max)
        else:
            raise ValueError(f"law {type(law).__name__} is not batchable")

    def noise(self, k0: int, k1: int) -> np.ndarray:
        """Sensor noise of steps k0..k1 (a block of Sensors.BLOCK), as Sensors draws it."""
        out = np.empty((len(self.noise_rngs), k1 - k0, 3))
        for i, rng in enumerate(self.noise_rngs):
            out[i] = (rng.standard_normal((Sensors.BLOCK, 3)) * self.noise_std[i])[:k1 - k0]
        return out


def _kernel(k0, k1, noise, road_velocity, plant_step, plant_out, actuator, sensor, ratio, bump,
            kf_out, kf_gain, kf_step, kf_contact, law, feedback, smc_rows, smc_innov, smc_flags,
            smc, x, force, x_kf, innov, command, integral, k_hat, kept, rec):
    """Steps k0..k1 of every vehicle; the state arrays carry over to the next call. Each line
    is the scalar code's, in its order of operations (plant_rt.plant.Plant.cycle, then
    controller_rt.controller.Controller.step). Quantity kept[j] goes to rec[j]."""
    y = np.empty(3)
    q = np.empty(len(QUANTITIES))
    for i in range(x.shape[0]):
        ps, po, kfo, kfg, kfs = plant_step[i], plant_out[i], kf_out[i], kf_gain[i], kf_step[i]
        alpha, max_step, limit = actuator[i, 0], actuator[i, 1], actuator[i, 2]
        kt, ct, f_static, unilateral = ratio[i, 0], ratio[i, 1], ratio[i, 2], ratio[i, 3] > 0
        x0, x1, x2, x3 = x[i, 0], x[i, 1], x[i, 2], x[i, 3]
        h0, h1, h2, h3 = x_kf[i, 0], x_kf[i, 1], x_kf[i, 2], x_kf[i, 3]
        f, u_prev, integ, kh = force[i], command[i], integral[i], k_hat[i]
        e0, e1, e2 = innov[i, 0], innov[i, 1], innov[i, 2]
        for k in range(k0, k1):
            w = road_velocity[i, k]
            # the actuator (Actuator.step)
            target = f + alpha * (u_prev - f)
            delta = min(max(target - f, -max_step), max_step)
            f = f + delta
            if abs(f) >= limit:
                f = math.copysign(limit, f)
            fa = f                                 # with the bump stops' (bump_stop_force)
            if bump[i, 0] > 0:
                d = abs(x0) - bump[i, 1]
                if d > 0.0:
                    fa = f + (-bump[i, 2] * d * d if x0 > 0.0 else bump[i, 2] * d * d)
            # the sensors with that force acting (QuarterCar.outputs, Sensors.measure)
            for c in range(3):
                yt = po[c, 0] * x0 + po[c, 1] * x1 + po[c, 2] * x2 + po[c, 3] * x3 + po[c, 4] * fa
                q[c] = yt
                v = yt + sensor[i, c, 0] + noise[i, k - k0, c]
                fs = sensor[i, c, 1]
                if v > fs or v < -fs:
                    v = fs if v > 0 else -fs
                y[c] = np.rint(v / sensor[i, c, 2]) * sensor[i, c, 2]
                q[7 + c] = y[c]
            q[3], q[4], q[5], q[6] = x0, x1, x2, x3
            r = -(kt * x2 + ct * (x3 - w))
            g = f_static * (-1.0 - r) if unilateral and r < -1.0 else 0.0   # contact_correction
            q[18] = -1.0 if unilateral and r < -1.0 else r
            q[15] = f
            # the step to the next sample (QuarterCar.step)
            n0 = ps[0, 0] * x0 + ps[0, 1] * x1 + ps[0, 2] * x2 + ps[0, 3] * x3 + ps[0, 4] * fa + ps[0, 5] * w + ps[0, 6] * g
            n1 = ps[1, 0] * x0 + ps[1, 1] * x1 + ps[1, 2] * x2 + ps[1, 3] * x3 + ps[1, 4] * fa + ps[1, 5] * w + ps[1, 6] * g
            n2 = ps[2, 0] * x0 + ps[2, 1] * x1 + ps[2, 2] * x2 + ps[2, 3] * x3 + ps[2, 4] * fa + ps[2, 5] * w + ps[2, 6] * g
            n3 = ps[3, 0] * x0 + ps[3, 1] * x1 + ps[3, 2] * x2 + ps[3, 3] * x3 + ps[3, 4] * fa + ps[3, 5] * w + ps[3, 6] * g
            x0, x1, x2, x3 = n0, n1, n2, n3
            # the filter's update with y (KalmanFilter.update), then its prediction
            e0 = y[0] - (kfo[0, 0] * h0 + kfo[0, 1] * h1 + kfo[0, 2] * h2 + kfo[0, 3] * h3 + kfo[0, 4] * u_prev)
            e1 = y[1] - (kfo[1, 0] * h0 + kfo[1, 1] * h1 + kfo[1, 2] * h2 + kfo[1, 3] * h3 + kfo[1, 4] * u_prev)
            e2 = y[2] - (kfo[2, 0] * h0 + kfo[2, 1] * h1 + kfo[2, 2] * h2 + kfo[2, 3] * h3 + kfo[2, 4] * u_prev)
            h0 = h0 + kfg[0, 0] * e0 + kfg[0, 1] * e1 + kfg[0, 2] * e2
            h1 = h1 + kfg[1, 0] * e0 + kfg[1, 1] * e1 + kfg[1, 2] * e2
            h2 = h2 + kfg[2, 0] * e0 + kfg[2, 1] * e1 + kfg[2, 2] * e2
            h3 = h3 + kfg[3, 0] * e0 + kfg[3, 1] * e1 + kfg[3, 2] * e2
            q[10], q[11], q[12], q[13] = h0, h1, h2, h3
            p0 = kfs[0, 0] * h0 + kfs[0, 1] * h1 + kfs[0, 2] * h2 + kfs[0, 3] * h3 + kfs[0, 4] * u_prev
            p1 = kfs[1, 0] * h0 + kfs[1, 1] * h1 + kfs[1, 2] * h2 + kfs[1, 3] * h3 + kfs[1, 4] * u_prev
            p2 = kfs[2, 0] * h0 + kfs[2, 1] * h1 + kfs[2, 2] * h2 + kfs[2, 3] * h3 + kfs[2, 4] * u_prev
            p3 = kfs[3, 0] * h0 + kfs[3, 1] * h1 + kfs[3, 2] * h2 + kfs[3, 3] * h3 + kfs[3, 4] * u_prev
            kc = kf_contact[i]
            airborne = False
            if kc[3] > 0:                          # its tyre cannot pull (contact_correction)
                r = -(kc[0] * h2 + kc[1] * (h3 - 0.0))
                airborne = r < -1.0
                if airborne:
                    g = kc[2] * (-1.0 - r)
                    p0, p1, p2, p3 = p0 + kc[4] * g, p1 + kc[5] * g, p2 + kc[6] * g, p3 + kc[7] * g
            h0, h1, h2, h3 = p0, p1, p2, p3
            # the law on the prediction (controller_rt.laws)
            kind = law[i]
            sigma = math.nan
            if kind == PASSIVE:
                u = 0.0
            elif kind == FEEDBACK:
                kk = feedback[i]
                u = -(kk[0] * h0 + kk[1] * h1 + kk[2] * h2 + kk[3] * h3)
            elif kind == SKYHOOK:
                u = -feedback[i, 1] * h1
            else:
                r, p = smc_rows[i], smc[i]
                a1x = r[0, 0] * h0 + r[0, 1] * h1 + r[0, 2] * h2 + r[0, 3] * h3
                d_integral = r[1, 0] * h0 + r[1, 1] * h1 + r[1, 2] * h2 + r[1, 3] * h3
                ceq = r[2, 0] * h0 + r[2, 1] * h1 + r[2, 2] * h2 + r[2, 3] * h3
                sigma = a1x + integ
                if smc_flags[i, 0]:
                    li = smc_innov[i]
                    ceq += li[0] * e0 + li[1] * e1 + li[2] * e2
                # FuzzySwitching: memberships and the centroid of eq 28
                phi, wf = p[2], p[3]
                s = sigma / phi
                neg = min(1.0, max(0.0, -s))
                pos = min(1.0, max(0.0, s))
                zero = max(0.0, 1.0 - abs(s))
                fz = (wf * neg + 0.0 * zero - wf * pos) / (neg + zero + pos)
                u = p[0] * (-ceq + p[1] * kh * fz)
                # Fapismc._advance: its anti-windup, then _adapt and the integral
                if not smc_flags[i, 2] or (not airborne and -p[9] <= u <= p[9]):
                    if not smc_flags[i, 1]:
                        kh += p[1] * abs(sigma) / p[4]
                    else:
                        grow = abs(sigma) / p[4] if abs(sigma) > p[6] * phi else 0.0
                        kh += p[1] * (grow - p[7] * (kh - p[5]))
                        kh = min(max(kh, 0.0), p[8])
                    integ += d_integral
                else:
                    integ = -a1x
            # Controller.step's force limit
            lim = smc[i, 9]
            if not -lim <= u <= lim:
                u = min(max(u, -lim), lim) if math.isfinite(u) else 0.0
            u_prev = u
            q[14], q[16], q[17] = u, sigma, kh
            for j in range(len(kept)):
                rec[j, i, k] = q[kept[j]]
        x[i, 0], x[i, 1], x[i, 2], x[i, 3] = x0, x1, x2, x3
        x_kf[i, 0], x_kf[i, 1], x_kf[i, 2], x_kf[i, 3] = h0, h1, h2, h3
        innov[i, 0], innov[i, 1], innov[i, 2] = e0, e1, e2
        force[i], command[i], integral[i], k_hat[i] = f, u_prev, integ, kh


_compiled = None


def warm() -> None:
    """Load the compiled kernel and the design's libraries (python-control imports matplotlib,
    some 0.7 s) once, so that workers forked after it start with both."""
    if available():
        _kernel_compiled()
        import control  # noqa: F401


def _kernel_compiled():
    global _compiled
    if _compiled is None:
        _compiled = njit(cache=True, nogil=True, error_model="numpy")(_kernel)
    return _compiled


class _Records:
    """One run's recorded metric columns, as physical_metrics reads a trace."""

    def __init__(self, rec: np.ndarray):
        acc, travel, vel, vel_hat, self.tyre_load_ratio, self.force = rec
        self.y_true = acc[:, None]
        self.x = np.column_stack([travel, vel])
        self.x_hat = np.column_stack([np.full_like(vel_hat, np.nan), vel_hat])


def simulate_batch(scenarios, compiled: bool = True, keep=METRIC_RECORDS,
                   timings: dict | None = None, vehicles: "_Vehicles | None" = None) -> np.ndarray:
    """The runs of `scenarios` (same length, each `batchable`): the quantities `keep` (names of
    QUANTITIES) as records (len(keep), N, steps). `compiled=False` runs the same kernel as
    plain Python (slow; for checking the kernel). `timings`, if given, gathers the wall
    seconds of the setup, the noise draws and the kernel (hil bench)."""
    clock = time.perf_counter
    t0 = clock()
    v = vehicles or _Vehicles(scenarios)
    n, steps = len(scenarios), v.steps
    kernel = _kernel_compiled() if compiled else _kernel
    x, x_kf = np.zeros((n, 4)), np.zeros((n, 4))
    innov = np.zeros((n, 3))
    force, command, integral = np.zeros(n), np.zeros(n), np.zeros(n)
    k_hat = np.where(v.law == FAPISMC, v.smc[:, 5], math.nan)
    kept = np.array([QUANTITIES.index(name) for name in keep], np.int64)
    rec = np.empty((len(keep), n, steps))
    spent = {"setup": clock() - t0, "noise": 0.0, "kernel": 0.0}
    for k0 in range(0, steps, Sensors.BLOCK):
        k1 = min(steps, k0 + Sensors.BLOCK)
        t0 = clock()
        noise = v.noise(k0, k1)
        t1 = clock()
        kernel(k0, k1, noise, v.road_velocity, v.plant_step, v.plant_out, v.actuator, v.sensor,
               v.ratio, v.bump_stop, v.kf_out, v.kf_gain, v.kf_step, v.kf_contact, v.law,
               v.feedback, v.smc_rows, v.smc_innov, v.smc_flags, v.smc, x, force, x_kf, innov,
               command, integral, k_hat, kept, rec)
        spent["noise"] += t1 - t0
        spent["kernel"] += clock() - t1
    if timings is not None:
        for name, seconds in spent.items():
            timings[name] = timings.get(name, 0.0) + seconds
    return rec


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


def batch_metrics(scenarios, compiled: bool = True,
                  timings: dict | None = None) -> list[dict[str, float]]:
    """physical_metrics of every run of the batch, as `hil sim` reports them."""
    rec = simulate_batch(scenarios, compiled, timings=timings)
    return [scenario_metrics(_Records(rec[:, i]), s)
            for i, s in enumerate(scenarios)]
