"""An FMU stepped in real time with FMPy's low-level API: loaded and checked once, instantiated
once, then per cycle one set of the inputs, one step and one get of the outputs, by value
references resolved before the loop into ctypes arrays (no list is made per cycle).

FMI 2.0 and 3.0 co-simulation FMUs with Float64 (Real) inputs, outputs and parameters are
supported. Model exchange, other variable types, arrays, events and clocks are not: such an
FMU is refused by `load` with a `ConfigError` naming the FMU and what it has. Every fault of the
file (not a zip, no binary for this platform, a model description that does not parse, a failed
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

import numpy as np

from suspension_hil.config import ConfigError, regular_file

REAL_TYPES = ("Real", "Float64")


class FmuStepError(RuntimeError):
    """The FMU's step (or a get/set around it) failed mid-run; the message says when and why."""


@dataclass(frozen=True)
class FmuInfo:
    """What the run folder records of an FMU, so that a run repeats."""
    path: str
    sha256: str
    fmi_version: str
    model_name: str
    model_identifier: str
    token: str
    start: dict                      # every parameter's start value as set, by name
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]

    def to_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.__dict__.items()}


def _fail(field: str, path, why: str) -> ConfigError:
    return ConfigError(field, str(path), why)


def describe(path: str | Path, field: str = "plant.fmu"):
    """The FMU's model description, checked for what this rig can run; ConfigError if not."""
    import fmpy
    from fmpy.model_description import read_model_description
    path = regular_file(path, field)
    if not zipfile.is_zipfile(path):
        raise _fail(field, path, "is not an FMU: not a zip archive")
    try:
        md = read_model_description(str(path), validate=True)
    except Exception as err:            # FMPy raises its own, lxml's and zipfile's kinds
        raise _fail(field, path, f"its modelDescription.xml does not parse or validate: "
                                 f"{str(err).strip()[:500]}") from None
    if md.coSimulation is None:
        raise _fail(field, path, "has no co-simulation interface (model exchange FMUs are not "
                                 "supported: export it for co-simulation)")
    if md.fmiVersion not in ("2.0", "3.0"):
        raise _fail(field, path, f"is FMI {md.fmiVersion}; FMI 2.0 and 3.0 are supported")
    platform = fmpy.platform if md.fmiVersion == "2.0" else fmpy.platform_tuple
    identifier = md.coSimulation.modelIdentifier
    with zipfile.ZipFile(path) as z:
        names = z.namelist()
    have = sorted({n.split("/")[1] for n in names if n.startswith("binaries/") and n.count("/") > 1})
    if f"binaries/{platform}/{identifier}{fmpy.sharedLibraryExtension}" not in names:
        raise _fail(field, path, f"has no binary for this platform ({platform}); it has: "
                                 f"{', '.join(have) or 'none'}")
    odd = [v.name for v in md.modelVariables if v.type not in REAL_TYPES
           and v.causality in ("input", "output", "parameter")]
    if odd:
        raise _fail(field, path, f"variables of other types than Real/Float64 are not "
                                 f"supported yet: {', '.join(odd[:8])}")
    arrays = [v.name for v in md.modelVariables if getattr(v, "dimensions", None)]
    if arrays:
        raise _fail(field, path, f"array variables are not supported: {', '.join(arrays[:8])}")
    return md


class FmuModel:
    """One instance of a co-simulation FMU: `inputs` set each cycle, `outputs` read each cycle
    (their names), `start` start values by name, set before initialisation."""

    def __init__(self, path: str | Path, inputs: tuple[str, ...], outputs: tuple[str, ...],
                 start: dict | None = None, step_size: float = 1e-3, steps: int = 0,
                 field: str = "plant.fmu", instance: str = "plant"):
        from fmpy import extract
        self.path = Path(path)
        self.md = md = describe(path, field)
        by_name = {v.name: v for v in md.modelVariables}
        start = dict(start or {})
        for name in (*inputs, *outputs, *start):
            if name not in by_name:
                raise _fail(field, path, f"has no variable {name!r} (it has: "
                                         f"{', '.join(sorted(by_name)[:30])})")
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
        self.version = md.fmiVersion
        self.step_size = step_size
        self.start = {v.name: float(start.get(v.name, v.start)) for v in md.modelVariables
                      if v.causality == "parameter" and v.start is not None}
        self.start.update({k: float(v) for k, v in start.items()})
        self._vr_in = _vrs(by_name, inputs)
        self._vr_out = _vrs(by_name, outputs)
        self.values_in = (ctypes.c_double * max(len(inputs), 1))()
        self.values_out = (ctypes.c_double * max(len(outputs), 1))()
        self._n_in, self._n_out = len(inputs), len(outputs)
        self.inputs, self.outputs = tuple(inputs), tuple(outputs)
        self.cost_us = np.zeros(max(steps, 1))        # thread CPU per cycle: set, step, get
        self.cycles = 0
        self.t = 0.0
        self._unzipped = extract(str(path))
        self.info = FmuInfo(str(self.path.resolve()), _sha256(self.path), md.fmiVersion,
                            md.modelName, md.coSimulation.modelIdentifier, md.guid
                            if md.fmiVersion == "2.0" else md.instantiationToken,
                            dict(self.start), self.inputs, self.outputs)
        try:
            self._open(instance)
        except Exception as err:           # FMPy: "Failed to instantiate", FMICallException
            raise _fail(field, path, f"failed to instantiate or initialise: {err}") from None

    def _open(self, instance: str) -> None:
        md = self.md
        if self.version == "2.0":
            from fmpy.fmi2 import FMU2Slave
            fmu = FMU2Slave(guid=md.guid, unzipDirectory=self._unzipped,
                            modelIdentifier=md.coSimulation.modelIdentifier,
                            instanceName=instance)
            fmu.instantiate()
            fmu.setupExperiment(startTime=0.0)
            fmu.enterInitializationMode()
            self._set_start(fmu)
            fmu.exitInitializationMode()
            self._set, self._get = fmu.fmi2SetReal, fmu.fmi2GetReal
            step = fmu.fmi2DoStep
            component = fmu.component

            def do_step(t, h):
                step(component, t, h, 1)
        else:
            from fmpy.fmi3 import FMU3Slave
            fmu = FMU3Slave(guid=md.instantiationToken, unzipDirectory=self._unzipped,
                            modelIdentifier=md.coSimulation.modelIdentifier,
                            instanceName=instance)
            fmu.instantiate()
            fmu.enterInitializationMode(startTime=0.0)
            self._set_start(fmu)
            fmu.exitInitializationMode()
            set3, get3, step3 = fmu.fmi3SetFloat64, fmu.fmi3GetFloat64, fmu.fmi3DoStep
            component = fmu.component
            flags = [ctypes.c_bool() for _ in range(3)]
            last = ctypes.c_double()
            refs = [ctypes.byref(f) for f in flags] + [ctypes.byref(last)]
            self._set = lambda c, vr, n, values: set3(c, vr, n, values, n)
            self._get = lambda c, vr, n, values: get3(c, vr, n, values, n)

            def do_step(t, h):
                step3(component, t, h, True, *refs)
        self.fmu, self._component, self._do_step = fmu, component, do_step

    def _set_start(self, fmu) -> None:
        names = {v.name: v for v in self.md.modelVariables}
        if not self.start:
            return
        vrs = [names[n].valueReference for n in self.start]
        if self.version == "2.0":
            fmu.setReal(vrs, list(self.start.values()))
        else:
            fmu.setFloat64(vrs, list(self.start.values()))

    def step(self) -> None:
        """Inputs (`values_in`, set by the caller) in, one step of `step_size`, outputs
        (`values_out`) read; the thread CPU time of the three goes into `cost_us`."""
        cpu = time.thread_time()
        c = self._component
        try:
            if self._n_in:
                self._set(c, self._vr_in, self._n_in, self.values_in)
            self._do_step(self.t, self.step_size)
            if self._n_out:
                self._get(c, self._vr_out, self._n_out, self.values_out)
        except Exception as err:            # FMPy raises FMICallException on an error status
            raise FmuStepError(f"the FMU's step at t = {self.t:.6g} s failed: {err}") from None
        self.t = (self.cycles + 1) * self.step_size
        if self.cycles < self.cost_us.size:
            self.cost_us[self.cycles] = (time.thread_time() - cpu) * 1e6
        self.cycles += 1

    def read(self) -> None:
        """The outputs now (with the inputs set): for direct feedthrough before a step."""
        c = self._component
        try:
            if self._n_in:
                self._set(c, self._vr_in, self._n_in, self.values_in)
            if self._n_out:
                self._get(c, self._vr_out, self._n_out, self.values_out)
        except Exception as err:
            raise FmuStepError(f"reading the FMU's outputs at t = {self.t:.6g} s failed: "
                               f"{err}") from None

    def report(self) -> dict:
        from suspension_hil.runtime.cycle import percentiles_us
        cost = self.cost_us[:min(self.cycles, self.cost_us.size)]
        return {**self.info.to_dict(), "cycles": self.cycles,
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


def _vrs(by_name: dict, names) -> ctypes.Array:
    return (ctypes.c_uint32 * max(len(names), 1))(*[by_name[n].valueReference for n in names])


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()
