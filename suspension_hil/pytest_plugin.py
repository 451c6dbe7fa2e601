"""The rig as pytest fixtures, for an ECU team's own tests (registered through pytest's `pytest11`
entry point, so installing suspension-hil is all it takes):

    def test_my_ecu_keeps_the_body_calm(hil_rig):
        run = hil_rig("scenarios/my_road.toml", "--controller", "external",
                      "--dbc", "my.dbc", "--map", "my_map.toml", "--plant-fmu", "car.fmu")
        assert run.ok, run.failure
        assert run.metrics["signals"]["signals.Chassis.BodyAcc.rms"] < 1.5

    def test_my_law_offline(hil_sim):
        run = hil_sim("scenarios/my_road.toml", "--controller", "lqr-comfort")
        assert run.metrics["metrics"]["body_acc_wk_rms"] < 0.8

`hil_sim(scenario, *options)` runs `hil sim` offline (the lockstep simulation) and `hil_rig(scenario,
*options)` runs `hil rig` in real time, each as the command line does, in a run folder under
the test's tmp_path; both return a `HilRun`: the exit code, metrics.json, the folder, stderr,
and for a rig run `run.outcome`, metrics.json as the typed outcome the launcher built.
A rig gets a bus port of its own (`--hil-port`, default from the pytest process id), so
parallel test runs never share a bus; `--hil-timeout` bounds each run's wall time.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import pytest


@dataclass
class HilRun:
    """What one `hil sim` or `hil rig` run gave: `ok` is exit code 0."""
    returncode: int
    folder: Path
    stderr: str
    metrics: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.returncode == 0

    @property
    def failure(self) -> str | None:
        return self.metrics.get("failure") or (self.stderr.strip()[-2000:] or None
                                               if self.returncode else None)

    @property
    def checks(self) -> list:
        return self.metrics.get("checks") or []

    @property
    def outcome(self):
        """A rig run's metrics.json typed (suspension_hil.rig.outcome.RigOutcome: `.timing`,
        `.link_verdict.verdict`, `.checks[0].state`, ...); None for `hil sim`."""
        from suspension_hil.rig.outcome import RigOutcome
        return RigOutcome.from_dict(self.metrics) if "exit_codes" in self.metrics else None


def pytest_addoption(parser):
    group = parser.getgroup("suspension-hil")
    group.addoption("--hil-port", type=int, default=None,
                    help="first hil_udp bus port for hil_rig (default: from the process id)")
    group.addoption("--hil-timeout", type=float, default=600.0,
                    help="seconds a hil_sim or hil_rig run may take (default 600)")


def _run(command: str, scenario, options, folder: Path, timeout: float, extra=()) -> HilRun:
    argv = [sys.executable, "-m", "suspension_hil.cli", command]
    if scenario is not None:
        argv += ["--scenario", str(scenario)]
    argv += [*map(str, options), *extra]
    r = subprocess.run(argv, capture_output=True, text=True, timeout=timeout)
    metrics = {}
    path = folder / "metrics.json"
    if path.is_file():
        metrics = json.loads(path.read_text())
    elif command == "sim" and r.stdout.strip().startswith("{"):
        metrics = json.loads(r.stdout)
    return HilRun(r.returncode, folder, r.stderr, metrics)


@pytest.fixture
def hil_sim(tmp_path, request):
    """`hil_sim(scenario=None, *options)`: an offline `hil sim` run; its metrics and checks."""
    timeout = request.config.getoption("--hil-timeout")
    count = [0]

    def run(scenario=None, *options) -> HilRun:
        count[0] += 1
        folder = tmp_path / f"hil-sim-{count[0]}"
        return _run("sim", scenario, options, folder, timeout,
                    ("--out", str(folder), "--no-trace", "--json"))
    return run


@pytest.fixture
def hil_rig(tmp_path, request):
    """`hil_rig(scenario=None, *options)`: a real-time `hil rig` run on a bus port of its own;
    options as the command line takes them (`--controller external`, `--dbc`, `--map`, ...)."""
    timeout = request.config.getoption("--hil-timeout")
    base = request.config.getoption("--hil-port") or 20000 + os.getpid() % 20000
    count = [0]

    def run(scenario=None, *options) -> HilRun:
        count[0] += 1
        folder = tmp_path / f"hil-rig-{count[0]}"
        port = ["--port", str(base + count[0])] if "--port" not in options else []
        return _run("rig", scenario, options, folder, timeout,
                    ("--out", str(folder), "--quiet", *port))
    return run
