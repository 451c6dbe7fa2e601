"""Read configuration once, validate it, freeze it.

Every section of a scenario is a frozen dataclass. `build(cls, mapping, where)` turns a plain
mapping (from TOML or the command line) into one, rejecting unknown keys and wrong types with
a `ConfigError` that names the dotted field and the offending value. Range checks live in each
dataclass's `__post_init__` and use `require`, so their errors look the same.
"""
from __future__ import annotations

import dataclasses
import functools
import math
import os
import stat
import tomllib
import types
import typing
from pathlib import Path
from typing import Any, Mapping


class ConfigError(ValueError):
    """A configuration value is wrong; the message names the field and the value."""

    def __init__(self, field: str, value: Any, why: str):
        self.field, self.value, self.why = field, value, why
        super().__init__(f"{field} = {value!r}: {why}")


def require(ok: bool, field: str, value: Any, why: str) -> None:
    """Raise `ConfigError(field, value, why)` unless `ok`."""
    if not ok:
        raise ConfigError(field, value, why)


def finite(field: str, value: float, *, positive: bool = False, nonneg: bool = False) -> None:
    """Check that a number is finite (and positive or non-negative when asked)."""
    require(isinstance(value, (int, float)) and not isinstance(value, bool),
            field, value, "must be a number")
    require(math.isfinite(value), field, value, "must be finite")
    if positive:
        require(value > 0, field, value, "must be > 0")
    if nonneg:
        require(value >= 0, field, value, "must be >= 0")


def within(field: str, value: float, lo: float, hi: float, unit: str, *,
           open_low: bool = False) -> None:
    """A physical setting: a finite number in [lo, hi] (or (lo, hi] with `open_low`) of `unit`.
    The bounds are generous for any road vehicle; they keep out what overflows the models."""
    finite(field, value)
    ok = (lo < value if open_low else lo <= value) and value <= hi
    require(ok, field, value, f"must be within {'(' if open_low else '['}{lo:g}, {hi:g}] {unit}")


MAX_RATE_HZ = 100_000.0


def loop_rate(field: str, rate_hz: float) -> None:
    """A loop rate must be a finite number from 1 Hz to 100 kHz."""
    finite(field, rate_hz)
    require(rate_hz >= 1.0, field, rate_hz, "must be at least 1 Hz")
    require(rate_hz <= MAX_RATE_HZ, field, rate_hz, f"must be at most {MAX_RATE_HZ:g} Hz")


def _coerce(tp: Any, value: Any, field: str) -> Any:
    origin = typing.get_origin(tp)
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        return build(tp, value, field)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        return _coerce(inner[0], value, field)
    if origin is tuple:
        require(isinstance(value, (list, tuple)), field, value, "must be a list")
        (item, *_rest) = typing.get_args(tp)
        return tuple(_coerce(item, v, f"{field}[{i}]") for i, v in enumerate(value))
    if tp is float:
        require(isinstance(value, (int, float)) and not isinstance(value, bool),
                field, value, "must be a number")
        return float(value)
    if tp is int:
        require(isinstance(value, int) and not isinstance(value, bool), field, value,
                "must be an integer")
        return value
    if tp is bool:
        require(isinstance(value, bool), field, value, "must be true or false")
        return value
    if tp is str:
        require(isinstance(value, str), field, value, "must be a string")
        return value
    return value


@functools.lru_cache(maxsize=None)
def _schema(cls: type) -> tuple[dict[str, Any], dict[str, dataclasses.Field[Any]]]:
    """A dataclass's field types and init fields, once per class: get_type_hints compiles
    every string annotation anew on each call (1.3 of a scenario's 1.8 ms to resolve, and
    a campaign resolves a scenario per point)."""
    return typing.get_type_hints(cls), {f.name: f for f in dataclasses.fields(cls) if f.init}


def build(cls: type, mapping: Mapping[str, Any] | None, where: str = "") -> Any:
    """Make the frozen dataclass `cls` from `mapping`; unknown keys are an error."""
    mapping = {} if mapping is None else mapping
    prefix = f"{where}." if where else ""
    if dataclasses.is_dataclass(mapping):
        return mapping
    require(isinstance(mapping, Mapping), where or cls.__name__, mapping, "must be a table")
    hints, fields = _schema(cls)
    for key in mapping:
        require(key in fields, f"{prefix}{key}", mapping[key],
                f"unknown key (known: {', '.join(sorted(fields))})")
    for name, f in fields.items():
        require(name in mapping or f.default is not dataclasses.MISSING
                or f.default_factory is not dataclasses.MISSING, f"{prefix}{name}", None,
                "missing: it has no default")
    kwargs = {k: _coerce(hints[k], v, f"{prefix}{k}") for k, v in mapping.items()}
    try:
        return cls(**kwargs)
    except ConfigError as err:
        if where and not err.field.startswith(prefix):
            raise ConfigError(prefix + err.field, err.value, err.why) from None
        raise


def as_dict(obj: Any) -> dict[str, Any]:
    """The dataclass as plain data (for JSON and TOML records of a run)."""
    return dataclasses.asdict(obj)


MAX_INPUT_BYTES = 16 << 20       # a scenario, faults or key file: far beyond any real one


def regular_file(path: str | Path, what: str) -> Path:
    """An input file that is a regular file of sane size: a FIFO would block the read, a device
    (/dev/zero) never end it; either is a `ConfigError` naming `what`."""
    p = Path(path)
    require(str(path) != "", what, str(path), "is empty: name a file")
    try:
        st = p.stat()
    except OSError as err:
        raise ConfigError(what, str(p), f"cannot be read ({err.strerror})") from None
    require(stat.S_ISREG(st.st_mode), what, str(p),
            "is not a regular file (a folder, a FIFO or a device cannot be read as one)")
    require(st.st_size <= MAX_INPUT_BYTES, what, str(p),
            f"is {st.st_size} bytes; at most {MAX_INPUT_BYTES} are read")
    return p


def load_toml(path: str | Path, what: str = "scenario") -> dict[str, Any]:
    """Read a TOML file; an unreadable or malformed file is a `ConfigError` naming it."""
    p = regular_file(path, what)
    try:
        with p.open("rb") as fh:
            return tomllib.load(fh)
    except OSError as err:
        raise ConfigError(what, str(p), f"cannot be read ({err.strerror})") from None
    except UnicodeDecodeError as err:
        raise ConfigError(what, str(p), f"is not UTF-8 text (byte 0x{err.object[err.start]:02x} "
                                        f"at offset {err.start})") from None
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(what, str(p), f"is not valid TOML ({err})") from None


def output_folder(path: str | Path, field: str = "out") -> Path:
    """A folder to write into: it may exist as a folder, never as a file, and its nearest
    existing folder must take writing (a read-only file system, say, is found here)."""
    require(str(path).strip() != "", field, str(path), "is empty: name a folder")
    p = Path(path)
    require(not p.exists() or p.is_dir(), field, str(p), "is a file, not a folder")
    for parent in (p, *p.parents):
        if parent.exists():
            require(parent.is_dir(), field, str(p), f"{parent} is a file, not a folder")
            require(os.access(parent, os.W_OK | os.X_OK) and not _read_only_fs(parent), field,
                    str(p), f"{parent} cannot be written")
            break
    return p


def output_file(path: str | Path, field: str) -> Path:
    """A file to write after a run (JUnit XML, say), checked before it: its folder exists and
    takes writing, and the path is no folder; nothing is left behind by the check."""
    require(str(path).strip() != "", field, str(path), "is empty: name a file")
    p = Path(path)
    require(not p.is_dir(), field, str(p), "is a folder, not a file")
    require(p.parent.is_dir(), field, str(p), f"its folder {p.parent} does not exist")
    existed = p.exists()
    try:
        with open(p, "a"):
            pass
    except OSError as err:
        raise ConfigError(field, str(p), f"cannot be written ({err.strerror})") from None
    if not existed:
        p.unlink(missing_ok=True)
    return p


def _read_only_fs(path: Path) -> bool:
    try:
        return bool(os.statvfs(path).f_flag & os.ST_RDONLY)
    except OSError:
        return False
