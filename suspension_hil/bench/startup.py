"""How long a user waits for the command line, as whole new processes beside `python -c "import
control"` timed in the same rounds (hosts differ 3-4x; the ratio is what holds).

Timed, each as a new process from its start to its exit, in interleaved rounds:
- `hil --help`;
- `hil sim --duration 10` warm: its designs in the cache (suspension_hil.designs) and numba's
  compiled kernel on disk, as on every run after the first;
- `hil sim --duration 10` designing anew: an empty design cache (a new folder each time), so
  the run imports python-control and scipy and designs, as the first run of a new vehicle does.
One untimed run first fills numba's cache, so no compilation lands in a measurement.
"""
from __future__ import annotations

import os
import statistics
import subprocess
import sys
import tempfile
import time

TARGETS = {"sim_vs_import_control": 0.5, "help_vs_import_control": 0.3}
SIM = ["-m", "suspension_hil.cli", "sim", "--duration", "10"]


def _wall(args: list[str], env: dict | None = None) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, *args], check=True, stdout=subprocess.DEVNULL,
                   env={**os.environ, **(env or {})}, timeout=600)
    return time.perf_counter() - t0


def startup(rounds: int = 5) -> dict:
    _wall(SIM)                                   # numba's cache and the designs filled
    walls: dict[str, list[float]] = {"import_control": [], "help": [], "sim_warm": [],
                                     "sim_new_design": []}
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(rounds):
            walls["import_control"].append(_wall(["-c", "import control"]))
            walls["help"].append(_wall(["-m", "suspension_hil.cli", "--help"]))
            walls["sim_warm"].append(_wall(SIM))
            walls["sim_new_design"].append(
                _wall(SIM, {"SUSPENSION_HIL_CACHE": os.path.join(tmp, str(i))}))
    median = {k: statistics.median(v) for k, v in walls.items()}
    ref = median["import_control"]
    ratios = {"sim_vs_import_control": median["sim_warm"] / ref,
              "help_vs_import_control": median["help"] / ref,
              "sim_new_design_vs_import_control": median["sim_new_design"] / ref}
    return {"rounds": rounds, "wall_s": walls, "median_s": median, "ratios": ratios,
            "targets": {k: ratios[k] <= v for k, v in TARGETS.items()}}


def report(s: dict) -> list[str]:
    m, r = s["median_s"], s["ratios"]
    rows = [("`python -c \"import control\"` (the yardstick)", m["import_control"], 1.0, ""),
            ("`hil --help`", m["help"], r["help_vs_import_control"], "≤ 0.3×"),
            ("`hil sim --duration 10`, designs cached", m["sim_warm"],
             r["sim_vs_import_control"], "≤ 0.5×"),
            ("`hil sim --duration 10`, designing anew", m["sim_new_design"],
             r["sim_new_design_vs_import_control"], "")]
    lines = ["## Start-up, whole processes", "",
             f"Medians of {s['rounds']} interleaved rounds (numba's cache filled first).", "",
             "| command | wall s | × import control | target |", "|---|---|---|---|"]
    lines += [f"| {name} | {wall:.2f} | {ratio:.2f} | {target} |"
              for name, wall, ratio, target in rows]
    met = ", ".join(f"{k.replace('_vs_import_control', '')} **{'met' if ok else 'missed'}**"
                    for k, ok in s["targets"].items())
    return lines + ["", f"Targets: {met}.", ""]
