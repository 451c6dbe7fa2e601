"""The run folder: everything needed to repeat and to judge one run.

scenario.toml (resolved; `hil sim --scenario` on it repeats the run), metrics.json,
traces.npz (one named column per signal), plots/*.png.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import tomli_w

from suspension_hil.runtime.record import plain


def _toml_safe(obj):
    if isinstance(obj, dict):
        return {k: _toml_safe(v) for k, v in obj.items() if v is not None}
    if isinstance(obj, (list, tuple)):
        return [_toml_safe(v) for v in obj]
    return obj


def dumps_json(obj) -> str:
    return json.dumps(plain(obj), indent=2, sort_keys=True)


def write_scenario(out: Path, scenario_dict: dict) -> Path:
    """The resolved scenario as TOML: `--scenario` on it repeats the run."""
    path = Path(out) / "scenario.toml"
    path.write_text(tomli_w.dumps(_toml_safe(scenario_dict)))
    return path


def write_run(out: Path, scenario_dict: dict, metrics: dict, trace, plots: bool = True) -> Path:
    """Write the run folder at `out` (created) and return it."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    write_scenario(out, scenario_dict)
    (out / "metrics.json").write_text(dumps_json(metrics) + "\n")
    np.savez_compressed(out / "traces.npz", **trace.columns())
    if plots:
        from suspension_hil.reports import plots as P
        P.run_plots(trace, out / "plots")
    return out
