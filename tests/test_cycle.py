"""The periodic loop with a fake clock: absolute deadlines, overrun policies, halting, stats."""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from suspension_hil.config import ConfigError, build
from suspension_hil.runtime.cycle import PeriodicLoop, TimingConfig
from tests.helpers.rig import wait_for


class Clock:
    """Time moves only when the loop waits or the work says it took time."""

    def __init__(self):
        self.t = 0.0

    def __call__(self):
        self.t += 1e-9          # spinning terminates
        return self.t

    def wait(self, seconds):
        self.t += seconds


def run(period, cycles, work_s, **timing):
    clock = Clock()
    loop = PeriodicLoop(period, TimingConfig(spin_us=10, gc_freeze=False, **timing), cycles,
                        wait=clock.wait, clock=clock)
    starts = []

    def work(k, due):
        starts.append((k, due, clock.t))
        clock.t += work_s(k)
    return loop.run(work), starts


@pytest.mark.unit
def test_deadlines_are_absolute_and_do_not_drift():
    stats, starts = run(0.001, 1000, lambda k: 0.0004)
    assert stats.cycles == 1000 and stats.overruns == 0
    assert starts[-1][1] == pytest.approx(1.0, abs=1e-6)          # due times on the grid
    assert max(t - due for _, due, t in starts) < 2e-6             # woke on time, every time


@pytest.mark.unit
def test_skip_drops_overrun_cycles_and_realigns():
    stats, starts = run(0.001, 100, lambda k: 0.0035 if k == 10 else 0.0001, overrun="skip")
    assert stats.overruns == 1 and stats.skipped == 3
    due_after = [due for k, due, _ in starts if k == 11][0]
    assert due_after == pytest.approx(0.015, abs=1e-6)             # cycles at 12..14 ms dropped


@pytest.mark.unit
def test_catch_up_runs_missed_cycles_back_to_back_within_its_bound():
    stats, starts = run(0.001, 100, lambda k: 0.0035 if k == 10 else 0.0001)
    assert stats.skipped == 0 and stats.overruns >= 1
    assert [round(due, 6) for k, due, _ in starts if 11 <= k <= 14] == [0.012, 0.013, 0.014, 0.015]
    stats, _ = run(0.001, 100, lambda k: 0.0105 if k == 10 else 0.0001, catch_up_max=4)
    assert stats.skipped == 6                                      # 10 behind, 4 caught up


@pytest.mark.unit
def test_halt_after_n_overruns_in_a_row():
    stats, _ = run(0.001, 100, lambda k: 0.0012 if k >= 20 else 0.0001, halt_after=5,
                   overrun="skip")
    assert stats.halted == "5 overruns in a row" and stats.cycles == 25


@pytest.mark.unit
def test_statistics_are_percentiles_of_what_happened():
    stats, _ = run(0.001, 200, lambda k: 0.0002)
    s = stats.summary()
    assert s["compute_us"]["p50"] == pytest.approx(200, abs=0.01)
    assert s["lateness_us"]["max"] < 2 and s["cycles"] == 200


@pytest.mark.unit
@pytest.mark.parametrize("every", [1, 10])
def test_the_cpu_clock_is_read_on_sampled_cycles_only(monkeypatch, every):
    """The thread CPU clock (a system call) read on every `cpu_sample_every`-th cycle, and at
    the end of the cycle before it, for the wait: those cycles' work, wait and spin figures
    are what they spent; the others are NaN, and the summary is of the sampled ones."""
    import numpy as np
    from suspension_hil.runtime import cycle
    clock, reads = Clock(), []

    def cpu():                               # this world's CPU time is its wall time
        reads.append(clock.t)
        return clock.t
    monkeypatch.setattr(cycle.time, "thread_time", cpu)
    loop = PeriodicLoop(0.001, TimingConfig(spin_us=10, gc_freeze=False, cpu_sample_every=every),
                        200, wait=clock.wait, clock=clock)

    def work(k, due):
        clock.t += 1e-4 * (1 + k % 3)
    stats = loop.run(work)
    sampled = np.arange(200) % every == 0
    assert len(reads) == 1 + 3 * sampled.sum() + (every > 1) * sampled.sum()
    np.testing.assert_allclose(stats.cpu_work_us[sampled], 100 * (1 + np.arange(200) % 3)[sampled],
                               atol=0.01)
    assert np.all(stats.cpu_spin_us[sampled] == pytest.approx(10, abs=0.01))
    later = sampled & (np.arange(200) > 0)     # a period is the last work, the wait, the spin
    np.testing.assert_allclose(stats.cpu_wait_us[later] + stats.cpu_spin_us[later]
                               + 100 * (1 + (np.arange(200) - 1) % 3)[later], 1000, atol=0.01)
    for a in (stats.cpu_work_us, stats.cpu_wait_us, stats.cpu_spin_us):
        assert np.isnan(a[~sampled]).all()
    work_summary = stats.summary()["cpu_us"]["work"]
    assert work_summary["n"] == sampled.sum() and work_summary["cycles"] == 200
    assert work_summary["max"] == pytest.approx(300, abs=0.01)


@pytest.mark.unit
@pytest.mark.parametrize("entry, field", [({"overrun": "sometimes"}, "timing.overrun"),
                                          ({"plant": {"cpus": [99]}}, "timing.plant.cpus"),
                                          ({"controller": {"rt_priority": 120}},
                                           "timing.controller.rt_priority"),
                                          ({"rt_priority": 10}, "timing.rt_priority"),
                                          ({"idle": "spin"}, "timing.idle"),
                                          ({"spin_us": -1.0}, "timing.spin_us"),
                                          ({"cpu_sample_every": 0},
                                           "timing.cpu_sample_every")])
def test_bad_timing_is_rejected(entry, field):
    with pytest.raises(ConfigError) as err:
        build(TimingConfig, entry, "timing")
    assert err.value.field == field


def _setup_in_a_child(node: str, timing: str = "TimingConfig()", user: int | None = None):
    """realtime_setup in a child process (SCHED_FIFO and mlockall must not leak into pytest)."""
    code = ("import json, os; from suspension_hil.runtime.cycle import TimingConfig; "
            "from suspension_hil.runtime.realtime import NodeRealtime, realtime_setup; "
            + (f"os.setuid({user}); " if user is not None else "")
            + f"t = {timing}; print(json.dumps(realtime_setup({node!r}, t.{node}, "
            "mlockall=t.mlockall, timer_slack_ns=t.timer_slack_ns, gc_freeze=t.gc_freeze, "
            "idle=t.idle)))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


@pytest.mark.rig
def test_each_node_gets_its_own_cpu_fifo_priority_locked_memory_and_minimal_timer_slack():
    plant, ctrl = _setup_in_a_child("plant"), _setup_in_a_child("controller")
    cpus = sorted(os.sched_getaffinity(0))
    if len(cpus) >= 2:
        assert plant["affinity"] == [cpus[-1]] and ctrl["affinity"] == [cpus[-2]]
    for report, priority in ((plant, 50), (ctrl, 49)):
        # granted, or refused with the kernel's reason: never silently
        assert report["priority"] == priority or any("SCHED_FIFO" in n for n in report["notes"])
        assert report["mlockall"] or any("mlockall" in n for n in report["notes"])
        # 1 ns asked; a SCHED_FIFO thread gets none at all from newer kernels (0)
        assert report["timer_slack_ns"] in (0, 1) or any("slack" in n for n in report["notes"])
        assert report["gc_frozen"] is True
    pinned = _setup_in_a_child("plant", "TimingConfig(plant=NodeRealtime(0, (0,)))")
    assert pinned["affinity"] == [0] and not pinned["sched_fifo"] and not pinned["notes"]


@pytest.mark.rig
def test_where_nothing_is_granted_the_node_is_told_why_and_goes_on():
    if os.geteuid() != 0:
        pytest.fail("this test drops root to see refusals; run it as root (CI does)")
    report = _setup_in_a_child("plant", user=65534)          # nobody: no CAP_SYS_NICE
    assert not report["sched_fifo"]
    assert any("SCHED_FIFO 50 refused" in n for n in report["notes"]), report


def _pollers_of(pid: int) -> list[int]:
    """The live children of `pid` (its idle pollers)."""
    kids = []
    for entry in Path("/proc").iterdir():
        try:
            if entry.name.isdigit() and int((entry / "stat").read_text().rsplit(")", 1)[1]
                                            .split()[1]) == pid:
                kids.append(int(entry.name))
        except (OSError, IndexError):
            pass
    return kids


@pytest.mark.rig
@pytest.mark.parametrize("ending", ["exit", "kill"])
def test_an_idle_poller_spins_on_each_node_cpu_at_sched_idle_and_ends_with_its_node(ending):
    """idle = "poll": one SCHED_IDLE process per CPU of the node, pinned there, while the node
    lives; gone when the node exits (atexit) and when it is killed (PR_SET_PDEATHSIG)."""
    code = ("import json, sys; from suspension_hil.runtime.realtime import NodeRealtime, "
            "realtime_setup; print(json.dumps(realtime_setup('plant', NodeRealtime(0, None), "
            "mlockall=False, gc_freeze=False, idle='poll')), flush=True); sys.stdin.readline()")
    node = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)
    try:
        report = json.loads(node.stdout.readline())
        assert report["idle"] == {"mode": "poll", "cpus": report["affinity"]}, report

        def settled():                          # each poller pinned and at SCHED_IDLE
            pollers = _pollers_of(node.pid)
            return (len(pollers) == len(report["affinity"])
                    and {os.sched_getscheduler(p) for p in pollers} == {os.SCHED_IDLE}
                    and sorted(c for p in pollers for c in os.sched_getaffinity(p))
                    == report["affinity"])
        assert wait_for(settled, 10), [(p, os.sched_getscheduler(p), os.sched_getaffinity(p))
                                       for p in _pollers_of(node.pid)]
        pollers = _pollers_of(node.pid)
    finally:
        if ending == "kill":
            node.kill()
        else:
            node.stdin.close()
        node.wait(30)
    assert wait_for(lambda: not any(Path(f"/proc/{p}").exists() and
                                    "Z" not in Path(f"/proc/{p}/stat").read_text().split()[2]
                                    for p in pollers), 10), pollers


@pytest.mark.unit
@pytest.mark.parametrize("mode, expected", [("os", {"mode": "os"}),
                                            ("shallow", {"mode": "shallow",
                                                         "cpu_dma_latency_us": 0})])
def test_the_other_idle_modes_start_no_poller_and_say_what_they_got(mode, expected):
    code = ("import json, sys; from suspension_hil.runtime.realtime import NodeRealtime, "
            "realtime_setup; print(json.dumps(realtime_setup('plant', NodeRealtime(0, ()), "
            f"mlockall=False, gc_freeze=False, idle={mode!r})), flush=True); sys.stdin.readline()")
    node = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)
    try:
        report = json.loads(node.stdout.readline())
        assert _pollers_of(node.pid) == []
    finally:
        node.stdin.close()
        node.wait(30)
    refused = any("cpu_dma_latency refused" in n for n in report["notes"])
    assert report["idle"] == (expected if not refused else {"mode": "os"}), report


@pytest.mark.rig
def test_the_setup_is_done_before_the_node_turns_sched_fifo():
    """A full collection (~0.1 s) and the poller's fork at SCHED_FIFO were paid from the node's
    real-time share: in a container given 0.4 s per s, that and its polling ran it out."""
    code = ("import gc, json, os; from suspension_hil.runtime.realtime import NodeRealtime, "
            "realtime_setup; seen = []; collect = gc.collect; "
            "gc.collect = lambda *a: seen.append(os.sched_getscheduler(0)) or collect(); "
            "r = realtime_setup('plant', NodeRealtime(50, ()), mlockall=False, idle='os'); "
            "print(json.dumps([r, seen, os.sched_getscheduler(0) == os.SCHED_FIFO]))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    report, seen, fifo = json.loads(r.stdout)
    assert seen == [os.SCHED_OTHER]
    assert fifo == report["sched_fifo"]
    assert 0 < report["rt_share"] <= 1


def _cgroup_tree(tmp_path, own_us, inside_container):
    """A cgroup v1 cpu hierarchy as the host sees it, or as a container does (its own cgroup at
    the mount's root)."""
    tmp_path.mkdir(exist_ok=True)
    kernel = tmp_path / "sched_rt_runtime_us"
    kernel.write_text("950000\n")
    (tmp_path / "sched_rt_period_us").write_text("1000000\n")
    path = "/libpod_parent/libpod-abc"
    own = tmp_path / "cg" / "cpu" / ("" if inside_container else path.lstrip("/"))
    own.mkdir(parents=True)
    (own / "cpu.rt_runtime_us").write_text(f"{own_us}\n")
    (own / "cpu.rt_period_us").write_text("1000000\n")
    proc = tmp_path / "cgroup"
    proc.write_text(f"3:cpuset:{path}\n1:cpu:{path}\n0::/\n")
    return dict(proc_cgroup=proc, cgroup_root=tmp_path / "cg", kernel=kernel)


@pytest.mark.unit
@pytest.mark.parametrize("inside_container", [False, True])
def test_the_real_time_share_is_the_least_of_the_kernels_and_the_cgroups(tmp_path,
                                                                        inside_container):
    from suspension_hil.runtime.realtime import rt_share
    assert rt_share(**_cgroup_tree(tmp_path, 400000, inside_container)) == pytest.approx(0.4)
    assert rt_share(**_cgroup_tree(tmp_path / "b", -1, inside_container)) == pytest.approx(0.95)
    nothing = tmp_path / "none"
    assert rt_share(nothing / "cgroup", nothing, nothing / "runtime") == 1.0


@pytest.mark.unit
def test_a_busy_poll_keeps_to_half_the_real_time_share_and_says_so():
    from suspension_hil.runtime.realtime import poll_within_share
    report = {"sched_fifo": True, "rt_share": 0.4, "notes": []}
    assert poll_within_share(300e-6, 1e-3, report) == pytest.approx(200e-6)
    assert report["notes"] == ["poll_us 300 capped to 200: half the real-time share "
                               "(40% of each CPU)"]
    wide = {"sched_fifo": True, "rt_share": 0.95, "notes": []}
    assert poll_within_share(300e-6, 1e-3, wide) == 300e-6 and wide["notes"] == []
    normal = {"sched_fifo": False, "rt_share": 0.4, "notes": []}   # no share to run out of
    assert poll_within_share(300e-6, 1e-3, normal) == 300e-6
