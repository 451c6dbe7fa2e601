"""A rig run's typed outcome (suspension_hil.rig.outcome): the post-run steps build it from what
the nodes wrote, metrics.json is its serialisation with the keys it had before the outcome was
typed, and it reads back into the same type.

tests/data/rig_run/ is a real 1 s rig run at 200 Hz on hil_udp (what both nodes wrote, and the
can.log), with `metrics.before.json`: the metrics.json the rig wrote of it before the outcome was
typed, and `report.before.md`, its report.md."""
from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import pytest

from suspension_hil.rig.outcome import LinkVerdict, Receipt, RigOutcome, Spread, Timing
from suspension_hil.runtime.record import plain

RUN = Path(__file__).parent / "data" / "rig_run"
NODE_FILES = ("scenario.toml", "can.log", "plant.json", "controller.json", "plant_trace.npz",
              "controller_trace.npz", "memory.csv")


def _same(a, b, where="metrics") -> list[str]:
    """Where two JSON values differ (floats to 1e-12 relative)."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in a.keys() | b.keys():
            if k not in b or k not in a:
                out.append(f"{where}.{k}: only in {'the first' if k in a else 'the second'}")
            else:
                out += _same(a[k], b[k], f"{where}.{k}")
        return out
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{where}: {len(a)} items against {len(b)}"]
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in _same(x, y, f"{where}[{i}]")]
    if isinstance(a, float) and isinstance(b, float):
        return [] if math.isclose(a, b, rel_tol=1e-12, abs_tol=1e-300) else [f"{where}: {a} != {b}"]
    return [] if a == b else [f"{where}: {a!r} != {b!r}"]


@pytest.fixture
def folder(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    for name in NODE_FILES:
        shutil.copy(RUN / name, out / name)
    return out


@pytest.mark.unit
def test_the_post_run_steps_write_the_metrics_they_wrote_before_the_outcome_was_typed(folder):
    """The rig's post-run step on a recorded run's node files: every key metrics.json had is
    there with its value; what the typed outcome adds is only sections a run has none of
    (null)."""
    from suspension_hil.rig.report import write_rig_folder
    from suspension_hil.config import load_toml
    from suspension_hil.scenario import resolve
    before = json.loads((RUN / "metrics.before.json").read_text())
    scenario = resolve(load_toml(folder / "scenario.toml"))
    reference = json.loads((RUN / "metrics.before.json").read_text())["sim_reference"]
    outcome = write_rig_folder(folder, scenario, before["exit_codes"], "", before["transport"],
                               logger=before["bus"]["logger"], traced=False,
                               memory=before["memory"], reference=lambda: reference)
    assert isinstance(outcome, RigOutcome) and isinstance(outcome.link_verdict, LinkVerdict)
    after = json.loads((folder / "metrics.json").read_text())
    files_before, files_after = before.pop("files"), after.pop("files")
    assert files_after.keys() == files_before.keys()
    assert _same(before, after) == []
    assert (folder / "report.md").read_text() == (RUN / "report.before.md").read_text()


@pytest.mark.unit
def test_metrics_json_reads_back_into_the_outcome_it_was_written_from():
    before = json.loads((RUN / "metrics.before.json").read_text())
    outcome = RigOutcome.from_dict(before)
    assert _same(plain(outcome), before) == []
    # typed, by attribute, where dict chains were
    assert outcome.link_verdict is not None and outcome.link_verdict.verdict == "clean"
    assert isinstance(outcome.timing, Timing) and outcome.timing.cycles == 200
    assert isinstance(outcome.timing.sensor_to_command_us, Spread)
    assert outcome.timing.miss_rate == before["timing"]["plant_deadline_misses"] / 200
    assert outcome.link is not None and outcome.link.controller is not None
    sensor = outcome.link.controller.received["SensorFrame"]
    assert isinstance(sensor, Receipt) and sensor["accepted"] == sensor.counts["accepted"] > 150
    assert sensor["no such kind"] == 0
    assert outcome.lifecycle is not None and outcome.lifecycle.plant.stopped_by == "end of run"
    assert [c.state for c in outcome.checks] == ["pass", "pass"] and outcome.failed_checks == []
    assert outcome.failure is None and outcome.complete


@pytest.mark.unit
def test_the_verdict_reads_the_typed_link_and_fails_a_second_sender():
    from suspension_hil.rig.outcome import ControllerLife, Lifecycle, Link, NodeLink, PlantLife
    from suspension_hil.rig.verdict import COMPROMISED, link_verdict
    command = Receipt("ForceCommand", {"frames": 10, "accepted": 9, "second_sender": 1})
    link = Link(NodeLink({}, {"ForceCommand": command}, {}, {}), None)
    v = link_verdict(link, {}, Lifecycle(PlantLife(), ControllerLife()), complete=True)
    assert v.verdict == COMPROMISED and v.failure == f"link {COMPROMISED}"
    assert v.nobody_injected == 1 and v.seen["sequence"] == 1


@pytest.mark.unit
def test_the_exit_code_is_what_the_outcome_says():
    from suspension_hil.runtime.lifecycle import EXIT_INTERRUPTED
    outcome = RigOutcome.from_dict(json.loads((RUN / "metrics.before.json").read_text()))
    assert outcome.exit_code == 0
    outcome.fail("the plant stopped at cycle 3 of 200")
    outcome.fail("a later failure")                       # the first one found is the run's
    assert outcome.exit_code == 1 and outcome.failure == "the plant stopped at cycle 3 of 200"
    outcome.interrupted = "SIGTERM"
    assert outcome.exit_code == EXIT_INTERRUPTED != 1
