"""A plant FMU mapped onto any DBC: which signal each FMU output is sent in, which received
signal (or which of the rig's own sources) drives each FMU input, and how each message is
protected. The mapping is data (TOML), checked against both sides before any run.

    [fmu]                         # optional: else [plant] fmu / --plant-fmu; with neither,
    path = "model.fmu"            #   the native quarter car (its exported FMU's variables)
    interface = "auto"            # auto | co-simulation | model-exchange
    substeps = 1                  # model exchange: forward-Euler steps per cycle
    [fmu.start]                   # start values by FMU variable name
    gain = 2.0

    [[outputs]]                   # FMU output -> the signal the plant sends it in
    variable = "out_1"
    message = "PlantOut"
    signal = "Speed"
    scale = 1.0                   # signal = variable * scale + offset (the DBC scales the rest)
    offset = 0.0

    [[inputs]]                    # a received signal (or a rig source) -> FMU input
    variable = "in_1"
    message = "EcuCmd"
    signal = "SpeedReq"           # variable = signal * scale + offset
    fail_safe = 0.0               # the input while its message is not valid
    [[inputs]]
    variable = "road"
    source = "road_height"        # the rig drives it: road_height | road_velocity | time

    [messages.PlantOut]           # per message: E2E and cycle time
    e2e = "profile1"              # profile1 (CRC8 at bits 0-7, counter at bits 8-11) | none
    crc = "OutCrc"
    counter = "OutCnt"
    cycle_ms = 1.0                # default: the DBC's GenMsgCycleTime

Every mapped message the plant sends goes out at its cycle time; every one it receives is
monitored (timeout of `link.monitor.timeout_cycles` cycles, and counter and CRC with profile 1).
A wrong name on either side, an FMU input nobody drives, a message both sent and received, a
protection the message's layout cannot carry, or a message with no cycle time is a
`ConfigError` naming the field and both sides. So is an Integer, Enumeration or Boolean
variable and a signal that cannot carry each other's values (`check_types`): every value the
sender can give must land, through the conversion, on the receiver's grid, within its range
and (a signal with choices) among its choices.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from suspension_hil.config import ConfigError, build, finite, load_toml, regular_file, require

SOURCES = ("road_height", "road_velocity", "time")
E2E_PROFILES = ("none", "profile1")


@dataclass(frozen=True)
class SignalMap:
    variable: str
    message: str = ""
    signal: str = ""
    source: str = ""                 # inputs only: driven by the rig instead of a signal
    scale: float = 1.0
    offset: float = 0.0
    fail_safe: float = 0.0           # inputs only: the value while the message is not valid

    def __post_init__(self):
        require(isinstance(self.variable, str) and self.variable != "", "variable",
                self.variable, "names an FMU variable")
        finite("scale", self.scale)
        require(self.scale != 0, "scale", self.scale, "must not be 0")
        finite("offset", self.offset)
        finite("fail_safe", self.fail_safe)
        require(self.source in ("", *SOURCES), "source", self.source,
                f"one of {', '.join(SOURCES)} (or a message and signal)")
        require(bool(self.source) != bool(self.message and self.signal), "message",
                self.message, "give a message and a signal, or a source")


@dataclass(frozen=True)
class MessageSpec:
    e2e: str = "none"
    crc: str = ""
    counter: str = ""
    cycle_ms: float | None = None

    def __post_init__(self):
        require(self.e2e in E2E_PROFILES, "e2e", self.e2e, f"one of {', '.join(E2E_PROFILES)}")
        if self.e2e == "profile1":
            require(bool(self.crc and self.counter), "crc", self.crc,
                    "profile1 needs the crc and counter signals named")
        if self.cycle_ms is not None:
            finite("cycle_ms", self.cycle_ms, positive=True)


@dataclass(frozen=True)
class FmuSection:
    path: str = ""
    start: dict = field(default_factory=dict)
    interface: str = "auto"
    substeps: int = 1

    def __post_init__(self):
        from suspension_hil.fmu.model import INTERFACES
        require(self.interface in INTERFACES, "interface", self.interface,
                f"one of {', '.join(INTERFACES)}")
        require(1 <= self.substeps <= 1000, "substeps", self.substeps,
                "an integer 1-1000 (Euler steps per cycle)")


@dataclass(frozen=True)
class MappingFile:
    fmu: FmuSection = field(default_factory=FmuSection)
    outputs: tuple[SignalMap, ...] = ()
    inputs: tuple[SignalMap, ...] = ()
    messages: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Mapping:
    """A mapping checked against its DBC and FMU, with what the plant node needs."""
    dbc: str
    map_file: str
    fmu: str                         # "" : the native quarter car
    start: dict
    outputs: tuple[SignalMap, ...]
    inputs: tuple[SignalMap, ...]
    messages: dict                   # name -> MessageSpec, for every mapped message
    sent: tuple[str, ...]            # messages the plant sends, in order
    received: tuple[str, ...]        # messages it receives
    cycle_s: dict                    # message -> cycle time, s
    interface: str = "auto"
    substeps: int = 1

    @property
    def fmu_inputs(self) -> tuple[str, ...]:
        return tuple(m.variable for m in self.inputs)

    @property
    def fmu_outputs(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(m.variable for m in self.outputs))

    def protected(self) -> set[str]:
        return {n for n, spec in self.messages.items() if spec.e2e == "profile1"}

    def columns(self) -> tuple[str, ...]:
        """The plant trace's columns of the mapped signals: `Message.Signal` and sources."""
        return tuple(dict.fromkeys(
            [f"{m.message}.{m.signal}" if m.message else m.source for m in self.inputs]
            + [f"{m.message}.{m.signal}" for m in self.outputs]))


def _entries(data: dict, key: str) -> list:
    value = data.get(key, [])
    require(isinstance(value, list), key, value, f"must be an array of tables ([[{key}]])")
    return value


def load(map_path: str | Path, dbc_path: str | Path, fmu_path: str | None = None,
         start: dict | None = None) -> Mapping:
    """The mapping file checked against the DBC and the FMU. `fmu_path` and `start` (the
    scenario's) are used where the mapping's [fmu] gives none; with no FMU at all, the native
    quarter car is the plant."""
    from suspension_hil.fmu.model import describe
    from suspension_hil.fmu.native import NATIVE, native_description
    map_path = regular_file(map_path, "map")
    spec = _read(map_path)
    fmu = spec.fmu.path or fmu_path or ""
    if spec.fmu.path and not Path(fmu).is_absolute():
        fmu = str((map_path.parent / fmu).resolve())
    dbc_file, messages = _load_dbc(dbc_path)
    md = describe(fmu, "fmu.path", spec.fmu.interface) if fmu else native_description()
    variables = {v.name: v for v in md.modelVariables}
    who = f"FMU {Path(fmu).name}" if fmu else NATIVE
    _check_side(spec.outputs, "outputs", messages, variables, dbc_file, who,
                ("output", "local"))
    _check_side(spec.inputs, "inputs", messages, variables, dbc_file, who, ("input",))
    for side, entries in (("outputs", spec.outputs), ("inputs", spec.inputs)):
        for i, m in enumerate(entries):
            check_types(md, variables[m.variable], m, messages.get(m.message), f"{side}[{i}]",
                        side == "outputs", who, dbc_file.name)
    sent, received = _check_wiring(spec, md, who, dbc_file.name)
    specs, cycle_s = _message_specs(spec, sent + received, messages, dbc_file)
    start_values = {**(start or {}), **spec.fmu.start}
    for name, value in start_values.items():
        require(name in variables, f"fmu.start.{name}", value,
                f"{who} has no variable {name!r}")
    return Mapping(str(dbc_file.resolve()), str(map_path.resolve()), str(fmu), start_values,
                   spec.outputs, spec.inputs, specs, sent, received, cycle_s,
                   spec.fmu.interface, spec.fmu.substeps)


def _read(map_path: Path) -> MappingFile:
    """The mapping file's tables, each checked as a scenario's sections are."""
    data = load_toml(map_path, "map")
    for key in data:
        require(key in ("fmu", "outputs", "inputs", "messages"), key, data[key],
                "unknown table (known: fmu, outputs, inputs, messages)")
    return MappingFile(
        build(FmuSection, data.get("fmu"), "fmu"),
        tuple(build(SignalMap, e, f"outputs[{i}]") for i, e in enumerate(_entries(data, "outputs"))),
        tuple(build(SignalMap, e, f"inputs[{i}]") for i, e in enumerate(_entries(data, "inputs"))),
        {name: build(MessageSpec, m, f"messages.{name}")
         for name, m in (data.get("messages") or {}).items()})


def _load_dbc(dbc_path: str | Path) -> tuple[Path, dict]:
    import cantools
    dbc_file = regular_file(dbc_path, "dbc")
    try:
        db = cantools.database.load_file(str(dbc_file), strict=True)
    except Exception as err:                 # cantools' parse and strictness errors
        raise ConfigError("dbc", str(dbc_file), f"cantools cannot load it: {err}") from None
    return dbc_file, {m.name: m for m in db.messages}


def _check_wiring(spec: MappingFile, md, who: str, dbc_name: str
                  ) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The messages sent and received; none both, every FMU input driven once, every
    [messages] table about a mapped message."""
    sent = tuple(dict.fromkeys(m.message for m in spec.outputs))
    received = tuple(dict.fromkeys(m.message for m in spec.inputs if m.message))
    both = set(sent) & set(received)
    require(not both, "inputs", sorted(both), "a message the plant sends cannot also drive "
                                              "its inputs")
    driven = [m.variable for m in spec.inputs]
    undriven = [v.name for v in md.modelVariables if v.causality == "input"
                and v.name not in driven]
    require(not undriven, "inputs", undriven, f"{who} inputs that no [[inputs]] "
                                             f"entry drives (map each to a signal of {dbc_name} "
                                             f"or to a source: {', '.join(SOURCES)})")
    twice = sorted({v for v in driven if driven.count(v) > 1})
    require(not twice, "inputs", twice, "an FMU input is driven by one entry only")
    for name in spec.messages:
        require(name in sent or name in received, f"messages.{name}", name,
                "is not mapped in [[outputs]] or [[inputs]]")
    return sent, received


def _message_specs(spec: MappingFile, names: tuple[str, ...], messages: dict, dbc_file: Path
                   ) -> tuple[dict, dict]:
    """Each mapped message's protection (checked against its layout) and cycle time in s."""
    specs, cycle_s = {}, {}
    for name in names:
        ms = spec.messages.get(name, MessageSpec())
        _check_protection(messages[name], ms, spec, dbc_file)
        cycle = ms.cycle_ms if ms.cycle_ms is not None else messages[name].cycle_time
        require(cycle is not None and cycle > 0, f"messages.{name}.cycle_ms", cycle,
                f"{name} has no GenMsgCycleTime in {dbc_file.name}: give cycle_ms")
        specs[name], cycle_s[name] = ms, cycle / 1000.0
    return specs, cycle_s


def _check_side(entries, side, messages, variables, dbc_file, who, causalities) -> None:
    for i, m in enumerate(entries):
        where = f"{side}[{i}]"
        require(m.variable in variables, f"{where}.variable", m.variable,
                f"{who} has no such variable (it has: {', '.join(sorted(variables)[:30])})")
        v = variables[m.variable]
        require(v.causality in causalities, f"{where}.variable", m.variable,
                f"is a {v.causality} of {who}, not an "
                f"{'output' if side == 'outputs' else 'input'}")
        if side == "outputs":
            require(not m.source, f"{where}.source", m.source, "outputs go into signals")
        if m.source:
            continue
        require(m.message in messages, f"{where}.message", m.message,
                f"not in {dbc_file.name} (it has: {', '.join(sorted(messages))})")
        signals = {s.name: s for s in messages[m.message].signals}
        require(m.signal in signals, f"{where}.signal", m.signal,
                f"not in message {m.message} of {dbc_file.name} (it has: "
                f"{', '.join(sorted(signals))})")


def _check_protection(msg, ms: MessageSpec, spec, dbc_file) -> None:
    if ms.e2e != "profile1":
        return
    where = f"messages.{msg.name}"
    signals = {s.name: s for s in msg.signals}
    for role, name, start, length in (("crc", ms.crc, 0, 8), ("counter", ms.counter, 8, 4)):
        require(name in signals, f"{where}.{role}", name,
                f"not a signal of {msg.name} in {dbc_file.name}")
        s = signals[name]
        require(s.start == start and s.length == length and s.byte_order == "little_endian",
                f"{where}.{role}", name, f"profile 1 puts the {role} at bits {start}-"
                f"{start + length - 1} (little endian); {name} is at {s.start}|{s.length}")
    require(not msg.is_extended_frame or msg.frame_id <= 0xFFFF, where, msg.name,
            "profile 1's data ID is 16 bits: this extended ID does not fit")
    mapped = {m.signal for m in (*spec.outputs, *spec.inputs) if m.message == msg.name}
    require(not mapped & {ms.crc, ms.counter}, where, sorted(mapped & {ms.crc, ms.counter}),
            "the CRC and counter are the link's, not the FMU's")


def _signal_values(sig) -> tuple[float, float, float | None]:
    """A signal's physical (low, high, grid step) over its field and its minimum/maximum; the
    step is None for an IEEE float signal."""
    if sig.is_float:
        lo, hi = (-3.4e38, 3.4e38) if sig.length == 32 else (-1.7e308, 1.7e308)
        step = None
    else:
        raw = ((-(2 ** (sig.length - 1)), 2 ** (sig.length - 1) - 1) if sig.is_signed
               else (0, 2 ** sig.length - 1))
        ends = sorted(r * sig.scale + sig.offset for r in raw)
        lo, hi, step = ends[0], ends[1], abs(sig.scale)
    if sig.minimum is not None:
        lo = max(lo, sig.minimum)
    if sig.maximum is not None:
        hi = min(hi, sig.maximum)
    return lo, hi, step


def _integral(x: float) -> bool:
    return abs(x - round(x)) <= 1e-9 * max(1.0, abs(x))


def check_types(md, var, entry: SignalMap, msg, where: str, output: bool, who: str,
                dbc_name: str) -> None:
    """An Integer, Enumeration or Boolean variable and its signal can carry each other's
    values. Real variables need no check: the codec clamps a value to the signal's field."""
    from suspension_hil.fmu.model import type_range
    span = type_range(md, var)
    if span is None:
        return
    kind = f"{var.type} {var.name!r} of {who}"
    if entry.source:
        raise ConfigError(f"{where}.source", entry.source,
                          f"the rig's {entry.source} is a real number: it cannot drive {kind}")
    sig = msg.get_signal_by_name(entry.signal)
    name = f"{msg.name}.{sig.name} of {dbc_name}"
    lo, hi, step = _signal_values(sig)
    a, b = span
    if output:
        # the variable's values a..b, through `signal = v * scale + offset`, onto the signal
        ends = sorted((a * entry.scale + entry.offset, b * entry.scale + entry.offset))
        whence = ("declared" if var.min is not None or var.type == "Boolean"
                  else "its type's: the FMU declares no min/max")
        require(lo - 1e-9 * abs(lo) <= ends[0] and ends[1] <= hi + 1e-9 * abs(hi),
                f"{where}.signal", entry.signal,
                f"{kind} takes {a:g}..{b:g} ({whence}), {ends[0]:g}..{ends[1]:g} through the "
                f"conversion; {name} carries {lo:g}..{hi:g}")
        if step is not None:
            require(_integral(entry.scale / step) and _integral((ends[0] - sig.offset) / step),
                    f"{where}.scale", entry.scale,
                    f"{kind}'s values, times {entry.scale:g} plus {entry.offset:g}, fall off "
                    f"{name}'s grid (steps of {step:g} from {sig.offset:g})")
        if sig.choices:
            require(b - a <= 4096, f"{where}.signal", entry.signal,
                    f"{kind} takes {b - a + 1:g} values: too many to check against the choices "
                    f"of {name}")
            raws = {round((v * entry.scale + entry.offset - sig.offset) / sig.scale)
                    for v in range(int(a), int(b) + 1)}
            missing = sorted(raws - {int(k) for k in sig.choices})
            require(not missing, f"{where}.signal", entry.signal,
                    f"{kind} can send raw values {missing[:8]} that {name} has no choice for "
                    f"(its choices: {sorted(int(k) for k in sig.choices)[:16]})")
        return
    # a received signal drives the variable: `variable = signal * scale + offset`
    require(step is not None, f"{where}.signal", entry.signal,
            f"{name} is a floating-point signal: it cannot drive {kind} (map it to a Real)")
    if sig.choices:
        values = [int(k) * sig.scale + sig.offset for k in sig.choices]
        lo, hi = min(values), max(values)
    ends = sorted((lo * entry.scale + entry.offset, hi * entry.scale + entry.offset))
    require(_integral(step * entry.scale) and _integral(ends[0]), f"{where}.scale", entry.scale,
            f"{name} (steps of {step:g}) times {entry.scale:g} plus {entry.offset:g} gives "
            f"values that are not whole numbers: it cannot drive {kind}")
    require(a <= ends[0] and ends[1] <= b, f"{where}.signal", entry.signal,
            f"{name} gives {ends[0]:g}..{ends[1]:g} through the conversion"
            f"{' (over its choices)' if sig.choices else ''}; {kind} takes {a:g}..{b:g}")
    require(_integral(entry.fail_safe) and a <= entry.fail_safe <= b, f"{where}.fail_safe",
            entry.fail_safe, f"{kind} takes whole values {a:g}..{b:g}")


def convert(entry: SignalMap, value: float) -> float:
    """A mapped value through the entry's unit conversion (NaN stays NaN)."""
    return value * entry.scale + entry.offset if not math.isnan(value) else value
