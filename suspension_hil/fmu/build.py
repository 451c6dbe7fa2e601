"""FMUs made here: the project's quarter car for any tool that loads FMUs, and the tests' own.

A `ModelSpec` names a model's C source (`csrc/`) and its variables (Real, Integer or Boolean,
each held as a double in the C model at its index as value reference); from it come `vars.h`
(the value references and start values the C code uses) and the model description, for FMI 2.0
or 3.0, co-simulation or model exchange (a model with continuous states), so the two can never
disagree. `build_fmu` compiles the model with the C compiler (`cc`, default gcc) against the
FMI headers FMPy ships, beside the sources (a source FMU too: another platform can rebuild it),
and zips it. The GUID / instantiation token is a hash of the spec, so one spec builds one FMU.
"""
from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
import uuid
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from xml.sax.saxutils import quoteattr

CSRC = Path(__file__).parent / "csrc"
CAUSALITIES = ("independent", "parameter", "input", "output", "local")
KINDS = ("cs", "me")                # co-simulation, model exchange
FMI3_TYPE = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean"}


class FmuBuildError(RuntimeError):
    """The FMU could not be built (no compiler, a compile error): the message says which."""


@dataclass(frozen=True)
class Variable:
    name: str
    causality: str                  # independent | parameter | input | output | local
    start: float | None = None      # parameters and inputs have one, outputs are calculated
    unit: str = ""
    description: str = ""
    type: str = "Real"              # Real | Integer | Boolean (FMI 3: Float64, Int32, Boolean)
    min: float | None = None
    max: float | None = None
    derivative: int | None = None   # model exchange: the index of the state it is the rate of


@dataclass(frozen=True)
class ModelSpec:
    identifier: str                 # modelIdentifier: the binary's name, a C identifier
    source: str                     # the model's C file in csrc/
    variables: tuple[Variable, ...]
    description: str = ""
    header: tuple[str, ...] = ()    # more lines for vars.h (a model's own macros)
    step_size: float = 1e-3         # DefaultExperiment
    stop_time: float = 10.0
    version: str = "1"
    states: tuple[str, ...] = ()    # the continuous states, for model exchange
    kind: str = "cs"

    def vr(self, name: str) -> int:
        return [v.name for v in self.variables].index(name)

    def token(self) -> str:
        text = repr((self.identifier, self.source, self.variables, self.header, self.version,
                     self.kind, (CSRC / self.source).read_text()))
        return "{" + str(uuid.UUID(hashlib.sha256(text.encode()).hexdigest()[:32])) + "}"

    def for_kind(self, kind: str) -> "ModelSpec":
        """This model as co-simulation, or as model exchange with a `der(x)` variable for each
        state appended (value references after the others)."""
        if kind not in KINDS:
            raise ValueError(f"kind {kind!r}: one of {', '.join(KINDS)}")
        if kind == "cs":
            return self
        if not self.states:
            raise ValueError(f"{self.identifier} has no continuous states: co-simulation only")
        ders = tuple(Variable(f"der({s})", "local", unit=f"{self.variables[self.vr(s)].unit}/s",
                              description=f"the rate of {s}", derivative=self.vr(s))
                     for s in self.states)
        n = len(self.variables)
        header = (*self.header, "#define HIL_ME 1", f"#define N_STATES {len(self.states)}",
                  f"#define DER_VRS {{{', '.join(str(n + i) for i in range(len(ders)))}}}")
        return ModelSpec(self.identifier, self.source, (*self.variables, *ders), self.description,
                         header, self.step_size, self.stop_time, self.version, self.states, "me")


TIME = Variable("time", "independent", description="simulation time")


def quarter_car_spec(test_failure: bool = False) -> ModelSpec:
    """The plant's quarter car (the paper's Table 2 by default); `test_failure` adds a
    parameter `fail_at_s` whose step fails from that time on (the tests' failing FMU)."""
    from suspension_hil.vehicle.model import QuarterCarParams
    p = QuarterCarParams()
    params = [Variable(name, "parameter", getattr(p, name), unit) for name, unit in (
        ("ms_kg", "kg"), ("mu_kg", "kg"), ("ks_n_per_m", "N/m"), ("kt_n_per_m", "N/m"),
        ("cs_n_s_per_m", "N.s/m"), ("ct_n_s_per_m", "N.s/m"))]
    params.append(Variable("tyre_unilateral", "parameter", 1.0, type="Boolean",
                           description="true: the tyre pushes, never pulls (a wheel with no "
                                       "load leaves the road); false: the paper's linear tyre"))
    states_names = ("x1", "x2", "x3", "x4")
    if test_failure:
        params.append(Variable("fail_at_s", "parameter", -1.0, "s",
                               "doStep fails from this time on (negative: never)"))
    states = [Variable(f"x{i + 1}", "output", unit=u, description=d) for i, (u, d) in enumerate((
        ("m", "suspension deflection zs - zu"), ("m/s", "body velocity"),
        ("m", "tyre deflection zu - zr"), ("m/s", "wheel velocity")))]
    return ModelSpec(
        "QuarterCarFailing" if test_failure else "QuarterCar", "quarter_car.c",
        (TIME, *params,
         Variable("force", "input", 0.0, "N", "actuator force between body and wheel"),
         Variable("road_velocity", "input", 0.0, "m/s", "the road's mean rise over the step"),
         Variable("body_acc", "output", unit="m/s2", description="body acceleration"),
         Variable("susp_travel", "output", unit="m", description="suspension travel"),
         Variable("tyre_defl", "output", unit="m", description="tyre deflection"),
         *states),
        "suspension-hil's quarter car: exact zero-order hold of the paper's eq (1)-(5)",
        states=states_names)


def passthrough_spec(pairs: int = 3, identifier: str = "PassThrough",
                     types: tuple = (), ranges: tuple = ()) -> ModelSpec:
    """in_1..in_n -> out_1..out_n, each output its input's value one step later; `types` (Real
    by default) and `ranges` ((min, max) or None) per pair."""
    types = tuple(types) or ("Real",) * pairs
    ranges = tuple(ranges) or (None,) * pairs
    ins = [Variable(f"in_{i + 1}", "input", 0.0, type=t, min=r and r[0], max=r and r[1])
           for i, (t, r) in enumerate(zip(types, ranges))]
    outs = [Variable(f"out_{i + 1}", "output", type=t, min=r and r[0], max=r and r[1])
            for i, (t, r) in enumerate(zip(types, ranges))]
    variables = (TIME, *ins, *outs)
    names = [v.name for v in variables]
    copy = " ".join(f"(v)[{names.index(f'out_{i + 1}')}] = (v)[{names.index(f'in_{i + 1}')}];"
                    for i in range(pairs))
    return ModelSpec(identifier, "passthrough.c", variables,
                     "outputs equal to the inputs one communication step later",
                     header=(f"#define PASS_THROUGH(v) do {{ {copy} }} while (0)",))


def vars_header(spec: ModelSpec) -> str:
    starts = ", ".join(repr(float(v.start)) if v.start is not None else "0.0"
                       for v in spec.variables)
    lines = ["/* generated by suspension_hil/fmu/build.py from the model spec: do not edit */",
             "#ifndef HIL_VARS_H", "#define HIL_VARS_H",
             f"#define N_VARS {len(spec.variables)}",
             f'#define MODEL_GUID "{spec.token()}"',
             f"#define START_VALUES {{{starts}}}"]
    lines += [f"#define VR_{v.name} {i}" for i, v in enumerate(spec.variables)
              if v.name.isidentifier()]
    return "\n".join(lines + list(spec.header) + ["#endif", ""])


def _attrs(**kw) -> str:
    return " ".join(f"{k}={quoteattr(str(v))}" for k, v in kw.items() if v not in (None, ""))


def _sources(spec: ModelSpec, major: str) -> list[str]:
    return [spec.source, f"fmi{major}.c", f"fmi{major}_unsupported.c"]


def _start_text(v: Variable):
    if v.start is None:
        return None
    if v.type == "Boolean":
        return "true" if v.start else "false"
    return int(v.start) if v.type == "Integer" else v.start


def _variability(v: Variable) -> str:
    if v.causality == "parameter":
        return "tunable" if v.type == "Real" else "fixed"
    return "continuous" if v.type == "Real" else "discrete"


@dataclass(frozen=True)
class _Structure:
    """Which variables are outputs, derivatives and states, and what FMI says of each."""

    outputs: list[int]
    ders: list[int]
    states: set[int]

    @classmethod
    def of(cls, spec: ModelSpec) -> "_Structure":
        return cls([i for i, v in enumerate(spec.variables) if v.causality == "output"],
                   [i for i, v in enumerate(spec.variables) if v.derivative is not None],
                   {v.derivative for v in spec.variables if v.derivative is not None})

    @property
    def initial_unknowns(self) -> list[int]:
        """A state starts at its start value (exact); the other outputs and derivatives are
        calculated."""
        return sorted([i for i in self.outputs if i not in self.states] + self.ders)

    def initial(self, i: int, v: Variable) -> str | None:
        if v.causality == "parameter" or i in self.states:
            return "exact"
        return "calculated" if v.causality in ("output", "local") else None

    def start(self, i: int, v: Variable) -> Any:
        return 0.0 if i in self.states and v.start is None else _start_text(v)


def model_description(spec: ModelSpec, fmi_version: str) -> str:
    """modelDescription.xml for FMI 2.0 or 3.0, co-simulation or (spec.kind "me") model
    exchange."""
    head = _attrs(modelName=spec.identifier, description=spec.description,
                  generationTool="suspension-hil", variableNamingConvention="flat")
    units = sorted({v.unit for v in spec.variables if v.unit})
    experiment = ((["  <UnitDefinitions>", *[f"    <Unit {_attrs(name=u)}/>" for u in units],
                    "  </UnitDefinitions>"] if units else [])
                  + [f'  <DefaultExperiment startTime="0" stopTime="{spec.stop_time:g}" '
                     f'stepSize="{spec.step_size:g}"/>'])
    write = _fmi2_description if fmi_version == "2.0" else _fmi3_description
    return write(spec, _Structure.of(spec), head, experiment)


def _fmi2_description(spec: ModelSpec, st: _Structure, head: str, experiment: list[str]) -> str:
    me = spec.kind == "me"
    kind = (f'  <ModelExchange modelIdentifier="{spec.identifier}" '
            f'completedIntegratorStepNotNeeded="true" '
            f'canNotUseMemoryManagementFunctions="true">' if me else
            f'  <CoSimulation modelIdentifier="{spec.identifier}" '
            f'canHandleVariableCommunicationStepSize="true" '
            f'canNotUseMemoryManagementFunctions="true">')
    lines = ['<?xml version="1.0" encoding="UTF-8"?>',
             f'<fmiModelDescription fmiVersion="2.0" {head} guid="{spec.token()}" '
             f'numberOfEventIndicators="0">', kind,
             "    <SourceFiles>", *[f'      <File name="{s}"/>' for s in _sources(spec, "2")],
             "    </SourceFiles>", "  </ModelExchange>" if me else "  </CoSimulation>",
             *experiment, "  <ModelVariables>"]
    for i, v in enumerate(spec.variables):
        element = f"<{v.type} " + _attrs(
            start=st.start(i, v), unit=v.unit if v.type == "Real" else None,
            min=v.min, max=v.max,
            derivative=v.derivative + 1 if v.derivative is not None else None) + "/>"
        element = element.replace(" />", "/>")
        lines.append(f"    <ScalarVariable {_attrs(name=v.name, valueReference=i, description=v.description, causality=v.causality, variability=_variability(v), initial=st.initial(i, v))}>{element}</ScalarVariable>")  # noqa: E501
    lines += ["  </ModelVariables>", "  <ModelStructure>", "    <Outputs>",
              *[f'      <Unknown index="{i + 1}"/>' for i in st.outputs], "    </Outputs>",
              *(["    <Derivatives>", *[f'      <Unknown index="{i + 1}"/>' for i in st.ders],
                 "    </Derivatives>"] if st.ders else []),
              "    <InitialUnknowns>",
              *[f'      <Unknown index="{i + 1}"/>' for i in st.initial_unknowns],
              "    </InitialUnknowns>", "  </ModelStructure>", "</fmiModelDescription>", ""]
    return "\n".join(lines)


def _fmi3_description(spec: ModelSpec, st: _Structure, head: str, experiment: list[str]) -> str:
    kind = (f'  <ModelExchange modelIdentifier="{spec.identifier}" '
            f'needsCompletedIntegratorStep="false"/>' if spec.kind == "me" else
            f'  <CoSimulation modelIdentifier="{spec.identifier}" '
            f'canHandleVariableCommunicationStepSize="true" providesIntermediateUpdate="false"'
            f' canReturnEarlyAfterIntermediateUpdate="false" hasEventMode="false"/>')
    lines = ['<?xml version="1.0" encoding="UTF-8"?>',
             f'<fmiModelDescription fmiVersion="3.0" {head} '
             f'instantiationToken="{spec.token()}">', kind, *experiment, "  <ModelVariables>"]
    for i, v in enumerate(spec.variables):
        lines.append(f"    <{FMI3_TYPE[v.type]} {_attrs(name=v.name, valueReference=i, description=v.description, causality=v.causality, variability=_variability(v), initial=st.initial(i, v), start=st.start(i, v), min=v.min, max=v.max, unit=v.unit if v.type == 'Real' else None, derivative=v.derivative)}/>")  # noqa: E501
    lines += ["  </ModelVariables>", "  <ModelStructure>",
              *[f'    <Output valueReference="{i}"/>' for i in st.outputs],
              *[f'    <ContinuousStateDerivative valueReference="{i}"/>' for i in st.ders],
              *[f'    <InitialUnknown valueReference="{i}"/>' for i in st.initial_unknowns],
              "  </ModelStructure>", "</fmiModelDescription>", ""]
    return "\n".join(lines)


def build_description(spec: ModelSpec) -> str:
    files = "\n".join(f'      <SourceFile name="{s}"/>' for s in _sources(spec, "3"))
    return ('<?xml version="1.0" encoding="UTF-8"?>\n<fmiBuildDescription fmiVersion="3.0">\n'
            f'  <BuildConfiguration modelIdentifier="{spec.identifier}">\n'
            f'    <SourceFileSet language="C99">\n{files}\n    </SourceFileSet>\n'
            '  </BuildConfiguration>\n</fmiBuildDescription>\n')


def build_fmu(spec: ModelSpec, out: Path, fmi_version: str = "2.0",
              cc: str | None = None, kind: str = "cs") -> Path:
    """Build `spec` as an FMI 2.0 or 3.0 FMU at `out`, co-simulation (`kind` "cs") or model
    exchange ("me"), and return it."""
    import fmpy
    if fmi_version not in ("2.0", "3.0"):
        raise ValueError(f"fmi_version {fmi_version!r}: 2.0 or 3.0")
    cc = cc or os.environ.get("CC", "gcc")
    if shutil.which(cc) is None:
        raise FmuBuildError(f"no C compiler {cc!r} on PATH (set CC, or install gcc)")
    spec = spec.for_kind(kind)
    major = fmi_version[0]
    sources = _sources(spec, major)
    platform = fmpy.platform if major == "2" else fmpy.platform_tuple
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        src = root / "sources"
        src.mkdir()
        for name in sources + ["model.h"]:
            shutil.copy(CSRC / name, src / name)
        (src / "vars.h").write_text(vars_header(spec))
        if major == "3":
            (src / "buildDescription.xml").write_text(build_description(spec))
        binary = root / "binaries" / platform / f"{spec.identifier}.so"
        binary.parent.mkdir(parents=True)
        headers = Path(fmpy.__file__).parent / "c-code"
        cmd = [cc, "-shared", "-fPIC", "-O2", "-std=c99", "-fvisibility=default",
               f"-I{src}", f"-I{headers}", *[str(src / s) for s in sources], "-o", str(binary),
               "-lm"]
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode:
            raise FmuBuildError(f"compiling {spec.identifier} failed: {r.stderr[-2000:]}")
        (root / "modelDescription.xml").write_text(model_description(spec, fmi_version))
        out = Path(out)
        out.parent.mkdir(parents=True, exist_ok=True)
        with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as z:
            for path in sorted(p for p in root.rglob("*") if p.is_file()):
                z.write(path, path.relative_to(root).as_posix())
    return out


@dataclass
class Built:
    """What `hil export-fmu` reports."""
    path: Path
    fmi_version: str
    problems: list = field(default_factory=list)     # FMPy's validation; empty: accepted
