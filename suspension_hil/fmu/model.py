"""An FMU stepped in real time with FMPy's low-level API: loaded and checked once, instantiated
once, then per cycle one set of the inputs, one step and one get of the outputs, by value
references resolved before the loop into ctypes arrays (no list is made per cycle).

Supported: FMI 2.0 and 3.0; co-simulation, and model exchange through FMPy's fixed-step solver
(`fmpy.simulation.ForwardEuler`, `substeps` Euler steps per cycle, events handled at the
solver's step ends); scalar variables of the numeric types (FMI 2: Real, Integer, Enumeration,
Boolean; FMI 3: Float64/32, Int8-64, UInt8-64, Enumeration, Boolean). The node sees every
variable as a float (`values_in`, `values_out`); an integer input is rounded and clamped to its
type, a Boolean is `value != 0`. Not supported, and refused by name before any loop: String,
Binary and Clock variables among those used, arrays, FMI 1.0. Every fault of the file (not a
zip, no binary for this platform, a model description that does not parse, a failed
instantiation) is a `ConfigError` before any loop; a step that fails mid-run raises
`FmuStepError`, which the plant turns into its fail-safe and an early, named stop.
"""
from __future__ import annotations

import ctypes
import hashlib
import time
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from suspension_hil.config import ConfigError, regular_file

INTERFACES = ("auto", "co-simulation", "model-exchange")
C = ctypes
# variable type -> (ctypes type, the FMI get/set function's type name)
FMI2_TYPES = {"Real": (C.c_double, "Real"), "Integer": (C.c_int32, "Integer"),
              "Enumeration": (C.c_int32, "Integer"), "Boolean": (C.c_int32, "Boolean")}
FMI3_TYPES = {"Float64": (C.c_double, "Float64"), "Float32": (C.c_float, "Float32"),
              "Int8": (C.c_int8, "Int8"), "UInt8": (C.c_uint8, "UInt8"),
              "Int16": (C.c_int16, "Int16"), "UInt16": (C.c_uint16, "UInt16"),
              "Int32": (C.c_int32, "Int32"), "UInt32": (C.c_uint32, "UInt32"),
              "Int64": (C.c_int64, "Int64"), "UInt64": (C.c_uint64, "UInt64"),
              "Enumeration": (C.c_int64, "Int64"), "Boolean": (C.c_bool, "Boolean")}
REAL_TYPES = ("Real", "Float64", "Float32")


class FmuStepError(RuntimeError):
    """The FMU's step (or a get/set around it) failed mid-run; the message says when and why."""


STATUS = ("OK", "Warning", "Discard", "Error", "Fatal", "Pending")   # fmi2Status, fmi3Status


class _Bare(NamedTuple):
    """An FMI function for the calls of every cycle: its PyDLL binding (the GIL kept, as
    `_keep_the_gil` says) with no argtypes, so that it converts nothing per call (0.37 µs a
    call here against 0.86 µs, and FMPy's own two Python frames gone), and FMPy's argtypes to
    make its arguments with, once (`arg`). The caller checks the status it returns."""
    fn: Any
    name: str
    argtypes: Any

    def arg(self, position: int, value: Any) -> Any:
        return self.argtypes[position](value)


def _bare(fmu, name: str) -> _Bare | None:
    """FMI function `name` bare; None with an FMPy that keeps no `_functions` (its methods,
    which check the status themselves, are called then)."""
    functions, dll = getattr(fmu, "_functions", None), getattr(fmu, "dll", None)
    typed = functions.get(name) if functions else None
    if typed is None or dll is None:
        return None
    fn = _held(dll)[name]
    fn.restype = typed.restype
    return _Bare(fn, name, typed.argtypes)


def _held(dll) -> ctypes.PyDLL:
    """The FMU's shared library again, through ctypes.PyDLL (calls keep the GIL)."""
    return ctypes.PyDLL(dll._name, handle=dll._handle)


def failed(name: str, status: int) -> RuntimeError:
    return RuntimeError(f"{name} returned {STATUS[status] if status < len(STATUS) else status}")


@dataclass(frozen=True)
class FmuInfo:
    """What the run folder records of an FMU, so that a run repeats."""
    path: str
    sha256: str
    fmi_version: str
    interface: str                   # co-simulation | model-exchange
    solver: str                      # "" (the FMU's own) | "ForwardEuler x N per cycle"
    model_name: str
    model_identifier: str
    token: str
    start: dict                      # every parameter's start value as set, by name
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    types: dict                      # type of each input and output, by name

    def to_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.__dict__.items()}


def _fail(field: str, path, why: str) -> ConfigError:
    return ConfigError(field, str(path), why)


def type_range(md, variable) -> tuple[float, float] | None:
    """The values an integer or Boolean variable can take: (min, max) from its declared
    min/max where it has them, else its type's; None for a floating-point one."""
    if variable.type == "Boolean":
        return (0.0, 1.0)
    if variable.type in REAL_TYPES:
        return None
    ctype = (FMI2_TYPES if md.fmiVersion == "2.0" else FMI3_TYPES)[variable.type][0]
    bits = 8 * ctypes.sizeof(ctype)
    signed = ctype(-1).value < 0
    lo, hi = (-(2 ** (bits - 1)), 2 ** (bits - 1) - 1) if signed else (0, 2 ** bits - 1)
    declared_type = getattr(variable, "declaredType", None)
    vmin = variable.min if variable.min is not None else getattr(declared_type, "min", None)
    vmax = variable.max if variable.max is not None else getattr(declared_type, "max", None)
    if variable.type == "Enumeration" and declared_type is not None and declared_type.items:
        values = [int(item.value) for item in declared_type.items]
        lo, hi = min(values), max(values)
    return (float(max(lo, int(float(vmin)))) if vmin is not None else float(lo),
            float(min(hi, int(float(vmax)))) if vmax is not None else float(hi))


def chosen_interface(md, interface: str = "auto") -> str:
    if interface == "auto":
        return "co-simulation" if md.coSimulation is not None else "model-exchange"
    return interface


def describe(path: str | Path, field: str = "plant.fmu", interface: str = "auto"):
    """The FMU's model description, checked for what this rig can run; ConfigError if not."""
    import fmpy
    from fmpy.model_description import read_model_description
    if interface not in INTERFACES:
        raise _fail(f"{field}_interface", interface, f"one of {', '.join(INTERFACES)}")
    path = regular_file(path, field)
    if not zipfile.is_zipfile(path):
        raise _fail(field, path, "is not an FMU: not a zip archive")
    try:
        md = read_model_description(str(path), validate=True)
    except Exception as err:            # FMPy raises its own, lxml's and zipfile's kinds
        raise _fail(field, path, f"its modelDescription.xml does not parse or validate: "
                                 f"{str(err).strip()[:500]}") from None
    if md.fmiVersion not in ("2.0", "3.0"):
        raise _fail(field, path, f"is FMI {md.fmiVersion}; FMI 2.0 and 3.0 are supported")
    kind = chosen_interface(md, interface)
    component = md.coSimulation if kind == "co-simulation" else md.modelExchange
    if component is None:
        have = [n for n, c in (("co-simulation", md.coSimulation),
                               ("model-exchange", md.modelExchange)) if c is not None]
        raise _fail(field, path, f"has no {kind} interface (it has: {', '.join(have) or 'none'})")
    platform = fmpy.platform if md.fmiVersion == "2.0" else fmpy.platform_tuple
    identifier = component.modelIdentifier
    with zipfile.ZipFile(path) as z:
        names = z.namelist()
    have = sorted({n.split("/")[1] for n in names if n.startswith("binaries/") and n.count("/") > 1})
    if f"binaries/{platform}/{identifier}{fmpy.sharedLibraryExtension}" not in names:
        raise _fail(field, path, f"has no binary for this platform ({platform}); it has: "
                                 f"{', '.join(have) or 'none'}")
    arrays = [v.name for v in md.modelVariables if getattr(v, "dimensions", None)]
    if arrays:
        raise _fail(field, path, f"array variables are not supported: {', '.join(arrays[:8])}")
    return md


class _Typed:
    """The variables of one type among the inputs or outputs: their positions in the node's
    float arrays, their value references, a buffer of their C type and its FMI function."""

    def __init__(self, fmu, name: str, version: str, positions, vrs, ctype, is_bool: bool,
                 buf=None):
        self.positions = tuple(positions)
        self.n = len(self.positions)
        self.vr = (C.c_uint32 * self.n)(*vrs)
        self.buf = (ctype * self.n)() if buf is None else buf   # `buf`: the node's own array
        self.is_float = ctype in (C.c_double, C.c_float)
        self.is_bool = is_bool
        if not self.is_float and not is_bool:
            bits = 8 * C.sizeof(ctype)
            signed = ctype(-1).value < 0
            self.lo, self.hi = ((-(2 ** (bits - 1)), 2 ** (bits - 1) - 1) if signed
                                else (0, 2 ** bits - 1))
        self.call = self._call(fmu, name, version == "2.0")

    def _call(self, fmu, name: str, v2: bool):
        """This group's FMI function on its buffer, no argument made per call."""
        c, vr, n, buf = fmu.component, self.vr, self.n, self.buf
        bare = _bare(fmu, name)
        if bare is None:
            method = getattr(fmu, name)
            return (lambda: method(c, vr, n, buf)) if v2 else (lambda: method(c, vr, n, buf, n))
        fn, c, nc = bare.fn, bare.arg(0, c), bare.arg(2, n)

        def call2():
            status = fn(c, vr, nc, buf)
            if status > 1:
                raise failed(name, status)

        def call3():
            status = fn(c, vr, nc, buf, nc)
            if status > 1:
                raise failed(name, status)
        return call2 if v2 else call3

    def load(self, values) -> None:
        """From the node's floats into the buffer, in the variables' type."""
        buf = self.buf
        for j, i in enumerate(self.positions):
            x = values[i]
            if self.is_float:
                buf[j] = x
            elif self.is_bool:
                buf[j] = 1 if x != 0 else 0
            else:
                buf[j] = min(max(int(round(x)), self.lo), self.hi)

    def store(self, values) -> None:
        buf = self.buf
        for j, i in enumerate(self.positions):
            values[i] = float(buf[j])


def _check_roles(md, by_name: dict, types: dict, inputs, outputs, start: dict, field: str,
                 path) -> None:
    """Every variable named exists with a supported type and the role it is given (input,
    output, a start value a parameter or input takes), and every FMU input is driven; else a
    ConfigError naming the FMU, the variable and what it is."""
    for name in (*inputs, *outputs, *start):
        if name not in by_name:
            raise _fail(field, path, f"has no variable {name!r} (it has: "
                                     f"{', '.join(sorted(by_name)[:30])})")
        if by_name[name].type not in types:
            raise _fail(field, path, f"{name!r} is a {by_name[name].type} variable; "
                                     f"supported: {', '.join(types)}")
    for name in inputs:
        if by_name[name].causality != "input":
            raise _fail(field, path, f"{name!r} is a {by_name[name].causality}, not an input")
    for name in outputs:
        if by_name[name].causality not in ("output", "local"):
            raise _fail(field, path, f"{name!r} is a {by_name[name].causality}, "
                                     f"not an output")
    for name in start:
        if by_name[name].causality not in ("parameter", "input") \
                or by_name[name].variability in ("constant",):
            raise _fail(field, path, f"{name!r} ({by_name[name].causality}, "
                                     f"{by_name[name].variability}) takes no start value")
    undriven = [v.name for v in md.modelVariables if v.causality == "input"
                and v.name not in inputs]
    if undriven:
        raise _fail(field, path, f"FMU inputs nobody drives: {', '.join(undriven)} "
                                 f"(the plant drives {', '.join(inputs) or 'none'})")


class FmuModel:
    """One instance of an FMU: `inputs` set each cycle, `outputs` read each cycle (their
    names), `start` start values by name, set in initialisation mode. A model-exchange FMU is
    integrated with `substeps` forward-Euler steps per `step_size`."""

    def __init__(self, path: str | Path, inputs: tuple[str, ...], outputs: tuple[str, ...],
                 start: dict | None = None, step_size: float = 1e-3, steps: int = 0,
                 field: str = "plant.fmu", instance: str = "plant", interface: str = "auto",
                 substeps: int = 1):
        from fmpy import extract
        if not (isinstance(substeps, int) and 1 <= substeps <= 1000):
            raise _fail(f"{field}_substeps", substeps, "an integer 1-1000 (Euler steps a cycle)")
        self.path = Path(path)
        self.md = md = describe(path, field, interface)
        self.interface = chosen_interface(md, interface)
        self.substeps = substeps if self.interface == "model-exchange" else 1
        by_name = {v.name: v for v in md.modelVariables}
        types = FMI2_TYPES if md.fmiVersion == "2.0" else FMI3_TYPES
        start = dict(start or {})
        _check_roles(md, by_name, types, inputs, outputs, start, field, path)
        self.version = md.fmiVersion
        self.step_size = step_size
        self._by_name, self._types = by_name, types
        self.start = {v.name: _number(v.start) for v in md.modelVariables
                      if v.causality == "parameter" and v.start is not None
                      and v.type in types and _number(v.start) is not None}
        self.start.update({k: float(v) for k, v in start.items()})
        self.values_in = (C.c_double * max(len(inputs), 1))()
        self.values_out = (C.c_double * max(len(outputs), 1))()
        self.inputs, self.outputs = tuple(inputs), tuple(outputs)
        self.cost_us = np.zeros(max(steps, 1))        # µs per cycle: set, step, get
        self._read_s = 0.0                            # read's part of the cycle's cost
        self.cycles = 0
        self.t = 0.0
        self.events = 0                               # model exchange: event iterations
        self._unzipped = extract(str(path))
        component = md.coSimulation if self.interface == "co-simulation" else md.modelExchange
        self.identifier = component.modelIdentifier
        self.info = FmuInfo(str(self.path.resolve()), _sha256(self.path), md.fmiVersion,
                            self.interface, f"ForwardEuler x {self.substeps} per cycle"
                            if self.interface == "model-exchange" else "",
                            md.modelName, self.identifier, md.guid
                            if md.fmiVersion == "2.0" else md.instantiationToken,
                            dict(self.start), self.inputs, self.outputs,
                            {n: by_name[n].type for n in (*inputs, *outputs)})
        try:
            self._open(instance)
        except Exception as err:           # FMPy: "Failed to instantiate", FMICallException
            raise _fail(field, path, f"failed to instantiate or initialise: {err}") from None

    # opening ---------------------------------------------------------------------------
    def _groups(self, fmu, names, prefix: str, values=None) -> list[_Typed]:
        """One group per variable type. With `values` (the node's double array) and every
        variable a Float64, the one group works on that array itself: nothing converted."""
        by_type: dict = {}
        for i, name in enumerate(names):
            by_type.setdefault(self._by_name[name].type, []).append(i)
        out = []
        for vtype, positions in by_type.items():
            ctype, fn = self._types[vtype]
            direct = values is not None and len(by_type) == 1 and ctype is C.c_double
            out.append(_Typed(fmu, f"fmi{self.version[0]}{prefix}{fn}", self.version, positions,
                              [self._by_name[names[i]].valueReference for i in positions], ctype,
                              vtype == "Boolean", values if direct else None))
        return out

    def _open(self, instance: str) -> None:
        md, v2 = self.md, self.version == "2.0"
        me = self.interface == "model-exchange"
        if v2:
            from fmpy.fmi2 import FMU2Model, FMU2Slave
            cls = FMU2Model if me else FMU2Slave
            fmu = cls(guid=md.guid, unzipDirectory=self._unzipped,
                      modelIdentifier=self.identifier, instanceName=instance)
            fmu.instantiate()
            fmu.setupExperiment(startTime=0.0)
            fmu.enterInitializationMode()
        else:
            from fmpy.fmi3 import FMU3Model, FMU3Slave
            cls = FMU3Model if me else FMU3Slave
            fmu = cls(guid=md.instantiationToken, unzipDirectory=self._unzipped,
                      modelIdentifier=self.identifier, instanceName=instance)
            fmu.instantiate()
            fmu.enterInitializationMode(startTime=0.0)
        self.fmu, self._component = fmu, fmu.component
        _keep_the_gil(fmu)
        self._set_start(fmu)
        fmu.exitInitializationMode()
        self._in = self._groups(fmu, self.inputs, "Set", self.values_in)
        self._out = self._groups(fmu, self.outputs, "Get", self.values_out)
        # per cycle: the calls, and the type conversions of the groups not on the arrays
        self._in_calls = tuple(g.call for g in self._in)
        self._out_calls = tuple(g.call for g in self._out)
        self._in_loads = tuple(g.load for g in self._in if g.buf is not self.values_in)
        self._out_stores = tuple(g.store for g in self._out if g.buf is not self.values_out)
        if me:
            self._open_me(fmu)
        else:
            self._do_step = self._co_simulation_step(fmu, v2)

    def _co_simulation_step(self, fmu, v2: bool):
        """doStep(t, h) on arguments made once; only t (and h) change a cycle."""
        name, c = ("fmi2DoStep" if v2 else "fmi3DoStep"), self._component
        flags = [C.byref(C.c_bool()) for _ in range(3)] + [C.byref(C.c_double())]
        bare = _bare(fmu, name)
        if bare is None:                 # another FMPy: its method, converting each call
            method = getattr(fmu, name)
            return ((lambda t, h: method(c, t, h, 1)) if v2
                    else (lambda t, h: method(c, t, h, True, *flags)))
        fn, c, t_now, h_now = bare.fn, bare.arg(0, c), bare.arg(1, 0.0), bare.arg(2, 0.0)
        # no FMU state set before this point; FMI 3 also: the event, terminate, early flags
        tail = (bare.arg(3, 1),) if v2 else (bare.arg(3, True), *flags)

        def do_step(t: float, h: float) -> None:
            t_now.value, h_now.value = t, h
            status = fn(c, t_now, h_now, *tail)
            if status > 1:
                raise failed(name, status)
        return do_step

    def _open_me(self, fmu) -> None:
        from fmpy.simulation import ForwardEuler
        md, v2 = self.md, self.version == "2.0"
        self._next_event = self._event_iteration()
        fmu.enterContinuousTimeMode()
        self._solver = ForwardEuler(md.numberOfContinuousStates, md.numberOfEventIndicators,
                                    fmu.getContinuousStates, fmu.setContinuousStates,
                                    fmu.getDerivatives if v2
                                    else fmu.getContinuousStateDerivatives,
                                    fmu.getEventIndicators, None)
        self._completed = md.modelExchange.needsCompletedIntegratorStep
        h = self.step_size / self.substeps
        set_time, solve = fmu.setTime, self._solver.step

        def do_step(t, _h):
            for i in range(self.substeps):
                t0, t1 = t + i * h, t + (i + 1) * h
                state_event = solve(t0, t1)[0]
                set_time(t1)
                step_event = terminate = False
                if self._completed:
                    step_event, terminate = fmu.completedIntegratorStep()
                if terminate:
                    raise RuntimeError(f"the FMU asked to terminate at t = {t1:.6g} s")
                time_event = self._next_event is not None and t1 >= self._next_event - 1e-12
                if state_event or step_event or time_event:
                    fmu.enterEventMode()
                    self._next_event = self._event_iteration()
                    fmu.enterContinuousTimeMode()
        self._do_step = do_step

    def _event_iteration(self) -> float | None:
        """Discrete states updated until they settle; the next time event, if any."""
        update = (self.fmu.newDiscreteStates if self.version == "2.0"
                  else self.fmu.updateDiscreteStates)
        self.events += 1
        for _ in range(1000):
            need, terminate, _nominals, _values, defined, next_time = update()
            if terminate:
                raise RuntimeError(f"the FMU asked to terminate at t = {self.t:.6g} s")
            if not need:
                return next_time if defined else None
        raise RuntimeError(f"the FMU's event iteration at t = {self.t:.6g} s did not settle "
                           f"in 1000 rounds")

    def _set_start(self, fmu) -> None:
        if not self.start:
            return
        names = list(self.start)
        for g in self._groups(fmu, names, "Set"):
            g.load([self.start[n] for n in names])
            g.call()

    # each cycle ------------------------------------------------------------------------
    def _set_inputs(self) -> None:
        for load in self._in_loads:
            load(self.values_in)
        for call in self._in_calls:
            call()

    def _get_outputs(self) -> None:
        for call in self._out_calls:
            call()
        for store in self._out_stores:
            store(self.values_out)

    def step(self) -> None:
        """Inputs (`values_in`, set by the caller) in, one step of `step_size`, outputs
        (`values_out`) read; the time of the three goes into `cost_us`."""
        began = time.perf_counter()
        try:
            self._set_inputs()
            self._do_step(self.t, self.step_size)
            self._get_outputs()
        except Exception as err:            # FMPy raises FMICallException on an error status
            raise FmuStepError(f"the FMU's step at t = {self.t:.6g} s failed: {err}") from None
        self._stepped(time.perf_counter() - began)

    def read(self) -> None:
        """The outputs now (with the inputs set): for direct feedthrough before a step. Its
        time counts in the next step's `cost_us`."""
        began = time.perf_counter()
        try:
            self._set_inputs()
            self._get_outputs()
        except Exception as err:
            raise FmuStepError(f"reading the FMU's outputs at t = {self.t:.6g} s failed: "
                               f"{err}") from None
        self._read_s += time.perf_counter() - began

    def advance(self) -> None:
        """One step of `step_size` on the inputs `read` set, the outputs left as `read` got
        them (a cycle that reads before it steps makes 3 FMI calls, not 5)."""
        began = time.perf_counter()
        try:
            self._do_step(self.t, self.step_size)
        except Exception as err:
            raise FmuStepError(f"the FMU's step at t = {self.t:.6g} s failed: {err}") from None
        self._stepped(time.perf_counter() - began)

    def _stepped(self, seconds: float) -> None:
        """Time on: the cycle's cost is its calls' wall time, read's included (a clock read
        costs 0.06 µs here against thread_time's 1 µs, and the calls are too short to be
        preempted in between but rarely: the median is what the reports use)."""
        self.t = (self.cycles + 1) * self.step_size
        if self.cycles < self.cost_us.size:
            self.cost_us[self.cycles] = (seconds + self._read_s) * 1e6
        self._read_s = 0.0
        self.cycles += 1

    def report(self) -> dict:
        from suspension_hil.runtime.cycle import percentiles_us
        cost = self.cost_us[:min(self.cycles, self.cost_us.size)]
        return {**self.info.to_dict(), "cycles": self.cycles,
                **({"event_iterations": self.events}
                   if self.interface == "model-exchange" else {}),
                "cost_us": {"mean": float(cost.mean()) if cost.size else None,
                            **percentiles_us(cost)}}

    def close(self) -> None:
        fmu, self.fmu = getattr(self, "fmu", None), None
        if fmu is None:
            return
        try:
            fmu.terminate()
        except Exception:
            pass                            # a failed FMU may refuse to terminate
        try:
            fmu.freeInstance()
        except Exception:
            pass


def _keep_the_gil(fmu) -> None:
    """Call the FMU's functions without giving up the GIL. FMPy binds them through
    `ctypes.CDLL`, which releases the GIL on every call and takes it back after: three or more
    times a cycle, each a moment for another thread of the node (the Rerun worker) to take the
    GIL, and for the loop to wait for it, up to Python's switch interval (5 ms), while its CPU
    clock stands still. The same symbols through `ctypes.PyDLL` keep it; an FMU's step is a
    few µs of C, which no other thread of the node needs to run beside."""
    functions = getattr(fmu, "_functions", None)
    dll = getattr(fmu, "dll", None)
    if not functions or dll is None:          # another FMPy: leave its bindings as they are
        return
    held = _held(dll)
    for name, c_fun in functions.items():
        py_fun = getattr(held, c_fun.__name__)
        py_fun.argtypes, py_fun.restype = c_fun.argtypes, c_fun.restype
        py_fun.argnames = getattr(c_fun, "argnames", None)
        functions[name] = py_fun


def _number(value) -> float | None:
    """A start value as a float (FMPy gives strings; Booleans as 'true'/'false')."""
    if isinstance(value, str) and value.lower() in ("true", "false"):
        return 1.0 if value.lower() == "true" else 0.0
    try:
        return float(value)
    except (TypeError, ValueError):
        return None


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()
