import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from suspension_hil.cli import main
from tests.helpers.regression import regression_metrics
from suspension_hil.sim.lockstep import simulate

ROOT = Path(__file__).resolve().parents[1]
REQUIRED = ("body_acc_rms", "body_acc_peak", "body_acc_wk_rms", "susp_travel_max",
            "susp_travel_rms", "tyre_load_ratio_rms", "tyre_load_ratio_max", "force_rms",
            "force_peak")


@pytest.mark.unit
def test_seeded_closed_loop_regression():
    stored = json.loads((ROOT / "tests/data/closed_loop_regression.json").read_text())
    fresh = regression_metrics()
    assert fresh["scenario"] == stored["scenario"]
    for block in ("metrics", "metrics_linear_tyre"):
        for law, metrics in stored[block].items():
            for key, value in metrics.items():
                assert fresh[block][law][key] == pytest.approx(value, rel=1e-6, abs=1e-12), \
                    (block, law, key)


@pytest.mark.unit
def test_lockstep_simulation_is_deterministic(scenario):
    a = simulate(scenario(law="fapismc-designed", seed=9))
    b = simulate(scenario(law="fapismc-designed", seed=9))
    c = simulate(scenario(law="fapismc-designed", seed=10))
    assert np.array_equal(a.x, b.x) and np.array_equal(a.force, b.force)
    assert not np.array_equal(a.x, c.x)


@pytest.mark.unit
def test_command_acts_one_cycle_later(scenario):
    tr = simulate(scenario(law="lqr-comfort", duration=0.2,
                           plant={"actuator": {"rate_limit_n_per_s": 1e12}}))
    assert tr.force[0] == 0.0
    assert np.allclose(tr.force[1:], tr.force_cmd[:-1])


@pytest.mark.unit
def test_sim_json_has_the_metrics_and_the_resolved_configuration(capsys):
    assert main(["sim", "--road", "iso8608:C", "--controller", "skyhook", "--duration", "0.5",
                 "--seed", "3", "--rate", "500", "--speed", "40", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in REQUIRED:
        assert isinstance(out["metrics"][key], float)
    sc = out["scenario"]
    assert sc["plant"]["road"] == "iso8608:C" and sc["plant"]["speed_kmh"] == 40.0
    assert sc["controller"]["law"] == "skyhook" and sc["controller"]["rate_hz"] == 500.0
    assert sc["run"] == {"duration_s": 0.5, "seed": 3, "trace_segment_s": 300.0,
                         "offline_link": False}


@pytest.mark.unit
def test_run_folder_repeats_from_its_own_scenario(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["sim", "--road", "bump", "--controller", "fapismc-paper", "--duration", "1",
                 "--out", str(out), "--json"]) == 0
    first = json.loads(capsys.readouterr().out)["metrics"]
    for name in ("scenario.toml", "metrics.json", "traces.npz", "plots/kf_estimate.png",
                 "plots/signals.png"):
        assert (out / name).is_file(), name
    traces = np.load(out / "traces.npz")
    assert len(traces["t"]) == 1000 and "sigma" in traces and "xhat_body_vel" in traces
    assert main(["sim", "--scenario", str(out / "scenario.toml"), "--json"]) == 0
    again = json.loads(capsys.readouterr().out)["metrics"]
    assert again == first


@pytest.mark.unit
def test_reproduce_writes_the_report_with_tables_and_figures(tmp_path):
    from suspension_hil.reports.reproduce import reproduce
    report = reproduce(tmp_path, quick=True)
    text = report.read_text()
    for needle in ("Table 3", "MAE exceeds √MSE", "fapismc-designed (ms×1.3)", "k4",
                   "| fapismc-paper |", "the fronts of each family", "| fapismc-preview |",
                   "ISO 8608 D: the best of each family"):
        assert needle in text, needle
    for fig in ("fig7_kf_iso", "fig7b_kf_iso_designed", "fig8_gain_iso", "fig9_iso", "fig10_bump", "fig11_gain_bump",
                "fig12_fronts"):
        assert (tmp_path / "figures" / f"{fig}.png").stat().st_size > 10_000


@pytest.mark.rig
def test_readme_main_command_runs(tmp_path):
    """The README's main command as written (2 s instead of 10), this interpreter's environment
    as the venv; and the reproduction command beside it."""
    env = {**os.environ, "HIL_VENV": sys.prefix}
    readme = (ROOT / "README.md").read_text()
    main = "bash tools/run.sh rig --scenario scenarios/rig_iso_c.toml --out runs/rig"
    assert main in readme
    r = subprocess.run(main.replace("runs/rig", str(tmp_path / "rig")).split() + ["--duration", "2"],
                       cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp_path / "rig/metrics.json").read_text())["complete"]
    assert (tmp_path / "rig/report.md").is_file()
    r = subprocess.run(["bash", str(ROOT / "tools/run.sh"), "reproduce", "--quick", "--out",
                        str(tmp_path / "repro")], env=env, capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "repro/report.md").is_file()


@pytest.mark.rig
def test_bench_suite_writes_its_report_with_every_section(tmp_path):
    r = subprocess.run([sys.executable, "-m", "suspension_hil.cli", "bench", "--quick", "--out",
                        str(tmp_path)], cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr
    b = json.loads((tmp_path / "bench.json").read_text())
    sim = b["simulation"]
    assert all(v < 1e-6 for law in sim["agreement"].values() for v in law.values())
    assert set(sim["agreement"]["passive"]) == {"python_control", "scipy_dlsim", "scipy_lsim"}
    assert all(v["hil_sim"] > 0 for v in sim["x_realtime"].values())
    assert b["controller_step_us"]["fapismc-designed"]["p50"] > 0
    for path in ("codec", "codec_and_monitor", "raw_cantools", "command",
                 "command_authenticated"):                        # measured, never judged here
        c = b["codec_frame_us"][path]
        assert c["n"] == 2000 and 0 < c["p50"] <= c["p99"] <= c["max"], (path, c)
    for k in ("plain_udp", "virtual", "udp_multicast", "hil_udp"):
        assert b["transport_rtt_us"][k]["n"] > 400, k
    assert set(b["rig"]) == {"500", "1000", "2000"}
    assert b["bus_load"]["250000"]["load"] > 1 > b["bus_load"]["500000"]["load"]
    assert all(v["objects"] > 0 for v in sim["x_realtime"].values())
    k, c = b["campaigns"]["kernel"], b["campaigns"]["campaign"]
    assert k["kernel_x_realtime_best"] >= k["x_realtime_best"] > 0
    assert k["all_cores"]["kernel_x_realtime_best"] >= k["all_cores"]["x_realtime_best"] > 0
    assert c["runs"] == 200 and c["wall_s"] > 0 and c["peak_rss_mib"]["largest_worker"] > 0
    for k in ("native", "fmu_2.0", "fmu_3.0", "fmu_me_2.0"):       # the FMU plants, measured
        assert b["plant_cycle_us"][k]["p50"] > 0, k
    st = b["startup"]                                              # whole processes, 2 rounds
    assert all(len(v) == 2 and min(v) > 0 for v in st["wall_s"].values()), st
    assert set(st["targets"]) == {"sim_vs_import_control", "help_vs_import_control"}
    md = (tmp_path / "bench.md").read_text()
    for heading in ("Start-up, whole processes", "Offline simulation", "Controller step", "Codec", "Round trips",
                    "Loop wake-up", "The rig", "Bus load", "Campaigns"):
        assert heading in md, heading
