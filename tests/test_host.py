"""What the host does to the rig's machine: the steal time the kernel counts, and deadline misses
that come at one period of the host's (suspension_hil.runtime.host), said in a run's report."""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from suspension_hil.runtime.host import miss_period, steal_s

pytestmark = pytest.mark.unit
RUN = Path(__file__).parent / "data" / "rig_run"


def test_steal_is_the_eighth_figure_of_the_cpu_line(tmp_path):
    stat = tmp_path / "stat"
    stat.write_text("cpu  360445 1416 48643 195178 2842 0 1643 1515 0 0\ncpu0 1 2 3\n")
    assert steal_s(str(stat)) == pytest.approx(15.15)        # 1515 ticks of 10 ms
    stat.write_text("cpu  1 2 3\n")                           # an old kernel: no steal
    assert steal_s(str(stat)) is None
    assert steal_s(str(tmp_path / "none")) is None
    assert steal_s() is None or steal_s() >= 0                # this machine's, if it says


def _misses(period, n=20_000, jitter=1, extra=0, seed=1, start=37):
    """Misses of one, two or three cycles at one phase of `period` cycles (jittered), and
    `extra` single misses anywhere."""
    rng = np.random.default_rng(seed)
    miss = np.zeros(n, bool)
    for k in range(start, n - 3, period):
        at = k + int(rng.integers(-jitter, jitter + 1))
        miss[at:at + int(rng.integers(1, 4))] = True
    miss[rng.choice(n, extra, replace=False)] = True
    return miss


def test_misses_at_one_phase_of_a_period_name_that_period():
    found = miss_period(_misses(100, extra=40), 1000.0)        # 200 episodes at 100 ms, 40 not
    assert found["period_s"] == 0.1 and found["episodes"] >= 200
    assert found["at_phase"] >= 195 and abs(found["phase_cycle"] - 37) <= 1
    assert miss_period(_misses(400), 2000.0)["period_s"] == 0.2     # in cycles of the rate
    assert miss_period(_misses(1000, extra=5), 1000.0)["period_s"] == 1.0


def test_misses_at_random_or_too_few_name_no_period():
    for seed in range(100):
        miss = np.zeros(20_000, bool)
        miss[np.random.default_rng(seed).choice(20_000, 60, replace=False)] = True
        assert miss_period(miss, 1000.0) is None, seed
    assert miss_period(_misses(100, n=900), 1000.0) is None        # 9 episodes
    assert miss_period(np.zeros(5000), 1000.0) is None


def test_the_report_says_when_misses_came_at_the_hosts_period():
    from suspension_hil.config import load_toml
    from suspension_hil.rig.outcome import RigOutcome
    from suspension_hil.rig.report_md import report_md
    from suspension_hil.scenario import resolve
    scenario = resolve(load_toml(RUN / "scenario.toml"))
    outcome = RigOutcome.from_dict(json.loads((RUN / "metrics.before.json").read_text()))
    plain = report_md(scenario, outcome)
    assert "period of" not in plain and "steal" not in plain
    outcome.timing = dataclasses.replace(
        outcome.timing, miss_period={"period_s": 0.1, "episodes": 52, "at_phase": 44,
                                     "phase_cycle": 49}, host_steal_s=0.07)
    told = report_md(scenario, outcome)
    assert "The misses came at a period of 100 ms: 44 of 52 episodes" in told
    assert 'try `timing.idle = "os"`' in told and "(steal, all CPUs): 70 ms." in told
