"""Read configuration once, validate it, freeze it.

Every section of a scenario is a frozen dataclass. `build(cls, mapping, where)` turns a plain
mapping (from TOML or the command line) into one, rejecting unknown keys and wrong types with
a `ConfigError` that names the dotted field and the offending value. Range checks live in each
dataclass's `__post_init__` and use `require`, so their errors look the same.
"""
from __future__ import annotations

import dataclasses
import math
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


def loop_rate(field: str, rate_hz: float) -> None:
    """A loop rate must be a finite number of at least 1 Hz."""
    finite(field, rate_hz)
    require(rate_hz >= 1.0, field, rate_hz, "must be at least 1 Hz")


def _coerce(tp: Any, value: Any, field: str) -> Any:
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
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


def build(cls: type, mapping: Mapping[str, Any] | None, where: str = "") -> Any:
    """Make the frozen dataclass `cls` from `mapping`; unknown keys are an error."""
    mapping = {} if mapping is None else mapping
    prefix = f"{where}." if where else ""
    if dataclasses.is_dataclass(mapping):
        return mapping
    require(isinstance(mapping, Mapping), where or cls.__name__, mapping, "must be a table")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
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


def as_dict(obj: Any) -> dict:
    """The dataclass as plain data (for JSON and TOML records of a run)."""
    return dataclasses.asdict(obj)


def load_toml(path: str | Path, what: str = "scenario") -> dict:
    """Read a TOML file; an unreadable or malformed file is a `ConfigError` naming it."""
    p = Path(path)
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
    """A folder to write into: it may exist as a folder, never as a file."""
    p = Path(path)
    require(not p.exists() or p.is_dir(), field, str(p), "is a file, not a folder")
    for parent in p.parents:
        if parent.exists():
            require(parent.is_dir(), field, str(p), f"{parent} is a file, not a folder")
            break
    return p
