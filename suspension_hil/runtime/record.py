"""Per-cycle records of a node: named columns preallocated once, written once at the end.

The loop only stores floats into arrays it already has (no allocation, no I/O); `save` writes
the rows filled so far, through a temporary file and a rename, so a reader never sees half a
file, whether the run ended normally or by a signal."""
from __future__ import annotations

import dataclasses
import json
import math
import os
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np


class Columns:
    """Named columns of `capacity` rows, each a row of one table, so that a cycle's values go
    in with one numpy call (`put`) rather than one store a column (the plant's 22 stores took
    4.3 µs a cycle here, one put 2.4-3.9 µs)."""

    def __init__(self, capacity: int, names: tuple[str, ...]):
        self.capacity = capacity
        self.table = np.full((len(names), capacity), np.nan)
        self.arrays: dict[str, np.ndarray] = {name: self.table[j]
                                              for j, name in enumerate(names)}
        self.rows = 0

    def __getitem__(self, name: str) -> np.ndarray:
        return self.arrays[name]

    def put(self, row: int, values: tuple[Any, ...]) -> None:
        """Row `row` of the first len(values) columns, in the order they were named."""
        self.table[:len(values), row] = values

    def save(self, path: Path) -> Path:
        return save_npz(path, {k: v[:self.rows] for k, v in self.arrays.items()})


def _atomically(path: Path, suffix: str, write: Callable[[Path], Any]) -> Path:
    """`write(tmp)`, then rename tmp to `path`: a reader never sees half a file, and a write
    that fails (a full disk) leaves no temporary file behind."""
    path = Path(path)
    tmp = path.with_name(path.name + suffix)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def save_npz(path: Path, columns: Mapping[str, Any]) -> Path:
    """Named columns as a compressed .npz, written atomically."""
    return _atomically(path, ".tmp.npz", lambda tmp: np.savez_compressed(tmp, **columns))


def plain(obj: Any) -> Any:
    """Plain JSON data: NumPy scalars unwrapped, NaN and inf as None, an object that has a
    `to_dict` (a run's typed outcome, rig.outcome) as that, another dataclass field by field."""
    if hasattr(obj, "to_dict") and not isinstance(obj, type):
        return plain(obj.to_dict())
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, dict):
        return {str(k): plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [plain(v) for v in obj]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def dumps_json(obj: Any) -> str:
    """Plain JSON text (NaN/inf as null), keys sorted, indented."""
    return json.dumps(plain(obj), indent=2, sort_keys=True)


def write_text(path: Path, text: str) -> Path:
    """Write through a temporary file and a rename: a reader never sees half a file."""
    return _atomically(path, ".tmp", lambda tmp: tmp.write_text(text))


def write_json(path: Path, obj: Any) -> Path:
    """JSON with NaN/inf as null, written atomically."""
    return write_text(path, dumps_json(obj) + "\n")
