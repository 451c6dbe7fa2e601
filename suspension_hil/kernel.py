"""The per-cycle arithmetic of the plant and the controller, written once and compiled (numba).

Why one module: the real-time nodes (through plant_rt.plant.Plant and
controller_rt.controller.Controller), the lockstep of `hil sim` and the batched campaigns
(sim.batch, `run_batch` below) all step these functions, so no second copy exists to be kept
equal to them (tests/test_kernel.py fails if one appears). Numba's on-disk cache checks only
the file a compiled function lives in, so functions that call one another live together here:
an edit anywhere in the file recompiles all of them, never a stale one.

Layout: a plant and a controller are each two float64 rows, the parameters (written once, by
the objects that design them) and the state (carried from cycle to cycle); the offsets below
name their fields. A batch stacks the same rows, one per vehicle. Each function does its
operations in the order the objects' former Python did, so results are those bits. A node
calls its cycle's function through `bound`: numba's entry for the cycle's argument types.
"""
from __future__ import annotations

import functools
import json
import math
import os
import platform
import sys
from importlib.metadata import version
from pathlib import Path
from typing import Any, Callable, TypeVar, cast

import numpy as np

F = TypeVar("F", bound=Callable[..., Any])
_FUNCTIONS: list[Callable[..., Any]] = []
_WITH_RUNTIME: set[Callable[..., Any]] = set()   # compiled with numba's runtime
_mode = "lazy"          # the first call compiles; or "compiled", or "interpreted"


def compiled(fn: F) -> F:
    """Compiled by numba, cached on disk (no run after the first compiles), releasing the GIL,
    with numpy's float semantics (a division by zero is inf, not an exception), and without
    numba's runtime (NRT): such a function allocates nothing and takes no slice, so no array
    it passes on is reference-counted (two atomic operations a time, some 20 % of the
    batched kernel's time; `compiled_with_runtime` is for those that slice or allocate).

    Lazily: numba (0.4 s to import, as much again to ready its compiler) loads at the first
    call of any such function, which then replaces every one of them in its module by its
    compiled form, so that `hil --help` or reading a scenario never pays for it and compiled
    callers find compiled callees. `interpret()` runs the same source as Python instead.
    A function defined after that choice (a module imported later) follows it at once."""
    _FUNCTIONS.append(fn)
    if _mode != "lazy":
        return fn if _mode == "interpreted" else cast(F, _njit(fn))

    @functools.wraps(fn)
    def first_call(*args: Any) -> Any:
        compile_all()
        return fn.__globals__[fn.__name__](*args)
    return cast(F, first_call)


def compiled_with_runtime(fn: F) -> F:
    """`compiled` with numba's runtime, for a function that allocates an array or takes slices
    (views) of its rows, or calls one that does: the road preview's (written with offsets
    into the row instead of slices, its guard's sums ran 1.3-1.5x slower here) and the
    metrics' filter."""
    _WITH_RUNTIME.add(fn)
    return compiled(fn)


def compile_all() -> None:
    """Put every `compiled` function's numba form in its module's place."""
    global _mode
    if _mode == "compiled":
        return
    for fn in _FUNCTIONS:
        fn.__globals__[fn.__name__] = _njit(fn)
    _mode = "compiled"


def _njit(fn: Callable[..., Any]) -> Any:
    """numba's njit; `_nrt` is its (private, long-standing) switch of the runtime: numba's
    own answer to reference counts in branching code (numba issue #2350)."""
    from numba import njit
    options: dict[str, Any] = {"_nrt": fn in _WITH_RUNTIME}     # not in numba's type stubs
    return njit(cache=True, nogil=True, error_model="numpy", inline="always", **options)(fn)


def bound(fn: F, *example: Any) -> F:
    """`fn` compiled for the types of `example`, as numba's own entry to that compilation
    (`Dispatcher.compile`): a call that skips numba's dispatch, the typing of every argument
    and the search for its overload. In a node's cycle, after the loop's sleep, that code is
    cold: 2-3 us of a 5-8 us call here, 0.16 us warm (docs/benchmarks.md). The caller passes
    arguments of those very types ever after (its own rows and blocks): the entry unboxes
    what it is given, and an array of another dimension is not caught. Interpreted, or with
    numba's JIT disabled (NUMBA_DISABLE_JIT: numba gives the Python function), `fn` as is."""
    if _mode == "lazy":
        compile_all()
    current = globals()[getattr(fn, "py_func", fn).__name__]     # this module's, as it is now
    if _mode == "interpreted" or not hasattr(current, "py_func"):  # no dispatcher to skip
        return cast(F, current)
    from numba import typeof
    signature = tuple(typeof(a) for a in example)       # type: ignore[no-untyped-call]
    return cast(F, current.compile(signature))


COMPILED_FROM = 20_000       # steps from which loading numba pays (20 s at 1 kHz)


def for_run(steps: int) -> None:
    """For a process that makes one run of `steps` steps (`hil sim`): interpreted if it is
    shorter than COMPILED_FROM and numba is not loaded yet, else compiled. Everything else
    (the nodes, campaigns, benchmarks, reports) runs compiled from its first call."""
    if steps < COMPILED_FROM and "numba" not in sys.modules:
        interpret()
    else:
        compile_all()


def interpret() -> bool:
    """Run these very functions as Python where they have not been compiled: for one short run,
    loading numba costs more than the run (`hil sim --duration 10`: some 0.8 s against 0.35 s
    here). The same source, the same operations in the same order on IEEE doubles, so the same
    bits (tests/test_kernel.py); compile_all() later compiles them still. Returns whether they
    are interpreted now."""
    global _mode
    if _mode == "lazy":
        for fn in _FUNCTIONS:
            fn.__globals__[fn.__name__] = fn
        _mode = "interpreted"
    return _mode == "interpreted"


# --- the plant's parameter row -------------------------------------------------------------
P_STEP = 0          # 4 rows of Ad (4) | Bd | Ed | Gd: x+ = Ad x + Bd F + Ed w + Gd g
P_OUT = 28          # 3 rows of C (4) | D: y = C x + D F
P_ACT = 43          # the actuator's lag factor, largest change per cycle, force limit
P_BIAS = 46         # the sensors' bias, full scale and ADC step, three channels each
P_FULL_SCALE = 49
P_LSB = 52
P_CONTACT = 55      # kt / F_static, ct / F_static, F_static, unilateral tyre (1.0) or linear
P_BUMP = 59         # bump stops on (1.0) or off, clearance m, stiffness N/m^2
PLANT_PARAMS = 62
# --- the plant's state row ------------------------------------------------------------------
S_X = 0             # x (4): travel, body velocity, tyre deflection, wheel velocity
S_FORCE = 4         # the actuator's force now
S_SATURATED = 5     # cycles the actuator spent at its force limit
S_CLIPPED = 6       # samples each sensor channel clipped (3)
PLANT_STATE = 9

# --- the controller's parameter row ---------------------------------------------------------
C_OUT = 0           # the filter's 3 rows of C (4) | D
C_GAIN = 15         # its 4 rows of the Kalman gain (3)
C_STEP = 27         # its 4 rows of Ad (4) | Bd
C_ROAD = 47         # Ed (4): the road velocity's way in, where a preview knows it
C_CONTACT = 51      # its tyre: kt / F_static, ct / F_static, F_static, unilateral
C_GD = 55           # Gd (4): the lifted wheel's correction
C_LIMIT = 59        # the command's limit, N
C_LAW = 60          # which law (LAW_KINDS), or PYTHON_LAW for one stepped in Python
C_FEEDBACK = 61     # K (4) of u = -K x; c_sky at [1]
C_SURFACE = 65      # 3 rows (4): alpha1 | dt alpha2 | alpha1 (Ad - I) + dt alpha2
C_INNOVATION = 77   # dt alpha1 L (3): eq 19's measured term
C_SMC = 80          # the sliding law's numbers, SMC_FIELDS in order
SMC_FIELDS = ("inv_a1b", "dt", "phi", "w", "gamma", "k0", "dead_zone", "leakage_per_s",
              "k_max", "bounded", "innovation_term", "anti_windup", "anti_windup_limit")
CONTROLLER_PARAMS = C_SMC + len(SMC_FIELDS)
# --- the controller's state row -------------------------------------------------------------
X_HAT = 0           # the filter's estimate (4)
INNOVATION = 4      # its innovation (3)
AIRBORNE = 7        # its last prediction had the wheel off the road (1.0)
COMMAND = 8         # the command now acting on the plant, N
INTEGRAL = 9        # the sliding law's alpha2 times the integral of x
K_HAT = 10          # its adaptive gain (NaN for laws without)
SIGMA = 11          # its sliding variable (NaN for laws without)
A1X = 12            # alpha1 x of its last step
CONTROLLER_STATE = 13

PYTHON_LAW, PASSIVE, FEEDBACK, SKYHOOK, FAPISMC = -1, 0, 1, 2, 3
LAW_KINDS = {"passive": PASSIVE, "feedback": FEEDBACK, "skyhook": SKYHOOK, "fapismc": FAPISMC}

# What run_batch can record per step, in this order (sim.trace.Trace needs them all)
QUANTITIES = ("y_true0", "y_true1", "y_true2", "x0", "x1", "x2", "x3", "y_meas0", "y_meas1",
              "y_meas2", "x_hat0", "x_hat1", "x_hat2", "x_hat3", "force_cmd", "force", "sigma",
              "k_hat", "tyre_load_ratio")


def plant_rows() -> tuple[np.ndarray, np.ndarray]:
    return np.zeros(PLANT_PARAMS), np.zeros(PLANT_STATE)


def controller_rows() -> tuple[np.ndarray, np.ndarray]:
    state = np.zeros(CONTROLLER_STATE)
    state[K_HAT] = state[SIGMA] = math.nan
    return np.zeros(CONTROLLER_PARAMS), state


def cache_report() -> dict[str, int]:
    """How many of this process's compiled functions numba loaded from its cache and how many
    it compiled (a node that compiles takes seconds more to get ready: its image or folder
    carries no cache for this CPU)."""
    loaded = compiled_now = 0
    for fn in _FUNCTIONS:
        stats = getattr(fn.__globals__[fn.__name__], "stats", None)
        if stats is not None:
            loaded += sum(stats.cache_hits.values())
            compiled_now += sum(stats.cache_misses.values())
    return {"loaded": loaded, "compiled": compiled_now}


def warm_plant() -> dict[str, int]:
    """Call every function a plant calls once, with the argument types it calls them with, on
    scratch rows: numba loads each from its cache (or, the first time on a machine, compiles
    it) now, while a node gets ready, never inside its real-time loop. Gives cache_report()."""
    compile_all()
    p, s, noise = np.ones(PLANT_PARAMS), np.zeros(PLANT_STATE), np.zeros((1, 3))
    plant_cycle(p, s, 0.0, np.zeros(1), 0, noise, 0, np.zeros(0), np.zeros(0))
    actuator_step(p, s, 0.0)                 # an FMU plant's and the native model's
    sensors_measure(p, s, 0.0, 0.0, 0.0, noise, 0)
    load_ratio(p, 0.0, 0.0, 0.0)
    out = np.zeros(7)
    fmu_inputs(p, s, 0.0, 0.0, 0.0, out, 1, -1)
    fmu_sensors(p, s, out, True, 0.0, noise, 0)
    car_outputs(p, s, 0.0)
    car_step(p, s, 0.0, 0.0)
    return cache_report()


def warm_controller() -> dict[str, int]:
    """warm_plant's counterpart for a controller (a built-in law's cycle and a Python law's)."""
    compile_all()
    p, s = np.ones(CONTROLLER_PARAMS), np.zeros(CONTROLLER_STATE)
    controller_cycle(p, s, 0.0, 0.0, 0.0, True)
    kf_update(p, s, 0.0, 0.0, 0.0, 0.0)
    kf_predict(p, s, 0.0, 0.0, False)
    law_step(p, s, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, False)
    smc_advance(p, s, *smc_command(p, s, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), False)
    command_limit(p, 0.0)
    q = preview_row(4, 1, 1, 1)
    q[Q_DT] = q[Q_LOOK] = q[Q_SPAN] = q[Q_TIMEOUT] = 1.0
    q[Q_FIXED] = math.nan
    preview_controller_cycle(p, s, q, 0.0, 0.0, 0.0, True, 0.0, 1.0)
    preview_push(q, 0.0, 1.0)
    preview_valid(q)
    speed_valid(q)
    return cache_report()


def ensure_cached() -> dict[str, int] | None:
    """Have numba's cache hold the kernel for this machine before a rig's nodes start; returns
    the cache_report() of a new process that loaded (the first time: compiled) it, or None if
    a stamp says that was done for this very source.

    Why: a node compiles its kernel while it gets ready (some 18 s for a controller, 4 s for a
    plant on a 2-core host), so with no cache the plant is ready long before its controller
    and stops waiting (link.peer_timeout_s): a first run after setup, or after an edit of this
    file, failed with "the controller never appeared". A new process, because one that has
    compiled these functions already would neither load nor write the cache. The stamp, next
    to numba's cache, names what the cache was built for: this file's size and mtime as numba
    itself checks them, numba's and Python's versions, the CPU. With numba's JIT disabled
    (NUMBA_DISABLE_JIT) the nodes compile nothing, so there is nothing to ready."""
    import subprocess
    if os.environ.get("NUMBA_DISABLE_JIT", "0").strip() not in ("", "0"):
        return None
    try:
        if _stamp_path().read_text() == _cache_stamp():
            return None
    except OSError:
        pass
    r = subprocess.run([sys.executable, "-c", "from suspension_hil import kernel; "
                        "print(kernel.json.dumps(kernel._cache_and_stamp()))"],
                       capture_output=True, text=True, timeout=900)
    if r.returncode != 0:
        raise RuntimeError(f"loading or compiling the kernel failed: {r.stderr.strip()[-2000:]}")
    report: dict[str, int] = json.loads(r.stdout.strip().splitlines()[-1])
    return report


def _cache_and_stamp() -> dict[str, int]:
    """ensure_cached's new process: every node function loaded or compiled, then the stamp."""
    warm_plant()
    report = warm_controller()          # the counts cover every function, the plant's too
    try:
        path = _stamp_path()
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(_cache_stamp())
    except OSError:          # an unwritable cache: numba's falls back, this loads every time
        pass
    return report


def _stamp_path() -> Path:
    folder = os.environ.get("NUMBA_CACHE_DIR")
    return (Path(folder) if folder else Path(__file__).parent / "__pycache__") / "kernel.stamp"


def _cache_stamp() -> str:
    cpu = ""
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next((line.split(":", 1)[1].strip() for line in f
                        if line.startswith("model name")), "")
    except OSError:
        pass
    source = os.stat(__file__)           # the nodes' functions, all of them in this file
    return json.dumps({"source": [__file__, source.st_size, source.st_mtime],
                       "numba": version("numba"), "python": sys.version,
                       "machine": platform.machine(), "cpu": cpu})


class Rows:
    """An object whose numbers are fields of a plant's or a controller's rows. It starts with
    rows of its own; `share` moves its fields into rows it then steps together with other
    objects' (the plant's actuator, car and sensors; the controller's filter and law)."""

    param_row: np.ndarray
    state_row: np.ndarray
    PARAM_FIELDS: tuple[slice, ...] = ()
    STATE_FIELDS: tuple[slice, ...] = ()

    def share(self, params: np.ndarray, state: np.ndarray) -> None:
        for f in self.PARAM_FIELDS:
            params[f] = self.param_row[f]
        for f in self.STATE_FIELDS:
            state[f] = self.state_row[f]
        self.param_row, self.state_row = params, state


# --- the plant ------------------------------------------------------------------------------
# The cores take and give the state as numbers (so that run_batch keeps it in registers); the
# row functions below them load it from a state row, call the core and store it back.
@compiled
def actuator(p: np.ndarray, f: float, command: float) -> tuple[float, bool]:
    """The force the actuator delivers for `command` over one cycle from force `f`: lag,
    rate, then force limit; and whether it is at the limit."""
    target = f + p[P_ACT] * (command - f)
    max_step = p[P_ACT + 1]
    f = f + min(max(target - f, -max_step), max_step)
    limit = p[P_ACT + 2]
    if abs(f) >= limit:
        return math.copysign(limit, f), True
    return float(f), False


@compiled
def bump_stop_force(x0: float, clearance_m: float, stiffness_n_per_m2: float) -> float:
    """The bump stops' force on the body (minus it on the wheel, as the actuator's): none
    within `clearance_m` of travel, then a progressive spring k d^2 against the travel beyond
    it (d = |x0| - clearance), so travel past the limit costs force instead of being only a
    number. It enters the step like the actuator's force, held over the step."""
    d = abs(x0) - clearance_m
    if d <= 0.0:
        return 0.0
    return -stiffness_n_per_m2 * d * d if x0 > 0.0 else stiffness_n_per_m2 * d * d


@compiled
def contact_correction(x2: float, x3: float, w: float, kt_fs: float, ct_fs: float, fs: float,
                       unilateral: bool) -> float:
    """The upward force on the wheel that cancels the linear tyre's pull once its load is gone.

    The linear tyre pushes with F_static + dF, dF = -(kt x3 + ct (x4 - w)); a real one pushes
    with max(0, F_static + dF): when F_static + dF < 0 the wheel is off the road and the model
    adds -(F_static + dF) on the wheel (held over the step, like every input). `kt_fs`, `ct_fs`
    are kt / F_static and ct / F_static; x2, x3 the states x3 and x4 (0-based)."""
    r = -(kt_fs * x2 + ct_fs * (x3 - w))
    return fs * (-1.0 - r) if unilateral and r < -1.0 else 0.0


@compiled
def _applied(p: np.ndarray, x0: float, force: float) -> float:
    """The actuator's force with the bump stops', where the car has them."""
    if p[P_BUMP] > 0.0:
        return force + bump_stop_force(x0, p[P_BUMP + 1], p[P_BUMP + 2])
    return force


@compiled
def outputs(p: np.ndarray, x0: float, x1: float, x2: float, x3: float,
            force: float) -> tuple[float, float, float]:
    """True (body acceleration, suspension deflection, tyre deflection) with `force` applied."""
    fa = _applied(p, x0, force)
    o = P_OUT
    return (p[o] * x0 + p[o + 1] * x1 + p[o + 2] * x2 + p[o + 3] * x3 + p[o + 4] * fa,
            p[o + 5] * x0 + p[o + 6] * x1 + p[o + 7] * x2 + p[o + 8] * x3 + p[o + 9] * fa,
            p[o + 10] * x0 + p[o + 11] * x1 + p[o + 12] * x2 + p[o + 13] * x3 + p[o + 14] * fa)


@compiled
def _step_row(p: np.ndarray, a: int, x0: float, x1: float, x2: float, x3: float, f: float,
              w: float, g: float) -> float:
    """Row a of x+ = Ad x + Bd f + Ed w + Gd g."""
    return float(p[a] * x0 + p[a + 1] * x1 + p[a + 2] * x2 + p[a + 3] * x3 + p[a + 4] * f
                 + p[a + 5] * w + p[a + 6] * g)


@compiled
def next_state(p: np.ndarray, x0: float, x1: float, x2: float, x3: float, force: float,
               w: float) -> tuple[float, float, float, float]:
    """The exact zero-order hold of one step with `force` and the road's mean velocity `w`,
    the lifted wheel's correction and the bump stops' force held over it."""
    fa = _applied(p, x0, force)
    c = P_CONTACT
    g = contact_correction(x2, x3, w, p[c], p[c + 1], p[c + 2], p[c + 3] > 0.0)
    return (_step_row(p, P_STEP, x0, x1, x2, x3, fa, w, g),
            _step_row(p, P_STEP + 7, x0, x1, x2, x3, fa, w, g),
            _step_row(p, P_STEP + 14, x0, x1, x2, x3, fa, w, g),
            _step_row(p, P_STEP + 21, x0, x1, x2, x3, fa, w, g))


@compiled
def load_ratio(p: np.ndarray, x2: float, x3: float, w: float) -> float:
    """The tyre's signed dF / F_static; -1 (no load) for a unilateral tyre off the road."""
    c = P_CONTACT
    r = -(p[c] * x2 + p[c + 1] * (x3 - w))
    if p[c + 3] > 0.0 and r < -1.0:
        r = -1.0
    return float(r)


@compiled
def adc(p: np.ndarray, i: int, y_true: float, noise: float) -> tuple[float, int]:
    """Channel i's reading of `y_true` with its noise: bias, clipping to full scale (flag bit
    i) and rounding to the ADC's step."""
    y = y_true + p[P_BIAS + i] + noise
    fs = p[P_FULL_SCALE + i]
    flag = 0
    if y > fs or y < -fs:
        flag = 1 << i
        y = fs if y > 0 else -fs
    lsb = p[P_LSB + i]
    return float(np.rint(y / lsb) * lsb), flag


@compiled
def plant_core(p: np.ndarray, x0: float, x1: float, x2: float, x3: float, f: float,
               command: float, w: float, n0: float, n1: float, n2: float) -> tuple[
                   tuple[float, float, float], tuple[float, float, float], float, int, float,
                   bool, tuple[float, float, float, float]]:
    """One plant cycle from state x and force f: the newest command through the actuator, the
    sensors (noise n) sampled with that force acting, the step to the next sample. Gives
    (measured, y_true, force, clip flags, tyre load ratio, at the force limit, next x)."""
    f, saturated = actuator(p, f, command)
    y_true = outputs(p, x0, x1, x2, x3, f)
    m0, f0 = adc(p, 0, y_true[0], n0)
    m1, f1 = adc(p, 1, y_true[1], n1)
    m2, f2 = adc(p, 2, y_true[2], n2)
    return ((m0, m1, m2), y_true, f, f0 | f1 | f2, load_ratio(p, x2, x3, w), saturated,
            next_state(p, x0, x1, x2, x3, f, w))


@compiled
def _count_clips(s: np.ndarray, flags: int) -> None:
    for i in range(3):
        if flags & (1 << i):
            s[S_CLIPPED + i] += 1.0


@compiled
def actuator_step(p: np.ndarray, s: np.ndarray, command: float) -> float:
    """`actuator` on a plant's rows (its force and its count of cycles at the limit)."""
    f, saturated = actuator(p, s[S_FORCE], command)
    s[S_FORCE] = f
    if saturated:
        s[S_SATURATED] += 1.0
    return f


@compiled
def car_outputs(p: np.ndarray, s: np.ndarray, force: float) -> tuple[float, float, float]:
    return outputs(p, s[S_X], s[S_X + 1], s[S_X + 2], s[S_X + 3], force)


@compiled
def car_step(p: np.ndarray, s: np.ndarray, force: float, w: float) -> None:
    s[S_X], s[S_X + 1], s[S_X + 2], s[S_X + 3] = next_state(p, s[S_X], s[S_X + 1], s[S_X + 2],
                                                            s[S_X + 3], force, w)


@compiled
def sensors_measure(p: np.ndarray, s: np.ndarray, y0: float, y1: float, y2: float,
                    noise: np.ndarray, j: int) -> tuple[tuple[float, float, float], int]:
    """What the ADCs read of the true outputs with noise row `j` of the block `noise`, and
    the clip flags (bit i: channel i clipped, counted in the rows)."""
    m0, f0 = adc(p, 0, y0, noise[j, 0])
    m1, f1 = adc(p, 1, y1, noise[j, 1])
    m2, f2 = adc(p, 2, y2, noise[j, 2])
    _count_clips(s, f0 | f1 | f2)
    return (m0, m1, m2), f0 | f1 | f2


@compiled
def fmu_inputs(p: np.ndarray, s: np.ndarray, command: float, w: float, height: float,
               vin: np.ndarray, at_w: int, at_h: int) -> float:
    """A vehicle FMU's cycle before its FMI calls: the actuator's force (actuator_step),
    written with the road's input into the FMU's input buffer `vin` (the force first, the
    road velocity at `at_w`, its height at `at_h`; -1 where the FMU takes none)."""
    force = actuator_step(p, s, command)
    vin[0] = force
    if at_w >= 0:
        vin[at_w] = w
    if at_h >= 0:
        vin[at_h] = height
    return force


@compiled
def fmu_sensors(p: np.ndarray, s: np.ndarray, vout: np.ndarray, states: bool, w: float,
                noise: np.ndarray, j: int
                ) -> tuple[tuple[float, float, float], tuple[float, float, float],
                           tuple[float, float, float, float], int, float]:
    """A vehicle FMU's cycle once its outputs are in `vout` (body acceleration, travel, tyre
    deflection, then the four states if `states`): the sensors' reading of them, the outputs,
    the state (NaN without states), the clip flags and the tyre's load ratio."""
    y0, y1, y2 = vout[0], vout[1], vout[2]
    x = (vout[3], vout[4], vout[5], vout[6]) if states else (math.nan, math.nan, math.nan,
                                                            math.nan)
    measured, flags = sensors_measure(p, s, y0, y1, y2, noise, j)
    return measured, (y0, y1, y2), x, flags, load_ratio(p, x[2], x[3], w)


@compiled
def _plant_state(ps: np.ndarray) -> tuple[tuple[float, float, float, float], float]:
    """A plant state row's x and actuator force, as numbers (plant_cycle, the batches)."""
    return (ps[S_X], ps[S_X + 1], ps[S_X + 2], ps[S_X + 3]), ps[S_FORCE]


@compiled
def _store_plant_state(ps: np.ndarray, x: tuple[float, float, float, float], f: float) -> None:
    ps[S_X], ps[S_X + 1], ps[S_X + 2], ps[S_X + 3], ps[S_FORCE] = x[0], x[1], x[2], x[3], f


@compiled
def plant_cycle(p: np.ndarray, s: np.ndarray, command: float, road_velocity: np.ndarray, k: int,
                noise: np.ndarray, j: int, ahead: np.ndarray, speeds: np.ndarray
                ) -> tuple[tuple[float, float, float], tuple[float, float, float],
                           tuple[float, float, float, float], float, int, float, float, float]:
    """plant_core on a plant's rows at cycle `k`: the road's velocity of step k (the last one
    held beyond the run), noise row `j` of the block `noise`, and the preview sensor's and
    the speed sensor's readings of cycle k (NaN where their arrays are empty or end; the
    preview's last is held). Gives (measured, y_true, x before the step, force, clip flags,
    tyre load ratio, preview, speed): plant_rt.plant.PlantSample's fields, so a cycle is this
    one call (its readings taken from Python lists and the tuple extended there cost a
    cycle's Python 2-7 us more after the loop's sleep: docs/benchmarks.md)."""
    last = road_velocity.shape[0] - 1
    x, f = _plant_state(s)
    measured, y_true, f, flags, ratio, saturated, nxt = plant_core(
        p, x[0], x[1], x[2], x[3], f, command, road_velocity[k if k < last else last],
        noise[j, 0], noise[j, 1], noise[j, 2])
    _store_plant_state(s, nxt, f)
    if saturated:
        s[S_SATURATED] += 1.0
    _count_clips(s, flags)
    n = ahead.shape[0]
    reading = ahead[k if k < n else n - 1] if n > 0 else math.nan
    speed = speeds[k] if k < speeds.shape[0] else math.nan
    return measured, y_true, x, f, flags, ratio, reading, speed


# --- the controller -------------------------------------------------------------------------
@compiled
def _dot4(p: np.ndarray, a: int, x0: float, x1: float, x2: float, x3: float) -> float:
    return float(p[a] * x0 + p[a + 1] * x1 + p[a + 2] * x2 + p[a + 3] * x3)


@compiled
def kf_correct(p: np.ndarray, x0: float, x1: float, x2: float, x3: float, y0: float, y1: float,
               y2: float, force: float) -> tuple[tuple[float, float, float, float],
                                                 tuple[float, float, float]]:
    """The filter's correction of x[k|k-1] with y[k], measured while `force` acted: x[k|k]
    and the innovation."""
    o, k = C_OUT, C_GAIN
    e0 = y0 - (_dot4(p, o, x0, x1, x2, x3) + p[o + 4] * force)
    e1 = y1 - (_dot4(p, o + 5, x0, x1, x2, x3) + p[o + 9] * force)
    e2 = y2 - (_dot4(p, o + 10, x0, x1, x2, x3) + p[o + 14] * force)
    return ((x0 + p[k] * e0 + p[k + 1] * e1 + p[k + 2] * e2,
             x1 + p[k + 3] * e0 + p[k + 4] * e1 + p[k + 5] * e2,
             x2 + p[k + 6] * e0 + p[k + 7] * e1 + p[k + 8] * e2,
             x3 + p[k + 9] * e0 + p[k + 10] * e1 + p[k + 11] * e2), (e0, e1, e2))


@compiled
def kf_next(p: np.ndarray, x0: float, x1: float, x2: float, x3: float, force: float,
            road_velocity: float, road_known: bool) -> tuple[tuple[float, float, float, float],
                                                             bool]:
    """x[k+1|k] for `force` held over the step; the road's velocity is zero mean, or
    `road_velocity` where `road_known` (a preview); a tyre that cannot pull lifts the wheel.
    Gives it and whether the wheel is off the road."""
    a = C_STEP
    n0 = _dot4(p, a, x0, x1, x2, x3) + p[a + 4] * force
    n1 = _dot4(p, a + 5, x0, x1, x2, x3) + p[a + 9] * force
    n2 = _dot4(p, a + 10, x0, x1, x2, x3) + p[a + 14] * force
    n3 = _dot4(p, a + 15, x0, x1, x2, x3) + p[a + 19] * force
    if road_known:
        r = C_ROAD
        n0, n1 = n0 + p[r] * road_velocity, n1 + p[r + 1] * road_velocity
        n2, n3 = n2 + p[r + 2] * road_velocity, n3 + p[r + 3] * road_velocity
    c = C_CONTACT
    if p[c + 3] > 0.0:
        g = contact_correction(x2, x3, road_velocity if road_known else 0.0, p[c], p[c + 1],
                               p[c + 2], True)
        if g != 0.0:
            d = C_GD
            return (n0 + p[d] * g, n1 + p[d + 1] * g, n2 + p[d + 2] * g, n3 + p[d + 3] * g), True
    return (n0, n1, n2, n3), False


@compiled
def fuzzy_memberships(sigma: float, phi: float) -> tuple[float, float, float]:
    """Degrees of N, ZE, P for `sigma` (controller_rt.fuzzy)."""
    v = sigma / phi
    return min(1.0, max(0.0, -v)), max(0.0, 1.0 - abs(v)), min(1.0, max(0.0, v))


@compiled
def fuzzy_switching(sigma: float, phi: float, w: float) -> float:
    """Table 1 (N -> +W, ZE -> 0, P -> -W) and eq 28's centroid of the singletons."""
    neg, zero, pos = fuzzy_memberships(sigma, phi)
    return (w * neg + 0.0 * zero - w * pos) / (neg + zero + pos)


@compiled
def smc_core(p: np.ndarray, integral: float, k_hat: float, x0: float, x1: float, x2: float,
             x3: float, e0: float, e1: float, e2: float) -> tuple[float, float, float, float]:
    """The sliding law's command for the estimate x and the filter's innovation e
    (controller_rt.laws.Fapismc): (u, the integral's increment, sigma, alpha1 x)."""
    r = C_SURFACE
    a1x = _dot4(p, r, x0, x1, x2, x3)
    d_integral = _dot4(p, r + 4, x0, x1, x2, x3)
    c = _dot4(p, r + 8, x0, x1, x2, x3)
    sigma = a1x + integral
    if p[C_SMC + 10] > 0.0:
        li = C_INNOVATION
        c += p[li] * e0 + p[li + 1] * e1 + p[li + 2] * e2
    m = C_SMC
    u = p[m] * (-c + p[m + 1] * k_hat * fuzzy_switching(sigma, p[m + 2], p[m + 3]))
    return u, d_integral, sigma, a1x


@compiled
def smc_next(p: np.ndarray, integral: float, k_hat: float, sigma: float, a1x: float, u: float,
             d_integral: float, airborne: bool) -> tuple[float, float]:
    """The integral and k_hat after the command `u`: adapted and integrated, unless
    (anti-windup) `u` is beyond the limit or the wheel is in flight: then the surface is
    anchored anew at the state."""
    m = C_SMC
    limit = p[m + 12]
    if p[m + 11] > 0.0 and (airborne or not -limit <= u <= limit):
        return -a1x, k_hat
    dt, gamma = p[m + 1], p[m + 4]
    if p[m + 9] == 0.0:                       # literal eq 24: it only grows
        k_hat += dt * abs(sigma) / gamma
    else:                                     # dead zone, leakage to k0, cap
        grow = abs(sigma) / gamma if abs(sigma) > p[m + 6] * p[m + 2] else 0.0
        k_hat += dt * (grow - p[m + 7] * (k_hat - p[m + 5]))
        k_hat = min(max(k_hat, 0.0), p[m + 8])
    return integral + d_integral, k_hat


@compiled
def law_core(p: np.ndarray, integral: float, k_hat: float, sigma: float, a1x: float,
             x0: float, x1: float, x2: float, x3: float, e0: float, e1: float, e2: float,
             airborne: bool) -> tuple[float, float, float, float, float]:
    """The built-in law's force for the estimate x at the instant it acts, and the law's
    state after it: (u, integral, k_hat, sigma, alpha1 x)."""
    kind = p[C_LAW]
    k = C_FEEDBACK
    if kind == PASSIVE:
        return 0.0, integral, k_hat, sigma, a1x
    if kind == FEEDBACK:
        return -_dot4(p, k, x0, x1, x2, x3), integral, k_hat, sigma, a1x
    if kind == SKYHOOK:
        return -p[k + 1] * x1, integral, k_hat, sigma, a1x
    u, d_integral, sigma, a1x = smc_core(p, integral, k_hat, x0, x1, x2, x3, e0, e1, e2)
    integral, k_hat = smc_next(p, integral, k_hat, sigma, a1x, u, d_integral, airborne)
    return u, integral, k_hat, sigma, a1x


@compiled
def command_limit(p: np.ndarray, u: float) -> tuple[float, bool]:
    """The command within the limit, and whether the law asked for more (NaN: 0 N)."""
    lim = p[C_LIMIT]
    clamped = not -lim <= u <= lim
    if clamped:
        u = min(max(u, -lim), lim) if math.isfinite(u) else 0.0
    return u, clamped


@compiled
def controller_core(p: np.ndarray, st: tuple[float, ...], y0: float, y1: float, y2: float,
                    measured: bool) -> tuple[float, bool, tuple[float, float, float, float],
                                             tuple[float, ...]]:
    """One control cycle of a built-in law from the state `st` (the state row's fields as
    numbers): the filter's update with y (none if not `measured`), its one-step prediction,
    the law on it, the limit. Gives (command, clamped, x[k|k], the next state)."""
    force = st[COMMAND]
    if measured:
        x, e = kf_correct(p, st[0], st[1], st[2], st[3], y0, y1, y2, force)
    else:
        x, e = (st[0], st[1], st[2], st[3]), (0.0, 0.0, 0.0)
    h, airborne = kf_next(p, x[0], x[1], x[2], x[3], force, 0.0, False)
    u, integral, k_hat, sigma, a1x = law_core(p, st[INTEGRAL], st[K_HAT], st[SIGMA], st[A1X],
                                              h[0], h[1], h[2], h[3], e[0], e[1], e[2],
                                              airborne)
    u, clamped = command_limit(p, u)
    return u, clamped, x, (h[0], h[1], h[2], h[3], e[0], e[1], e[2], 1.0 if airborne else 0.0,
                           u, integral, k_hat, sigma, a1x)


# The same on a controller's rows, for the objects
@compiled
def kf_update(p: np.ndarray, s: np.ndarray, y0: float, y1: float, y2: float,
              force: float) -> None:
    x, e = kf_correct(p, s[X_HAT], s[X_HAT + 1], s[X_HAT + 2], s[X_HAT + 3], y0, y1, y2, force)
    s[X_HAT], s[X_HAT + 1], s[X_HAT + 2], s[X_HAT + 3] = x
    s[INNOVATION], s[INNOVATION + 1], s[INNOVATION + 2] = e


@compiled
def kf_predict(p: np.ndarray, s: np.ndarray, force: float, road_velocity: float,
               road_known: bool) -> None:
    x, airborne = kf_next(p, s[X_HAT], s[X_HAT + 1], s[X_HAT + 2], s[X_HAT + 3], force,
                          road_velocity, road_known)
    s[X_HAT], s[X_HAT + 1], s[X_HAT + 2], s[X_HAT + 3] = x
    s[AIRBORNE] = 1.0 if airborne else 0.0


@compiled
def smc_command(p: np.ndarray, s: np.ndarray, x0: float, x1: float, x2: float, x3: float,
                e0: float, e1: float, e2: float) -> tuple[float, float]:
    """smc_core on a controller's rows (keeps sigma and alpha1 x): (u, d_integral)."""
    u, d_integral, s[SIGMA], s[A1X] = smc_core(p, s[INTEGRAL], s[K_HAT], x0, x1, x2, x3,
                                               e0, e1, e2)
    return u, d_integral


@compiled
def smc_advance(p: np.ndarray, s: np.ndarray, u: float, d_integral: float,
                airborne: bool) -> None:
    s[INTEGRAL], s[K_HAT] = smc_next(p, s[INTEGRAL], s[K_HAT], s[SIGMA], s[A1X], u,
                                     d_integral, airborne)


@compiled
def law_step(p: np.ndarray, s: np.ndarray, x0: float, x1: float, x2: float, x3: float,
             e0: float, e1: float, e2: float, airborne: bool) -> float:
    u, s[INTEGRAL], s[K_HAT], s[SIGMA], s[A1X] = law_core(
        p, s[INTEGRAL], s[K_HAT], s[SIGMA], s[A1X], x0, x1, x2, x3, e0, e1, e2, airborne)
    return float(u)


@compiled
def _state(s: np.ndarray) -> tuple[float, ...]:
    return (s[0], s[1], s[2], s[3], s[4], s[5], s[6], s[7], s[8], s[9], s[10], s[11], s[12])


@compiled
def _store(s: np.ndarray, st: tuple[float, ...]) -> None:
    for i in range(CONTROLLER_STATE):
        s[i] = st[i]


@compiled
def controller_cycle(p: np.ndarray, s: np.ndarray, y0: float, y1: float, y2: float,
                     measured: bool) -> tuple[float, bool, tuple[float, float, float, float],
                                              float, float]:
    """controller_core on a controller's rows. Gives (command, clamped, x[k|k], sigma,
    k_hat): controller_rt.controller.ControlStep."""
    u, clamped, x_post, st = controller_core(p, _state(s), y0, y1, y2, measured)
    _store(s, st)
    return u, clamped, x_post, st[SIGMA], st[K_HAT]


# --- the road preview (controller_rt.preview, controller_rt.tyre_guard) ----------------------
# A preview law's numbers are one float64 row of their own, its length set by the buffer and
# the guard: the header below, then the buffer's three rings (heights, where on the road each
# is, each segment's slope), the preview gains Kw, the rings of the heights the wheel meets and
# of their velocities, and the guard's rows. A ring of twice its length (each value written
# twice) is read as one contiguous slice from any start.
Q_DT, Q_S, Q_M, Q_LOOK, Q_SIZE, Q_SPAN, Q_FIXED, Q_TIMEOUT = 0, 1, 2, 3, 4, 5, 6, 7
Q_X, Q_SPEED, Q_SPEED_AGE, Q_STARTED, Q_AGE, Q_POS, Q_LAST, Q_LAST_REAL_AT, Q_LOSSES = range(8, 17)
Q_GUARD, Q_G_LIMIT, Q_G_GAIN, Q_G_MAX_STEP, Q_G_STEPS, Q_G_ROWS, Q_G_FORCE, Q_G_ACTIVE = \
    range(17, 25)
# the velocities' rings: whether they hold the road at Q_MET_X (at Q_MET_STEP apart, Q_MET_N
# heights), the x before it when they were shifted there (Q_SHIFTED), their common start
# counter, and where the current velocities begin; the x of the guard's kept sums; the speed
# the horizon was last worked out for, and that horizon
Q_MET_OK, Q_MET_X, Q_MET_PREV, Q_MET_STEP, Q_MET_N, Q_RING, Q_W_AT, Q_SHIFTED, Q_G_X, \
    Q_G_ON_ROAD, Q_M_SPEED, Q_M_NOW = range(25, 37)
Q_H, Q_P, Q_KW, Q_W, Q_GC, Q_GB, Q_GR, Q_GE, Q_SL, Q_MET, Q_GY = range(37, 48)  # array starts
PREVIEW_HEADER = 48


def preview_row(size: int, M: int, rows: int, steps: int, s: int = 0) -> np.ndarray:
    """A zero preview row for rings of `size` samples, `M` gains, centred differences over
    2s + 1 steps and a guard of `rows` predictions `steps` ahead. The slopes are written as
    the samples come, so the interpolation divides nothing; the heights the wheel meets and
    their velocities are rings of their own, so that at a steady speed a cycle shifts them and
    computes two of each; a cycle allocates nothing."""
    starts = np.cumsum([PREVIEW_HEADER, 2 * size, 2 * size, M, 2 * (M + 1), 4 * rows, rows,
                        steps, rows * steps, 2 * size, 2 * (M + 2 + 2 * s)])
    q = np.zeros(int(starts[-1]) + rows)
    q[Q_H:Q_GY + 1] = starts
    q[Q_SIZE], q[Q_M], q[Q_G_ROWS], q[Q_G_STEPS] = size, M, rows, steps
    q[Q_W_AT], q[Q_M_SPEED] = starts[Q_W - Q_H], math.nan
    return q


@compiled
def speed_valid(q: np.ndarray) -> bool:
    return bool(q[Q_SPEED_AGE] <= q[Q_TIMEOUT] and q[Q_SPEED] > 0.0)


@compiled
def preview_reset(q: np.ndarray) -> None:
    q[Q_STARTED], q[Q_AGE], q[Q_POS], q[Q_LAST], q[Q_LAST_REAL_AT] = 0.0, math.inf, 0.0, 0.0, \
        -math.inf
    q[Q_MET_OK] = 0.0


@compiled_with_runtime
def preview_push(q: np.ndarray, height: float, speed_kmh: float) -> None:
    """One cycle of the buffer (controller_rt.preview.PreviewBuffer.push): the newest speed
    reading (NaN: none this cycle) and preview height (NaN: none; the last one is held),
    placed on the road by the distance driven."""
    if math.isnan(q[Q_FIXED]):
        if speed_kmh == speed_kmh:
            q[Q_SPEED], q[Q_SPEED_AGE] = speed_kmh / 3.6, 0.0
        else:
            q[Q_SPEED_AGE] += 1.0
    if not speed_valid(q):
        if q[Q_STARTED] > 0.0:
            q[Q_LOSSES] += 1.0
            preview_reset(q)
        return
    if math.isnan(height):
        if q[Q_STARTED] == 0.0:
            q[Q_AGE] += 1.0
            return
        height = q[Q_LAST]
        q[Q_AGE] += 1.0
    else:
        q[Q_LAST], q[Q_AGE] = height, 0.0
    v_dt = q[Q_SPEED] * q[Q_DT]
    size = int(q[Q_SIZE])
    h, at, sl = int(q[Q_H]), int(q[Q_P]), int(q[Q_SL])
    if q[Q_STARTED] == 0.0:                    # the road so far: flat at the first height
        q[Q_STARTED], q[Q_MET_OK] = 1.0, 0.0
        for i in range(size):
            where = q[Q_X] + q[Q_LOOK] - (size - 1 - i) * v_dt
            q[at + i] = q[at + size + i] = where
        q[h:h + 2 * size] = height
        q[sl:sl + 2 * size] = 0.0
        q[Q_POS] = 0.0
    else:
        q[Q_X] = q[Q_X] + v_dt
        pos = int(q[Q_POS])
        q[h + pos] = q[h + pos + size] = height
        q[at + pos] = q[at + pos + size] = q[Q_X] + q[Q_LOOK]
        before = pos - 1 if pos > 0 else size - 1  # the segment that ends at the new sample
        q[sl + before] = q[sl + before + size] = \
            (height - q[h + before]) / (q[at + pos] - q[at + before])
        q[Q_POS] = pos + 1 if pos + 1 < size else 0
    if q[Q_AGE] == 0.0:
        q[Q_LAST_REAL_AT] = q[Q_X] + q[Q_LOOK]


@compiled
def preview_horizon(q: np.ndarray) -> int:
    """M(v) at the buffer's speed, at most the design's M (PreviewLawConfig.horizon_at);
    kept with the speed it is for (two divisions and a floor, asked for thrice a cycle)."""
    speed = q[Q_SPEED]
    if speed == q[Q_M_SPEED]:
        return int(q[Q_M_NOW])
    if speed <= 0.0:
        return 0
    ahead = math.floor(q[Q_LOOK] / (speed * 3.6 / 3.6) / q[Q_DT] + 1e-9)
    q[Q_M_SPEED], q[Q_M_NOW] = speed, min(int(q[Q_M]), int(ahead) - 1 - int(q[Q_S]))
    return int(q[Q_M_NOW])


@compiled
def preview_valid(q: np.ndarray) -> bool:
    """Real samples still ahead of the wheel, a valid speed, and the road under the wheel
    still in the buffer."""
    if q[Q_STARTED] == 0.0 or not q[Q_LAST_REAL_AT] > q[Q_X] or preview_horizon(q) < 1:
        return False
    return bool(q[int(q[Q_P]) + int(q[Q_POS])] <= q[Q_X] - q[Q_S] * q[Q_SPEED] * q[Q_DT])


@compiled
def _ring_put(q: np.ndarray, base: int, length: int, start: int, i: int, value: float) -> None:
    """Element i of a doubled ring's window that begins at `start`, in both its places."""
    t = (start + i) % length
    q[base + t] = q[base + t + length] = value


@compiled_with_runtime
def preview_velocities(q: np.ndarray) -> int:
    """w[k..k+M(v)] from q[Q_W_AT] on (centred differences over 2s + 1 steps of the heights
    the wheel meets at its coming steps); gives how many (1, a zero, without them).

    At the speed of the last cycle, one step on, the heights the wheel meets are the last
    cycle's moved by one (both rings shift), and only the farthest two can have changed: the
    newest sample's segment. Otherwise (a new speed or horizon, a restart) every height is
    interpolated again, and called twice at one x it gives what it gave."""
    M = preview_horizon(q)
    if q[Q_STARTED] == 0.0 or M < 1:
        q[Q_W_AT] = q[Q_W]
        q[int(q[Q_W])], q[Q_MET_OK], q[Q_SHIFTED] = 0.0, 0.0, 0.0
        return 1
    s, size, pos = int(q[Q_S]), int(q[Q_SIZE]), int(q[Q_POS])
    h, at, sl = int(q[Q_H]) + pos, int(q[Q_P]) + pos, int(q[Q_SL]) + pos
    step, x, span = q[Q_SPEED] * q[Q_DT], q[Q_X], q[Q_SPAN]
    positions, heights, slopes = q[at:at + size], q[h:h + size], q[sl:sl + size]
    n = M + 2 + 2 * s
    m_len, w_len = int(q[Q_M]) + 2 + 2 * s, int(q[Q_M]) + 1
    met_base, w_base = int(q[Q_MET]), int(q[Q_W])
    if q[Q_MET_OK] > 0.0 and q[Q_MET_STEP] == step and q[Q_MET_N] == n:
        if q[Q_MET_X] == x:
            return M + 1
        if q[Q_MET_X] + step == x:             # one step on: shift, and the far end anew
            ring = int(q[Q_RING]) + 1
            r_m, r_w = ring % m_len, ring % w_len
            for m in range(n - 2, n):
                _ring_put(q, met_base, m_len, r_m, m,
                          _met_at(positions, heights, slopes, x + step * (m - s)))
            met = q[met_base + r_m:met_base + r_m + n]
            for i in range(M - 1, M + 1):
                _ring_put(q, w_base, w_len, r_w, i, (met[i + 2 * s + 1] - met[i]) / span)
            q[Q_RING], q[Q_W_AT] = ring, w_base + r_w
            q[Q_MET_PREV], q[Q_MET_X], q[Q_SHIFTED] = q[Q_MET_X], x, 1.0
            return M + 1
    met = q[met_base:met_base + n]             # all anew, the rings from their start
    first, last = positions[0], positions[size - 1]
    j = _segment(positions, x - step * s)
    for m in range(n):
        where = x + step * (m - s)
        if not where > first:
            met[m] = heights[0]
        elif not where < last:
            met[m] = heights[size - 1]
        else:
            while positions[j + 1] <= where:
                j += 1
            met[m] = slopes[j] * (where - positions[j]) + heights[j]
            if met[m] != met[m]:
                met[m] = _from_the_right(positions, heights, slopes, j, where)
    q[met_base + m_len:met_base + m_len + n] = met
    for i in range(M + 1):                     # their centred differences
        q[w_base + i] = q[w_base + w_len + i] = (met[i + 2 * s + 1] - met[i]) / span
    q[Q_RING], q[Q_W_AT] = 0.0, w_base
    q[Q_MET_OK], q[Q_MET_X], q[Q_MET_STEP], q[Q_MET_N], q[Q_SHIFTED] = 1.0, x, step, n, 0.0
    return M + 1


@compiled
def _met_at(positions: np.ndarray, heights: np.ndarray, slopes: np.ndarray,
            where: float) -> float:
    """np.interp(where, positions, heights) on the ring's slice."""
    size = len(positions)
    if not where > positions[0]:
        return float(heights[0])
    if not where < positions[size - 1]:
        return float(heights[size - 1])
    j = _segment(positions, where)
    value = slopes[j] * (where - positions[j]) + heights[j]
    return value if value == value else _from_the_right(positions, heights, slopes, j, where)


@compiled
def _from_the_right(positions: np.ndarray, heights: np.ndarray, slopes: np.ndarray, j: int,
                    where: float) -> float:
    """np.interp's value where the slope is not finite: from the segment's right end."""
    value = slopes[j] * (where - positions[j + 1]) + heights[j + 1]
    if value != value and heights[j] == heights[j + 1]:
        value = heights[j]
    return float(value)


@compiled
def _segment(positions: np.ndarray, where: float) -> int:
    """The last j with positions[j] <= where (0 before the first), by bisection."""
    lo, hi = 0, len(positions) - 1
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if positions[mid] <= where:
            lo = mid
        else:
            hi = mid
    return lo


@compiled_with_runtime
def guard_correction(q: np.ndarray, x0: float, x1: float, x2: float, x3: float, u: float,
                     w: np.ndarray, n_w: int, shifted: bool, w_before: float) -> float:
    """The tyre guard's force to add to `u` for the estimate x and the previewed velocities
    w[:n_w] (controller_rt.tyre_guard.TyreGuard.correction), ramped from its last one.

    Row j's road part is the convolution sum_i r_e[j-1-i] w[i] (plus the tyre damper's own
    term): `shifted` (w is the last call's w moved on by one, w_before its first) gives each
    row's from the next row's of the last call less r_e[j] w_before, and only the farthest
    row is summed anew."""
    rows, steps = int(q[Q_G_ROWS]), int(q[Q_G_STEPS])
    gc, gb, gr, ge = int(q[Q_GC]), int(q[Q_GB]), int(q[Q_GR]), int(q[Q_GE])
    first, n = steps - rows + 1, min(n_w, steps)
    conv = q[int(q[Q_GY]):int(q[Q_GY]) + rows]  # each row's convolution, kept
    if shifted and n == steps:
        for r in range(rows - 1):
            conv[r] = conv[r + 1] - q[gr + first + r] * w_before
        s0 = s1 = s2 = s3 = 0.0
        quads = steps - steps % 4
        for i in range(0, quads, 4):
            s0 += q[gr + steps - 1 - i] * w[i]
            s1 += q[gr + steps - 2 - i] * w[i + 1]
            s2 += q[gr + steps - 3 - i] * w[i + 2]
            s3 += q[gr + steps - 4 - i] * w[i + 3]
        for i in range(quads, steps):
            s0 += q[gr + steps - 1 - i] * w[i]
        conv[rows - 1] = (s0 + s1) + (s2 + s3)
    else:
        conv[:] = 0.0
        for i in range(n):      # every row's sum side by side, by e stored step-major
            wi, e = w[i], q[ge + rows * i:ge + rows * (i + 1)]
            for r in range(rows):
                conv[r] += e[r] * wi
    # (limit - c.x - b u - road) / b, with c / b and 1 / b kept: no division a cycle
    most = -math.inf
    for r in range(rows):
        j = first + r
        road = conv[r] + q[Q_G_ON_ROAD] * w[j - 1] if j <= n else conv[r]
        most = max(most, (q[Q_G_LIMIT] - road) * q[gb + r] - _dot4(q, gc + 4 * r, x0, x1, x2,
                                                                     x3))
    need = most - u
    if need > 0.0:
        q[Q_G_ACTIVE] += 1.0
    return guard_ramp(q, q[Q_G_GAIN] * need if need > 0.0 else 0.0)


@compiled
def guard_ramp(q: np.ndarray, target: float) -> float:
    """The guard's correction moved toward `target` at no more than its rate."""
    last, step = q[Q_G_FORCE], q[Q_G_MAX_STEP]
    q[Q_G_FORCE] = min(max(target, last - step), last + step)
    return float(q[Q_G_FORCE])


@compiled
def weighted_velocity(q: np.ndarray, weights: np.ndarray, n_w: int) -> float:
    """weights . w[k+1..k+M(v)] of the n_w velocities from q[Q_W_AT] on, in four interleaved
    partial sums (one running sum waits on each addition: four times slower)."""
    w, n = int(q[Q_W_AT]) + 1, min(n_w - 1, len(weights))
    s0 = s1 = s2 = s3 = 0.0
    quads = n - n % 4
    for j in range(0, quads, 4):
        s0 += weights[j] * q[w + j]
        s1 += weights[j + 1] * q[w + j + 1]
        s2 += weights[j + 2] * q[w + j + 2]
        s3 += weights[j + 3] * q[w + j + 3]
    for j in range(quads, n):
        s0 += weights[j] * q[w + j]
    return (s0 + s1) + (s2 + s3)


@compiled_with_runtime
def feed_forward(q: np.ndarray, n_w: int, x0: float, x1: float, x2: float, x3: float,
                 u: float) -> tuple[bool, float]:
    """-Kw . w over the horizon at this speed plus the guard's correction of u + that, given
    the velocities w[k..] (n_w of them, from q[Q_W_AT]); (False, 0) while the preview is not
    valid and the guard's last correction has ramped out (controller_rt.preview)."""
    guarded = q[Q_GUARD] > 0.0
    if not preview_valid(q):
        if not guarded or q[Q_G_FORCE] == 0.0:
            return False, 0.0
        return True, guard_ramp(q, 0.0)
    kw, w = int(q[Q_KW]), int(q[Q_W_AT])
    ff = -weighted_velocity(q, q[kw:kw + int(q[Q_M])], n_w)
    if guarded:
        # the guard's sums of the last cycle move on with the velocities, where they reach
        # no further than the two the shift computed anew
        shifted = q[Q_SHIFTED] > 0.0 and q[Q_G_X] == q[Q_MET_PREV] and \
            n_w - 1 >= q[Q_G_STEPS] + 2
        ff += guard_correction(q, x0, x1, x2, x3, u + ff, q[w + 1:w + n_w], n_w - 1, shifted,
                               q[w])
        q[Q_G_X] = q[Q_MET_X]
    return True, ff


@compiled_with_runtime
def preview_controller_core(p: np.ndarray, st: tuple[float, ...], q: np.ndarray, y0: float,
                            y1: float, y2: float, measured: bool, height: float,
                            speed_kmh: float) -> tuple[float, bool,
                                                       tuple[float, float, float, float],
                                                       tuple[float, ...]]:
    """controller_core for a preview law (lqr-preview: the feedback law; fapismc-preview: the
    sliding law) with the road ahead: the buffer pushed, the filter predicting with the
    previewed road where valid, the law plus its feed-forward."""
    force = st[COMMAND]
    if measured:
        x, e = kf_correct(p, st[0], st[1], st[2], st[3], y0, y1, y2, force)
    else:
        x, e = (st[0], st[1], st[2], st[3]), (0.0, 0.0, 0.0)
    preview_push(q, height, speed_kmh)
    n_w = preview_velocities(q)
    valid = preview_valid(q)
    h, airborne = kf_next(p, x[0], x[1], x[2], x[3], force, q[int(q[Q_W_AT])] if valid else 0.0,
                          valid)
    integral, k_hat, sigma, a1x = st[INTEGRAL], st[K_HAT], st[SIGMA], st[A1X]
    if p[C_LAW] == FAPISMC:
        u, d_integral, sigma, a1x = smc_core(p, integral, k_hat, h[0], h[1], h[2], h[3],
                                             e[0], e[1], e[2])
        has_ff, ff = feed_forward(q, n_w, h[0], h[1], h[2], h[3], u)
        integral, k_hat = smc_next(p, integral, k_hat, sigma, a1x, u + ff if has_ff else u,
                                   d_integral, airborne)
        if has_ff:
            integral -= 1.0 / p[C_SMC] * ff
    else:
        u = -_dot4(p, C_FEEDBACK, h[0], h[1], h[2], h[3])
        has_ff, ff = feed_forward(q, n_w, h[0], h[1], h[2], h[3], u)
    if has_ff:
        u = u + ff
    u, clamped = command_limit(p, u)
    return u, clamped, x, (h[0], h[1], h[2], h[3], e[0], e[1], e[2], 1.0 if airborne else 0.0,
                           u, integral, k_hat, sigma, a1x)


@compiled_with_runtime
def preview_controller_cycle(p: np.ndarray, s: np.ndarray, q: np.ndarray, y0: float,
                             y1: float, y2: float, measured: bool, height: float,
                             speed_kmh: float) -> tuple[float, bool,
                                                        tuple[float, float, float, float],
                                                        float, float]:
    """preview_controller_core on a controller's rows and its preview row."""
    u, clamped, x_post, st = preview_controller_core(p, _state(s), q, y0, y1, y2, measured,
                                                     height, speed_kmh)
    _store(s, st)
    return u, clamped, x_post, st[SIGMA], st[K_HAT]


# --- many vehicles --------------------------------------------------------------------------
# run_batch and run_preview_batch step k0..k1 of every vehicle (row i of each array), the
# lockstep of sim.lockstep: the plant's cycle, then the controller's on what it measured,
# their states carried as numbers and stored back in the rows for the next call;
# QUANTITIES[kept[j]] of each step goes to rec[i, j]; the plant's counters of clipped samples
# and cycles at the limit are not kept. The records are vehicle-major so that a range of
# vehicles is one block: sim.batch steps ranges on threads, these functions releasing the
# GIL. Two functions, as a preview law's needs numba's runtime (compiled_with_runtime) and the
# others' runs a fifth faster without it.
@compiled
def _plant_at(pp: np.ndarray, x: tuple[float, float, float, float], f: float, command: float,
              road_velocity: np.ndarray, noise: np.ndarray, i: int, k: int,
              k0: int) -> tuple[tuple[float, float, float], tuple[float, float, float], float,
                                int, float, bool, tuple[float, float, float, float]]:
    """plant_core of vehicle i at step k (noise row k - k0 of the block)."""
    n = k - k0
    return plant_core(pp, x[0], x[1], x[2], x[3], f, command, road_velocity[i, k],
                      noise[i, n, 0], noise[i, n, 1], noise[i, n, 2])


@compiled
def _keep(rec: np.ndarray, i: int, k: int, kept: np.ndarray, y_true: tuple[float, float, float],
          x: tuple[float, float, float, float], measured: tuple[float, float, float],
          x_post: tuple[float, float, float, float], u: float, f: float,
          st: tuple[float, ...], ratio: float) -> None:
    """Step k's QUANTITIES[kept[j]] in rec[i, j, k]."""
    now = (y_true[0], y_true[1], y_true[2], x[0], x[1], x[2], x[3], measured[0], measured[1],
           measured[2], x_post[0], x_post[1], x_post[2], x_post[3], u, f, st[SIGMA], st[K_HAT],
           ratio)
    for j in range(len(kept)):
        rec[i, j, k] = now[kept[j]]


@compiled
def run_batch(k0: int, k1: int, noise: np.ndarray, road_velocity: np.ndarray,
              plant_p: np.ndarray, plant_s: np.ndarray, ctrl_p: np.ndarray, ctrl_s: np.ndarray,
              kept: np.ndarray, rec: np.ndarray) -> None:
    """The lockstep of vehicles whose laws are built-in and no preview laws (above)."""
    for i in range(plant_p.shape[0]):
        pp, cp = plant_p[i], ctrl_p[i]
        (x, f), st = _plant_state(plant_s[i]), _state(ctrl_s[i])
        for k in range(k0, k1):
            measured, y_true, f, _flags, ratio, _sat, nxt = _plant_at(
                pp, x, f, st[COMMAND], road_velocity, noise, i, k, k0)
            u, _clamped, x_post, st = controller_core(cp, st, measured[0], measured[1],
                                                      measured[2], True)
            _keep(rec, i, k, kept, y_true, x, measured, x_post, u, f, st, ratio)
            x = nxt
        _store_plant_state(plant_s[i], x, f)
        _store(ctrl_s[i], st)


@compiled_with_runtime
def run_preview_batch(k0: int, k1: int, noise: np.ndarray, road_velocity: np.ndarray,
                      plant_p: np.ndarray, plant_s: np.ndarray, ctrl_p: np.ndarray,
                      ctrl_s: np.ndarray, preview_q: np.ndarray, ahead: np.ndarray,
                      speeds: np.ndarray, kept: np.ndarray, rec: np.ndarray) -> None:
    """The lockstep of vehicles whose laws are preview laws (above), fed the preview sensor's
    `ahead` heights and the `speeds` readings (NaN: none) of each step."""
    for i in range(plant_p.shape[0]):
        pp, cp, q = plant_p[i], ctrl_p[i], preview_q[i]
        (x, f), st = _plant_state(plant_s[i]), _state(ctrl_s[i])
        for k in range(k0, k1):
            measured, y_true, f, _flags, ratio, _sat, nxt = _plant_at(
                pp, x, f, st[COMMAND], road_velocity, noise, i, k, k0)
            u, _clamped, x_post, st = preview_controller_core(
                cp, st, q, measured[0], measured[1], measured[2], True, ahead[i, k], speeds[i, k])
            _keep(rec, i, k, kept, y_true, x, measured, x_post, u, f, st, ratio)
            x = nxt
        _store_plant_state(plant_s[i], x, f)
        _store(ctrl_s[i], st)
