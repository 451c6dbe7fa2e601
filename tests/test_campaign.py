"""Campaigns: the spec expands to points with clear errors, each row equals `hil sim` of its
point, local workers give the same table as one process, and a rerun resumes."""
import csv
import json

import numpy as np
import pytest

from suspension_hil.campaign import run as runner, spec, summary
from suspension_hil.cli import main
from suspension_hil.config import ConfigError
from suspension_hil.sim.lockstep import simulate
from suspension_hil.sim.metrics import scenario_metrics

pytestmark = pytest.mark.unit

SPEC = """
[campaign]
duration_s = 0.5
seeds = [1, 2]
[grid]
controller = ["passive", "skyhook"]
road_class = ["C"]
[monte_carlo]
samples = 2
seed = 3
[monte_carlo.ranges]
sprung_mass_scale = [0.8, 1.3]
"""


def write(tmp_path, text, name="spec.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_the_spec_expands_to_every_point_and_monte_carlo_is_seeded(tmp_path):
    c = spec.load(write(tmp_path, SPEC))
    assert c.axes == ("controller", "road_class", "sprung_mass_scale")
    assert len(c.points) == 2 * 1 * 2 * 2
    again = spec.load(write(tmp_path, SPEC, "again.toml"))
    assert [p.key for p in again.points] == [p.key for p in c.points]      # seeded draws
    scales = {dict(p.axes)["sprung_mass_scale"] for p in c.points}
    assert len(scales) == 2 and all(0.8 <= s <= 1.3 for s in scales)
    p = c.points[0]
    assert p.scenario.plant.road == "iso8608:C" and p.scenario.run.duration_s == 0.5
    assert p.scenario.controller.law == "passive" and p.seed == 1


@pytest.mark.parametrize("text, field", [
    ('[grid]\nwind = [1]\n', "grid.wind"),
    ('[grid]\ndrop_rate = [1.5]\n', "faults[0].probability"),
    ('[grid]\ndrop_rate = [-0.1]\n', "faults[0].probability"),
    ('[grid]\nburst_drop_rate = [-0.2]\n', "burst_drop_rate"),
    ('[grid]\ndelay_cycles = [-1]\n', "faults[0].delay_s"),
    ('[grid]\ncontroller = []\n', "grid.controller"),
    ('[grid]\ncontroller = ["pid"]\n', "controller.law"),
    ('[campaign]\nseeds = 0\n', "campaign.seeds"),
    ('[campaign]\nrepeat = 2\n', "campaign.repeat"),
    ('[sweep]\nx = 1\n', "sweep"),
    ('[monte_carlo]\nsamples = 2\n[monte_carlo.ranges]\nroad = ["B", "C"]\n',
     "monte_carlo.ranges.road"),
    ('[monte_carlo]\nsamples = 0\n', "monte_carlo.samples"),
])
def test_a_bad_spec_names_its_field(tmp_path, text, field):
    with pytest.raises(ConfigError) as err:
        spec.load(write(tmp_path, text))
    assert err.value.field == field, err.value


@pytest.mark.parametrize("args, field", [
    (["--scheduler", "localhost:8786"], "--scheduler"),
    (["--workers", "0"], "--workers"),
    (["--batch", "-1"], "--batch"),
    (["--scheduler", "local", "--workers", "2"], "--workers"),
])
def test_bad_executor_settings_stop_before_any_run(tmp_path, capsys, args, field):
    path = write(tmp_path, SPEC)
    assert main(["campaign", str(path), "--out", str(tmp_path / "c"), *args]) == 2
    assert field in capsys.readouterr().err and not (tmp_path / "c").exists()


def test_link_axes_go_through_the_rigs_link_with_seeded_faults(tmp_path):
    from suspension_hil.sim.linked import lockstep, merged_trace, rows
    c = spec.load(write(tmp_path, '[campaign]\nduration_s = 0.6\n[grid]\n'
                                  'drop_rate = [0.0, 0.05]\ndelay_cycles = [0, 1]\n'
                                  'burst_drop_rate = [0.1]\n'))
    assert len(c.points) == 4 and all(p.scenario.run.offline_link for p in c.points)
    kinds = [sorted(f.kind for f in p.scenario.faults) for p in c.points]
    assert kinds == [["burst"], ["burst", "delay"], ["burst", "drop"], ["burst", "delay", "drop"]]
    burst = c.points[0].scenario.faults[0]
    assert burst.p_enter / (burst.p_enter + burst.p_exit) == pytest.approx(0.1)  # its share
    delay = next(f for f in c.points[1].scenario.faults if f.kind == "delay")
    assert delay.delay_s == pytest.approx(1e-3) and delay.ids == (0x101,)
    # the lockstep link is the two nodes on python-can's virtual bus, seeded fault and all
    point = c.points[3].scenario
    linked = simulate(point)
    plant, ctrl = lockstep(point)
    nodes = merged_trace(rows(plant), rows(ctrl))
    np.testing.assert_array_equal(linked.force, nodes.force)
    np.testing.assert_array_equal(linked.x, nodes.x)
    assert plant.faults.total("drop") > 0 and plant.faults.total("burst") > 0
    assert not np.array_equal(linked.force, simulate(c.points[0].scenario).force)


def _same_rows(a, b):
    assert [r["key"] for r in a] == [r["key"] for r in b]
    for x, y in zip(a, b):
        assert x["metrics"] == pytest.approx(y["metrics"], rel=1e-9, nan_ok=True), x["key"]


def test_rows_equal_hil_sim_workers_agree_and_a_rerun_resumes(tmp_path):
    c = spec.load(write(tmp_path, SPEC))
    two = runner.run(c, tmp_path / "two", workers=2)                 # batched, two processes
    one = runner.run(c, tmp_path / "one", workers=1, batch=None)     # point by point
    assert two["run"] == one["run"] == len(c.points) and two["skipped"] == 0
    assert all(fast for _, fast in runner.tasks(list(c.points), 2))
    _same_rows(two["rows"], one["rows"])
    for point, row in zip(c.points[:3], two["rows"]):
        expected = scenario_metrics(simulate(point.scenario), point.scenario)
        assert row["metrics"] == pytest.approx(expected, rel=1e-9, nan_ok=True)
    assert runner.run(c, tmp_path / "two", workers=2)["run"] == 0            # all done
    lines = (tmp_path / "two/points.jsonl").read_text().splitlines()
    # an interruption: one point never written, another cut in half
    (tmp_path / "two/points.jsonl").write_text("\n".join(lines[:-2] + [lines[-2][:30]]) + "\n")
    resumed = runner.run(c, tmp_path / "two", workers=2)
    assert resumed["run"] == 2 and resumed["skipped"] == len(c.points) - 2
    _same_rows(resumed["rows"], one["rows"])


def test_a_dask_local_cluster_gives_the_local_executors_table(tmp_path):
    """Two Dask worker processes on loopback (`--scheduler local`), row by row against the
    local processes, a linked point (point by point) among the batched ones."""
    c = spec.load(write(tmp_path, SPEC.replace('road_class = ["C"]',
                                               'road_class = ["C"]\nlink = [false, true]')))
    assert {fast for _, fast in runner.tasks(list(c.points), 2)} == {True, False}
    local = runner.run(c, tmp_path / "local", workers=2)
    dask = runner.run(c, tmp_path / "dask", scheduler="local")
    _same_rows(dask["rows"], local["rows"])


def test_the_folder_has_the_table_the_summary_and_the_plots(tmp_path, capsys):
    path = write(tmp_path, SPEC)
    assert main(["campaign", str(path), "--out", str(tmp_path / "c"), "--workers", "1"]) == 0
    out = tmp_path / "c"
    with open(out / "campaign.csv") as fh:
        table = list(csv.DictReader(fh))
    assert len(table) == 8 and {"controller", "road_class", "sprung_mass_scale", "seed",
                                "body_acc_wk_rms"} <= set(table[0])
    import pyarrow.parquet as pq
    parquet = pq.read_table(out / "campaign.parquet").to_pylist()
    assert [r["key"] for r in parquet] == [r["key"] for r in table]
    np.testing.assert_allclose([r["body_acc_wk_rms"] for r in parquet],
                               [float(r["body_acc_wk_rms"]) for r in table], rtol=1e-15)
    md = (out / "summary.md").read_text()
    assert "## By controller and sprung_mass_scale" in md and "| skyhook | C |" in md
    for fig in ("comfort_vs_tyre_load", "spread_vs_payload"):
        assert (out / "plots" / f"{fig}.png").stat().st_size > 10_000
    assert json.loads((out / "campaign.json").read_text())["points"] == 8
    assert "8 runs (8 run now, 0 already done)" in capsys.readouterr().out


def test_link_axes_get_a_comfort_figure_each(tmp_path):
    rows = [{"controller": c, "drop_rate": d, "delay_cycles": k, "body_acc_wk_rms": 1.0 + d + k,
             "tyre_load_ratio_rms": 0.3} for c in ("a", "b") for d in (0.0, 0.3) for k in (0, 3)]
    made = summary.plots(tmp_path, rows, ("controller", "drop_rate", "delay_cycles"))
    assert sorted(p.name for p in made) == ["comfort_vs_tyre_load.png", "wk_vs_delay.png",
                                             "wk_vs_drop_rate.png"]


ONE_AT_A_TIME = """
[campaign]
duration_s = 0.5
seeds = [1, 2]
nominal = { speed_kmh = 50.0, sprung_mass_scale = 1.0 }
[[grid]]
controller = ["passive", "skyhook"]
speed_kmh = [40.0, 50.0]
sprung_mass_scale = [1.0]
[[grid]]
controller = ["passive", "skyhook"]
speed_kmh = [50.0]
sprung_mass_scale = [1.0, 1.3]
"""


def test_several_grids_are_their_union_once_and_the_summary_varies_one_axis_at_a_time(tmp_path):
    c = spec.load(write(tmp_path, ONE_AT_A_TIME))
    combos = {p.axes for p in c.points}
    assert len(combos) == 2 * 3 and len(c.points) == 12        # the nominal point once
    assert c.nominal == {"speed_kmh": 50.0, "sprung_mass_scale": 1.0}
    rows = [{**dict(p.axes), "seed": p.seed, "body_acc_wk_rms": 1.0 + (p.axes[0][1] == "skyhook"),
             "tyre_load_ratio_rms": 0.2, "tyre_unloading_max": 0.5, "susp_travel_max": 0.03}
            for p in c.points]
    md = summary.summary_md("t", rows, c.axes, {"run": 12, "skipped": 0}, c.nominal)
    speed = md.split("## By controller and speed_kmh")[1].split("##")[0]
    assert "| skyhook | 40.0 |" in speed and "+100.0 %" in speed
    assert speed.count("| 2 |") == 4                  # 2 seeds each: the 1.3 mass left out
    assert "| 1.3 |" not in speed and "One axis at a time" in md


@pytest.mark.parametrize("text, field", [
    ('[[grid]]\ncontroller = ["passive"]\n[[grid]]\nroad_class = ["C"]\n', "grid[1]"),
    ('[campaign]\nnominal = { wind = 1 }\n[grid]\ncontroller = ["passive"]\n',
     "campaign.nominal.wind"),
    ('[campaign]\nnominal = { speed_kmh = 60.0 }\n[grid]\nspeed_kmh = [50.0]\n',
     "campaign.nominal.speed_kmh"),
    ('[campaign]\nnominal = { sprung_mass_scale = 1.0 }\n[grid]\ncontroller = ["passive"]\n'
     '[monte_carlo]\nsamples = 2\n[monte_carlo.ranges]\nsprung_mass_scale = [0.8, 1.3]\n',
     "campaign.nominal.sprung_mass_scale"),
])
def test_bad_grids_and_nominal_values_are_named(tmp_path, text, field):
    with pytest.raises(ConfigError) as err:
        spec.load(write(tmp_path, text))
    assert err.value.field == field, err.value


def test_a_95_percent_interval_is_students():
    mean, half = summary.mean_ci([1.0, 2.0, 3.0])
    assert mean == 2.0 and half == pytest.approx(4.302653 * 1.0 / np.sqrt(3), rel=1e-6)
    assert np.isnan(summary.mean_ci([1.0])[1])
