"""A plant FMU mapped onto any DBC: which signal each FMU output is sent in, which received
signal (or which of the rig's own sources) drives each FMU input, and how each message is
protected. The mapping is data (TOML), checked against both sides before any run.

    [fmu]                         # optional: else [plant] fmu / --plant-fmu
    path = "model.fmu"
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
`ConfigError` naming the field and both sides.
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
    fmu: str
    start: dict
    outputs: tuple[SignalMap, ...]
    inputs: tuple[SignalMap, ...]
    messages: dict                   # name -> MessageSpec, for every mapped message
    sent: tuple[str, ...]            # messages the plant sends, in order
    received: tuple[str, ...]        # messages it receives
    cycle_s: dict                    # message -> cycle time, s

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
    scenario's) are used where the mapping's [fmu] gives none."""
    import cantools
    from suspension_hil.fmu.model import describe
    map_path = regular_file(map_path, "map")
    data = load_toml(map_path, "map")
    for key in data:
        require(key in ("fmu", "outputs", "inputs", "messages"), key, data[key],
                "unknown table (known: fmu, outputs, inputs, messages)")
    spec = MappingFile(
        build(FmuSection, data.get("fmu"), "fmu"),
        tuple(build(SignalMap, e, f"outputs[{i}]") for i, e in enumerate(_entries(data, "outputs"))),
        tuple(build(SignalMap, e, f"inputs[{i}]") for i, e in enumerate(_entries(data, "inputs"))),
        {name: build(MessageSpec, m, f"messages.{name}")
         for name, m in (data.get("messages") or {}).items()})
    fmu = spec.fmu.path or fmu_path
    require(bool(fmu), "fmu.path", fmu, "no FMU: give [fmu] path in the mapping or "
                                        "[plant] fmu / --plant-fmu")
    if spec.fmu.path and not Path(fmu).is_absolute():
        fmu = str((map_path.parent / fmu).resolve())
    dbc_file = regular_file(dbc_path, "dbc")
    try:
        db = cantools.database.load_file(str(dbc_file), strict=True)
    except Exception as err:                 # cantools' parse and strictness errors
        raise ConfigError("dbc", str(dbc_file), f"cantools cannot load it: {err}") from None
    md = describe(fmu, "fmu.path")
    variables = {v.name: v for v in md.modelVariables}
    messages = {m.name: m for m in db.messages}
    _check_side(spec.outputs, "outputs", messages, variables, dbc_file, fmu,
                ("output", "local"))
    _check_side(spec.inputs, "inputs", messages, variables, dbc_file, fmu, ("input",))
    sent = tuple(dict.fromkeys(m.message for m in spec.outputs))
    received = tuple(dict.fromkeys(m.message for m in spec.inputs if m.message))
    both = set(sent) & set(received)
    require(not both, "inputs", sorted(both), "a message the plant sends cannot also drive "
                                              "its inputs")
    driven = {m.variable for m in spec.inputs}
    undriven = [v.name for v in md.modelVariables if v.causality == "input"
                and v.name not in driven]
    require(not undriven, "inputs", undriven, f"FMU {Path(fmu).name} inputs that no [[inputs]] "
                                             f"entry drives (map each to a signal of {dbc_file.name} "
                                             f"or to a source: {', '.join(SOURCES)})")
    twice = [v for v in driven if [m.variable for m in spec.inputs].count(v) > 1]
    require(not twice, "inputs", sorted(twice), "an FMU input is driven by one entry only")
    for name in spec.messages:
        require(name in sent or name in received, f"messages.{name}", name,
                "is not mapped in [[outputs]] or [[inputs]]")
    specs, cycle_s = {}, {}
    for name in sent + received:
        ms = spec.messages.get(name, MessageSpec())
        _check_protection(messages[name], ms, spec, dbc_file)
        cycle = ms.cycle_ms if ms.cycle_ms is not None else messages[name].cycle_time
        require(cycle is not None and cycle > 0, f"messages.{name}.cycle_ms", cycle,
                f"{name} has no GenMsgCycleTime in {dbc_file.name}: give cycle_ms")
        specs[name], cycle_s[name] = ms, cycle / 1000.0
    start_values = {**(start or {}), **spec.fmu.start}
    for name, value in start_values.items():
        require(name in variables, f"fmu.start.{name}", value,
                f"FMU {Path(fmu).name} has no variable {name!r}")
    return Mapping(str(dbc_file.resolve()), str(map_path.resolve()), str(fmu), start_values,
                   spec.outputs, spec.inputs, specs, sent, received, cycle_s)


def _check_side(entries, side, messages, variables, dbc_file, fmu, causalities) -> None:
    for i, m in enumerate(entries):
        where = f"{side}[{i}]"
        require(m.variable in variables, f"{where}.variable", m.variable,
                f"FMU {Path(fmu).name} has no such variable")
        v = variables[m.variable]
        require(v.causality in causalities, f"{where}.variable", m.variable,
                f"is a {v.causality} of FMU {Path(fmu).name}, not an "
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
        # FMU variables are Real here (fmu.model refuses the other types), so any signal takes
        # one: the codec clamps it to the signal's range and field, choices are raw values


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


def convert(entry: SignalMap, value: float) -> float:
    """A mapped value through the entry's unit conversion (NaN stays NaN)."""
    return value * entry.scale + entry.offset if not math.isnan(value) else value
