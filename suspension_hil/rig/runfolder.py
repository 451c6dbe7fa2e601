"""The run folder: everything needed to repeat and to judge one run.

scenario.toml (resolved; `hil sim --scenario` on it repeats the run), metrics.json,
traces.npz (one named column per signal), plots/*.png.
"""
from __future__ import annotations

from pathlib import Path

import tomli_w

from suspension_hil.runtime.record import save_npz, write_json, write_text


def _toml_safe(obj):
    if isinstance(obj, dict):
        return {k: _toml_safe(v) for k, v in obj.items() if v is not None}
    if isinstance(obj, (list, tuple)):
        return [_toml_safe(v) for v in obj]
    return obj


def write_scenario(out: Path, scenario_dict: dict) -> Path:
    """The resolved scenario as TOML: `--scenario` on it repeats the run."""
    path = Path(out) / "scenario.toml"
    return write_text(path, tomli_w.dumps(_toml_safe(scenario_dict)))


def write_run(out: Path, scenario_dict: dict, metrics: dict, trace, plots: bool = True) -> Path:
    """Write the run folder at `out` (created) and return it."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    write_scenario(out, scenario_dict)
    write_json(out / "metrics.json", metrics)
    save_npz(out / "traces.npz", trace.columns())
    if plots:
        from suspension_hil.reports import plots as P
        P.run_plots(trace, out / "plots")
    return out


