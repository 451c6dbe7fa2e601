"""python-can without asammdf until an MF4 file is asked for.

Where asammdf is installed (the `logs` extra), python-can imports it, and with it pandas, at
`import can`: about 0.5 s and 40 MB in every process (each node, the launcher, the echo peer),
and some 7 s per process in the 13x slower vcan VM, for a format only `--log FILE.mf4` and
`hil replay FILE.mf4` use. `install()` (run by the package's `__init__`) hides asammdf while
python-can's MF4 module loads, and has its reader and writer load it for real when one is made
(`require()`), so an MF4 file works as before, in our code and in a user's (the pytest plugin
puts this package in their test processes): only its first use pays for the import. `import
asammdf` elsewhere finds it as usual.
"""
from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import sys
from types import ModuleType
from typing import Any

MF4_MODULE = "can.io.mf4"


class _HideAsammdf(importlib.abc.Loader):
    """python-can's MF4 module's own loader, run with asammdf looking absent (an ImportError at
    its `import asammdf`, which python-can takes as "MF4 not installed")."""

    def __init__(self, loader: importlib.abc.Loader):
        self.loader = loader

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType | None:
        return self.loader.create_module(spec)

    def exec_module(self, module: ModuleType) -> None:
        hidden = "asammdf" not in sys.modules
        if hidden:
            sys.modules["asammdf"] = None        # type: ignore[assignment]
        try:
            self.loader.exec_module(module)
        finally:
            if hidden and sys.modules.get("asammdf", False) is None:
                del sys.modules["asammdf"]
        if hidden:
            for name in ("MF4Reader", "MF4Writer"):
                cls = getattr(module, name, None)
                if isinstance(cls, type):
                    cls.__init__ = _loading_asammdf_first(cls.__init__)  # type: ignore[misc]


def _loading_asammdf_first(init: Any) -> Any:
    """A reader's or writer's __init__ that loads the MF4 support first (where asammdf is not
    installed at all, python-can's own error follows, as without this module)."""
    def __init__(self: Any, *args: Any, **kwargs: Any) -> None:
        try:
            require()
        except ImportError:
            pass
        init(self, *args, **kwargs)
    return __init__


class _Finder(importlib.abc.MetaPathFinder):
    def find_spec(self, name: str, path: Any = None,
                  target: ModuleType | None = None) -> importlib.machinery.ModuleSpec | None:
        if name != MF4_MODULE or "asammdf" in sys.modules:
            return None
        spec = importlib.machinery.PathFinder.find_spec(name, path)
        if spec is not None and spec.loader is not None:
            spec.loader = _HideAsammdf(spec.loader)
        return spec


def install() -> None:
    """Before python-can loads (a no-op once it has, or when already installed)."""
    if MF4_MODULE not in sys.modules and not any(isinstance(f, _Finder) for f in sys.meta_path):
        sys.meta_path.insert(0, _Finder())


def require() -> None:
    """python-can's MF4 reader and writer usable; ImportError if asammdf is not installed."""
    import asammdf  # noqa: F401
    module = sys.modules.get(MF4_MODULE)
    if module is not None and getattr(module, "asammdf", None) is None:
        importlib.reload(module)       # its classes, already in python-can's tables, see it now
