"""What a node's step costs: the plant's cycle and the controller's step, per law, called as the
real-time nodes call them (a 1 ms sleep before each, so the caches are as cold as in the loop;
thread CPU time, so a preemption does not count), in this checkout and, given `against`, in
another one (the Python objects of an earlier revision), in alternating rounds of new
processes. The target (issue 25): the compiled step at most 0.25x the objects' for the same
step, the medians' ratio in one run.

Only the interface both revisions share is used (Plant(...).cycle, build_controller(...).step),
so the same program times either.
"""
from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

TARGET = 0.25
LAWS = ("passive", "lqr", "fapismc-paper", "fapismc-designed", "lqr-preview", "fapismc-preview")
_PROGRAM = r"""
import json, sys, time
root, laws, cycles = sys.argv[1], json.loads(sys.argv[2]), int(sys.argv[3])
if root:
    sys.path.insert(0, root)
import numpy as np
from controller_rt.controller import build_controller
from plant_rt.plant import Plant
from suspension_hil.scenario import resolve
try:
    from suspension_hil import kernel
    kernel.warm_plant(), kernel.warm_controller()
except (ImportError, AttributeError):
    pass                                   # a revision without the kernel
cpu = time.thread_time_ns
out = {}
def nothing(x):
    return x
for law in laws:
    s = resolve({"run": {"duration_s": (cycles + 200) / 1000.0, "seed": 1},
                 "plant": {"road": "iso8608:C", "preview": {"enabled": law.endswith("preview")}},
                 "controller": {"law": law}})
    plant, ctrl = Plant(s.plant, s.run.seed, s.steps), build_controller(s.controller)
    times = np.empty((3, cycles))
    command = 0.0
    for k in range(-200, cycles):          # 200 cycles untimed: the preview buffer filled
        time.sleep(0.001)
        t0 = cpu()
        sample = plant.cycle(command)
        t1 = cpu()
        command = ctrl.step(sample.measured, sample.preview, sample.speed).force
        t2 = cpu()
        time.sleep(0.001)
        t3 = cpu()
        nothing(command)                   # the clock's and a call's own cost, as cold
        t4 = cpu()
        if k >= 0:
            times[:, k] = t1 - t0, t2 - t1, t4 - t3
    floor = float(np.median(times[2])) / 1e3
    out[law] = {"plant_us": float(np.median(times[0])) / 1e3 - floor,
                "controller_us": float(np.median(times[1])) / 1e3 - floor,
                "floor_us": floor}
print(json.dumps(out))
"""


def _run(root: str, cycles: int) -> dict:
    r = subprocess.run([sys.executable, "-c", _PROGRAM, root, json.dumps(LAWS), str(cycles)],
                       capture_output=True, text=True, timeout=1800,
                       cwd=root or os.getcwd())
    if r.returncode != 0:
        raise RuntimeError(f"the step benchmark failed in {root or 'this checkout'}: "
                           f"{r.stderr[-2000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def node_steps(cycles: int = 2000, rounds: int = 2, against: str | None = None) -> dict:
    """Median µs per call (of the rounds' medians) per law and node, here and `against`."""
    runs: dict[str, list[dict]] = {"compiled": [], "objects": []}
    for _ in range(rounds):
        runs["compiled"].append(_run("", cycles))
        if against:
            runs["objects"].append(_run(os.path.abspath(against), cycles))
    res: dict = {"cycles": cycles, "rounds": rounds, "against": against, "target": TARGET}
    for name, rs in runs.items():
        if rs:
            res[name] = {law: {k: statistics.median(r[law][k] for r in rs) for k in rs[0][law]}
                         for law in LAWS}
    if against:
        res["ratio"] = {law: {node: res["compiled"][law][f"{node}_us"]
                              / res["objects"][law][f"{node}_us"]
                              for node in ("plant", "controller")} for law in LAWS}
        res["met"] = {law: all(v <= TARGET for v in r.values()) for law, r in res["ratio"].items()}
    return res


def _floor(s: dict) -> str:
    floors = [v["floor_us"] for runs in ("compiled", "objects") for v in s.get(runs, {}).values()]
    return f"{min(floors):.1f}–{max(floors):.1f}"


def run(out: Path, quick: bool = False, against: str | None = None) -> dict:
    """node_steps with the host and its load, written as steps.json and steps.md in `out`."""
    from suspension_hil.bench.suite import machine
    from suspension_hil.runtime.record import write_json, write_text
    m = machine()
    s = node_steps(500 if quick else 2000, 1 if quick else 2, against)
    m["load_average_end"] = list(os.getloadavg())
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "steps.json", {"machine": m, **s})
    loads = [" ".join(f"{x:.2f}" for x in m[k]) for k in ("load_average", "load_average_end")]
    write_text(out / "steps.md", "\n".join(
        ["# Benchmarks: a node's step", "",
         f"{m['started']}; {m['cpu']}, {m['cores']} cores; load average {loads[0]} at the "
         f"start, {loads[1]} at the end. Regenerate with `hil bench --steps"
         f"{' --steps-against ' + str(against) if against else ''} --out DIR`.", "",
         *report(s)]))
    return s


def report(s: dict) -> list[str]:
    L = ["## A node's step: compiled against the objects", "",
         f"Thread CPU µs per call, medians of {s['rounds']} rounds of {s['cycles']} calls, each "
         "after a 1 ms sleep as in the real-time loop (the plant: actuator, car, sensors; the "
         "controller: Kalman filter, law, limit; ISO C, 50 km/h, the preview sensor on for the "
         "preview laws), less the floor: an empty call timed the same way after its own sleep "
         f"({_floor(s)} µs here, the clock's cost after a sleep)."]
    if not s.get("against"):
        L += ["", "| law | plant µs | controller µs |", "|---|---|---|"]
        for law, v in s["compiled"].items():
            L.append(f"| {law} | {v['plant_us']:.2f} | {v['controller_us']:.2f} |")
        return L + [""]
    L += [f"The objects: the checkout at `{s['against']}`. Target: compiled ≤ "
          f"{s['target']}× the objects' for the same step.", "",
          "| law | plant µs objects | compiled | ratio | controller µs objects | compiled | "
          "ratio | target |", "|---|---|---|---|---|---|---|---|"]
    for law in s["compiled"]:
        o, c, r = s["objects"][law], s["compiled"][law], s["ratio"][law]
        L.append(f"| {law} | {o['plant_us']:.2f} | {c['plant_us']:.2f} | {r['plant']:.2f} | "
                 f"{o['controller_us']:.2f} | {c['controller_us']:.2f} | "
                 f"{r['controller']:.2f} | {'met' if s['met'][law] else 'missed'} |")
    return L + [""]
