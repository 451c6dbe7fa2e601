"""One registry of control laws: the built-in ones and users' plugin laws are found alike.

A built-in law is a builder in controller_rt.builtin_laws (in the order that numbers them:
`CmdLaw` on the bus is the index, and the DBC's value table names them); `@law(name)` adds
one more from elsewhere, after them; a plugin law is an entry point of `suspension_hil.laws` (controller_rt.plugins). Both
build from the same `Design` and give an object of the same contract, `controller_rt.laws.Law`.
`find(name)` is the one lookup everything uses: the scenario's check, `build_controller`, the
command line's list.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

from controller_rt import builtin_laws, plugins
from controller_rt.builtin_laws import Design

__all__ = ["Design", "LawEntry", "law", "builtin", "find", "known"]


@dataclass(frozen=True)
class LawEntry:
    name: str
    build: Callable[[Design], Any]   # -> a controller_rt.laws.Law
    preview: bool = False            # reads the preview sensor (controller_rt.laws.PreviewLaw)
    plugin: bool = False


Builder = Callable[[Design], Any]
_BUILTIN: dict[str, LawEntry] = {name: LawEntry(name, build, preview)
                                  for name, build, preview in builtin_laws.BUILDERS}


def law(name: str, *, preview: bool = False) -> Callable[[Builder], Builder]:
    """Register the decorated `build(design) -> Law` as the law `name`, after the others."""
    def register(build: Builder) -> Builder:
        if name in _BUILTIN:
            raise ValueError(f"a built-in law {name!r} is registered already")
        _BUILTIN[name] = LawEntry(name, build, preview)
        return build
    return register


def builtin() -> tuple[LawEntry, ...]:
    """The built-in laws, in the order that numbers them (CmdLaw)."""
    return tuple(_BUILTIN.values())


def find(name: str) -> LawEntry | None:
    """The law called `name`: a built-in one, else an installed plugin (None: no such law)."""
    for entry in builtin():
        if entry.name == name:
            return entry
    if name not in plugins.available():      # looking plugins up costs a few ms
        return None

    def build(d: Design) -> Any:
        context = plugins.LawContext(d.dt, d.cfg.params, d.model, d.cfg.force_limit_n,
                                     d.cfg.options)
        return plugins.load(name, context, "controller.law")
    return LawEntry(name, build, plugin=True)


def known() -> tuple[str, ...]:
    """Every law's name: the built-in ones, then the installed plugins'."""
    return (*(e.name for e in builtin()), *plugins.available())
