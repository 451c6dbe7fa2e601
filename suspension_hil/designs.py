"""Designs computed once: the numeric design steps (matrix exponentials, Riccati equations,
python-control's LQR and Kalman designs, the Wk filter's sections) cached on disk.

Each cached function is pure: its result depends on its arguments, on the source file that
defines it and on the versions of numpy, scipy and python-control, and the key holds all of
them (a SHA-256 of their exact bytes: floats bit for bit). A run that needs no new design so
reads a few small `.npz` files and imports neither python-control nor scipy.signal (together
~1 s of a `hil sim` that simulates for a few ms; numba still brings scipy.linalg's BLAS).

The folder is `$SUSPENSION_HIL_CACHE` (`off`: no cache), else `$XDG_CACHE_HOME/suspension-hil/
designs`, else `~/.cache/suspension-hil/designs`. An entry is written whole (a temporary file
linked into place) and the first writer wins, so campaign workers may fill it at once and all
use one design; an unreadable entry is designed anew, an unwritable folder means designing
in every process, never an error. A process keeps what it has read or designed (the last
MEMO_ENTRIES designs) and reads no file twice: a short `hil sim` spent 4 of its 6 ms reading
its seven designs.
"""
from __future__ import annotations

import dataclasses
import functools
import hashlib
import io
import os
import sys
import tempfile
from pathlib import Path
from typing import Any, Callable, TypeVar

import numpy as np

_VERSIONS: str | None = None
_SOURCES: dict[str, bytes] = {}


def cache_folder() -> Path | None:
    """Where designs are kept, or None when caching is off."""
    env = os.environ
    return _folder(env.get("SUSPENSION_HIL_CACHE"), env.get("XDG_CACHE_HOME"), env.get("HOME"))


@functools.lru_cache(maxsize=8)
def _folder(cache: str | None, xdg: str | None, home: str | None) -> Path | None:
    if cache:
        return None if cache.lower() == "off" else Path(cache) / "designs"
    base = xdg or (Path(home) if home else Path.home()) / ".cache"
    return Path(base) / "suspension-hil" / "designs"


def _dist_version(dist: str) -> str:
    """An installed distribution's version from its `NAME-VERSION.dist-info` folder name, the
    first on sys.path (importlib.metadata says the same and costs 23 ms to import here)."""
    prefix = f"{dist}-"
    for entry in sys.path:
        try:
            names = os.listdir(entry or ".")
        except OSError:
            continue
        for name in names:
            if name.startswith(prefix) and name.endswith(".dist-info"):
                return name[len(prefix):-len(".dist-info")]
    from importlib import metadata              # an egg or an unusual layout
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return "none"


def _versions() -> str:
    global _VERSIONS
    if _VERSIONS is None:
        _VERSIONS = ";".join(f"{d}={_dist_version(d)}" for d in ("numpy", "scipy", "control"))
    return _VERSIONS


def _source(module: str) -> bytes:
    """The bytes of the file that defines a cached function: a changed design is a new key."""
    if module not in _SOURCES:
        path = getattr(sys.modules.get(module), "__file__", None)
        _SOURCES[module] = Path(path).read_bytes() if path else module.encode()
    return _SOURCES[module]


def _feed(h: Any, value: Any) -> None:
    """Hash `value` exactly: arrays by dtype, shape and bytes, floats by their bits."""
    if isinstance(value, np.ndarray):
        a = np.ascontiguousarray(value)
        h.update(f"nd{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
    elif isinstance(value, bool) or value is None:
        h.update(repr(value).encode())
    elif isinstance(value, (int, np.integer)):
        h.update(f"i{int(value)}".encode())
    elif isinstance(value, (float, np.floating)):
        h.update(f"f{float(value).hex()}".encode())
    elif isinstance(value, str):
        h.update(f"s{len(value)}:{value}".encode())
    elif isinstance(value, (tuple, list)):
        h.update(f"t{len(value)}(".encode())
        for v in value:
            _feed(h, v)
        h.update(b")")
    elif isinstance(value, dict):
        h.update(f"d{len(value)}(".encode())
        for k in sorted(value):
            _feed(h, k)
            _feed(h, value[k])
        h.update(b")")
    elif dataclasses.is_dataclass(value):
        h.update(f"c{type(value).__qualname__}(".encode())
        for f in dataclasses.fields(value):
            _feed(h, f.name)
            _feed(h, getattr(value, f.name))
        h.update(b")")
    else:
        raise TypeError(f"cannot key a design on a {type(value).__name__}")


def key(fn: Callable[..., Any], args: tuple[Any, ...], kwargs: dict[str, Any]) -> str:
    h = hashlib.sha256()
    h.update(f"{fn.__module__}.{fn.__qualname__};{_versions()};".encode())
    h.update(hashlib.sha256(_source(fn.__module__)).digest())
    _feed(h, list(args))
    _feed(h, dict(kwargs))
    return h.hexdigest()


Design = Any                                 # an ndarray or a tuple of them


def _encode(result: Design) -> bytes:
    arrays = ({"single": result} if isinstance(result, np.ndarray)
              else {f"r{i}": r for i, r in enumerate(result)})
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    return buffer.getvalue()


def _decode(data: bytes) -> Design:
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        if "single" in z.files:
            return z["single"]
        return tuple(z[f"r{i}"] for i in range(len(z.files)))


def _store(path: Path, data: bytes) -> bytes:
    """Keep `data` at `path` unless another process stored it first; return what is kept.
    First writer wins, so every process that asks uses one and the same design."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        try:
            os.link(tmp, path)
        except FileExistsError:
            data = path.read_bytes()
    finally:
        Path(tmp).unlink(missing_ok=True)
    return data


F = TypeVar("F", bound=Callable[..., Any])


def cached(fn: F) -> F:
    """Cache a pure function returning an array or a tuple of arrays (module docstring).

    What it returns is always the stored form read back (a fresh design too), so a run that
    designs and a run that reads the cache compute with the very same arrays, memory layout
    included (a Fortran-ordered gain read back C-ordered changed a rig's commands in the last
    bits within 150 cycles)."""
    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Design:
        folder = cache_folder()
        if folder is None:
            return _decode(_encode(fn(*args, **kwargs)))
        path = folder / f"{fn.__name__}-{key(fn, args, kwargs)[:40]}.npz"
        kept = _MEMO.get(path)
        if kept is None:
            kept = _MEMO[path] = _read_or_design(path, fn, args, kwargs)
            while len(_MEMO) > MEMO_ENTRIES:
                del _MEMO[next(iter(_MEMO))]
        return _copy(kept)

    return wrapper  # type: ignore[return-value]


MEMO_ENTRIES = 512      # designs a process keeps read (a few KiB each): a sweep's points
_MEMO: dict[Path, Design] = {}


def forget() -> None:
    """Drop the designs this process has read (it then reads the folder again, as a new
    process would)."""
    _MEMO.clear()


def _copy(design: Design) -> Design:
    """A caller's own copy (a design is small; the memo's stays as stored)."""
    if isinstance(design, np.ndarray):
        return design.copy(order="K")             # the layout too (see `cached`)
    return tuple(a.copy(order="K") for a in design)


def _read_or_design(path: Path, fn: Callable[..., Any], args: tuple[Any, ...],
                    kwargs: dict[str, Any]) -> Design:
    """The stored design at `path`, designed and stored first where there is none."""
    unreadable = False
    try:
        return _decode(path.read_bytes())
    except FileNotFoundError:
        pass                                  # not there yet: design it
    except (OSError, ValueError, KeyError, EOFError):
        unreadable = True                     # a broken entry: design it, replace it
    data = _encode(fn(*args, **kwargs))
    try:
        if unreadable:
            path.unlink(missing_ok=True)
        data = _store(path, data)
    except OSError:
        pass                                  # a read-only home: design in every process
    return _decode(data)


@cached
def expm(M: np.ndarray) -> np.ndarray:
    from scipy.linalg import expm as scipy_expm
    return np.asarray(scipy_expm(M))


@cached
def solve_discrete_are(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray,
                       s: np.ndarray | None = None) -> np.ndarray:
    from scipy.linalg import solve_discrete_are as scipy_dare
    return np.asarray(scipy_dare(A, B, Q, R, s=s))
