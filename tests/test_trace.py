"""Rerun traces: read back with rerun-sdk's own reader and checked against the run's other
outputs, verified by `rerun rrd verify`, optional at run time, and rendered by the web viewer
in headless Chromium."""
import json
import os
import shutil
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

from suspension_hil.runtime.trace import analytics_disabled, disable_analytics, verify

ROOT = Path(__file__).resolve().parents[1]
HIL = [sys.executable, "-m", "suspension_hil.cli"]
PORT = 31000 + os.getpid() % 10000
ARTIFACTS = Path(os.environ.get("HIL_ARTIFACTS", ROOT / "runs" / "test-artifacts"))


def read_rrd(path):
    """'entity/series' -> (sim_time s, values, has wall_time), sorted by sim_time; plus the
    file's recording and blueprint stores. Series names come from the static SeriesLines."""
    from rerun.chunk import RrdReader
    reader = RrdReader(str(path))
    names, parts = {}, defaultdict(list)
    for chunk in reader.stream():
        batch = chunk.to_record_batch()
        cols = batch.schema.names
        entity = str(chunk.entity_path)
        if "SeriesLines:names" in cols:
            names[entity] = batch.column("SeriesLines:names").to_pylist()[-1]
        if "sim_time" in cols and batch.num_rows:
            t = batch.column("sim_time").cast("int64").to_numpy() / 1e9
            v = np.array(batch.column("Scalars:scalars").to_pylist(), dtype=float)
            parts[entity].append((t, v, "wall_time" in cols))
    out = {}
    for entity, chunks in parts.items():
        t = np.concatenate([c[0] for c in chunks])
        v = np.concatenate([c[1] for c in chunks])
        order = np.argsort(t, kind="stable")
        for j, name in enumerate(names[entity]):
            out[f"{entity}/{name}"] = (t[order], v[order, j], all(c[2] for c in chunks))
    return out, reader.recordings(), reader.blueprints()


@pytest.fixture(scope="module")
def rig_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("trace") / "run"
    scenario = out.parent / "s.toml"
    scenario.write_text(f'[run]\nduration_s = 2.0\n[plant]\nroad = "bump"\n'
                        f'[controller]\nlaw = "fapismc-designed"\n[link.bus]\nport = {PORT}\n')
    r = subprocess.run(HIL + ["rig", "--quiet", "--scenario", str(scenario), "--out", str(out)],
                       cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    return out


@pytest.mark.rig
def test_rig_recording_holds_both_nodes_signals_matching_the_run(rig_run):
    signals, recordings, blueprints = read_rrd(rig_run / "recording.rrd")
    assert [r.recording_id for r in recordings] == [f"suspension-hil/{rig_run.name}"]
    assert blueprints, "the default blueprint is in the file"
    plant = np.load(rig_run / "plant_trace.npz")
    ctrl = np.load(rig_run / "controller_trace.npz")
    n, m = len(plant["t"]), len(ctrl["t"])
    assert n == 2000 and m >= 2000
    for entity, column in (("/ride/body_acc", "y_body_acc"), ("/suspension/travel", "x_susp_travel"),
                           ("/force/plant/applied", "force"), ("/tyre/load_ratio", "tyre_load_ratio"),
                           ("/link/plant/fail_safe", "fail_safe")):
        t, v, has_wall = signals[entity]
        assert len(v) == n and has_wall, entity
        np.testing.assert_allclose(t, plant["t"], atol=1e-9)
        np.testing.assert_array_equal(v, plant[column])
    order = np.argsort(ctrl["t"], kind="stable")
    for entity, column in (("/force/controller/commanded", "force_cmd"), ("/control/sigma", "sigma"),
                           ("/estimate/kalman/body_vel", "xhat_body_vel")):
        t, v, _ = signals[entity]
        assert len(v) == m, entity
        np.testing.assert_allclose(t, ctrl["t"][order], atol=1e-9)
        np.testing.assert_array_equal(v, ctrl[column][order])
    merged = np.load(rig_run / "traces.npz")
    np.testing.assert_array_equal(signals["/ride/body_acc"][1], merged["y_body_acc"])
    lateness = signals["/timing/plant/lateness_us"][1]
    assert len(lateness) == n and np.all(np.isfinite(lateness))


@pytest.mark.rig
def test_rerun_verifies_every_recording_the_project_writes(rig_run, tmp_path):
    r = subprocess.run(HIL + ["sim", "--duration", "1", "--controller", "lqr", "--out",
                              str(tmp_path / "sim")], cwd=ROOT, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    sim_signals, _, blueprints = read_rrd(tmp_path / "sim/recording.rrd")
    assert blueprints and len(sim_signals["/ride/body_acc"][1]) == 1000
    for path in (rig_run / "recording.rrd", tmp_path / "sim/recording.rrd"):
        v = verify(path)
        assert v.returncode == 0 and "verified without error" in v.stdout + v.stderr, v.stderr


@pytest.mark.rig
def test_without_rerun_or_with_no_trace_everything_else_works(tmp_path):
    scenario = tmp_path / "s.toml"
    scenario.write_text(f"[run]\nduration_s = 1.0\n[link.bus]\nport = {PORT + 1}\n")
    hidden = {**os.environ, "PYTHONPATH": str(ROOT / "tests/helpers/no_rerun")}
    for name, args, env in (("hidden", [], hidden), ("off", ["--no-trace"], None)):
        out = tmp_path / name
        r = subprocess.run(HIL + ["rig", "--quiet", "--scenario", str(scenario), "--out", str(out),
                                  *args], cwd=ROOT, capture_output=True, text=True, timeout=300,
                           env=env)
        assert r.returncode == 0, r.stderr
        m = json.loads((out / "metrics.json").read_text())
        assert m["complete"] and not m["failure"]
        assert not list(out.glob("*.rrd"))
    assert "rerun-sdk is not installed" in (tmp_path / "hidden/plant.stderr.txt").read_text()


@pytest.mark.unit
def test_a_long_recording_is_written_in_segments_that_merge_whole(tmp_path):
    """A file sink holds an index entry per chunk until its file closes; segments bound that.
    Three files of a 3 s recording in 1 s segments, merged by the rig's own merge: every row
    once, the series named, the parts gone."""
    from suspension_hil.rig.launcher import merge_traces
    from suspension_hil.runtime.trace import TraceRecorder
    n = 3000
    full_t = np.arange(n) * 1e-3
    t, wall = np.full(n, np.nan), np.full(n, np.nan)   # filled as a node's loop fills them
    arrays = {"/ride": {"a": np.sin(full_t), "b": full_t * 2}}
    rows = [0]
    rec = TraceRecorder(tmp_path / "plant.rrd", "seg", arrays, t, wall, lambda: rows[0],
                        segment_s=1.0)
    for k in range(0, n, 200):
        t[k:k + 200] = full_t[k:k + 200]
        wall[k:k + 200] = full_t[k:k + 200] + 1.7e9
        rows[0] = k + 200
        rec.flush()
    rec.close()
    assert [p.name for p in rec.parts] == ["plant.rrd", "plant-part1.rrd", "plant-part2.rrd"]
    assert all(verify(p).returncode == 0 for p in rec.parts)
    assert merge_traces(tmp_path) == ""
    assert sorted(p.name for p in tmp_path.glob("*.rrd")) == ["recording.rrd"]
    signals, _, _ = read_rrd(tmp_path / "recording.rrd")
    np.testing.assert_array_equal(signals["/ride/a"][1], arrays["/ride"]["a"])
    np.testing.assert_allclose(signals["/ride/b"][0], full_t, atol=1e-9)


@pytest.mark.unit
def test_analytics_are_turned_off_for_the_user(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path))
    monkeypatch.setenv("HOME", str(tmp_path))
    assert not analytics_disabled()
    assert disable_analytics() and analytics_disabled()


def _browser():
    chromium, driver = shutil.which("chromium"), shutil.which("chromedriver")
    if not (chromium and driver):
        pytest.fail("headless Chromium is needed: apt-get install chromium chromium-driver "
                    "(.ci/run installs them)")
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    options = webdriver.ChromeOptions()
    options.binary_location = chromium
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic",
                "--no-first-run", "--disable-background-networking",
                "--disable-component-update", "--disable-sync", "--window-size=1600,1000",
                "--enable-unsafe-swiftshader",
                "--host-resolver-rules=MAP tel.rerun.io ~NOTFOUND"):  # the web viewer's telemetry
        options.add_argument(arg)
    return webdriver.Chrome(service=Service(driver), options=options)


PLOTTED = 0.006   # share of saturated pixels: the empty viewer has 0.003 (its blue button),
                  # a run's "Ride comfort" tab with its two plots about 0.009


def plot_pixels(png: Path) -> float:
    """Share of saturated pixels (trace lines; the viewer's chrome is grey)."""
    import matplotlib.image as mpimg
    img = mpimg.imread(str(png))[..., :3]
    coloured = (np.max(img, axis=2) - np.min(img, axis=2)) > 0.25   # saturated: a trace line
    return float(coloured.mean())


@pytest.mark.browser
def test_web_viewer_shows_the_recorded_run_in_headless_chromium(rig_run, tmp_path):
    grpc, web = PORT + 2, PORT + 3
    proc = subprocess.Popen(HIL + ["view", str(rig_run), "--port", str(grpc), "--web-port", str(web)],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        assert line.startswith("viewer: http://127.0.0.1:"), (line, proc.stderr.read())
        url = line.split()[1]
        browser = _browser()
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        shot = ARTIFACTS / "web_viewer.png"
        try:
            browser.get(url)
            share = 0.0
            for attempt in range(16):           # the wasm viewer takes seconds to draw
                time.sleep(2.5)
                browser.save_screenshot(str(shot))
                share = plot_pixels(shot)
                if share > PLOTTED:
                    break
                if attempt == 7:
                    browser.refresh()           # it came up before the data: ask again
        finally:
            browser.quit()
        assert share > PLOTTED, f"no plotted traces in {shot} (saturated share {share:.4f})"
    finally:
        proc.terminate()
        proc.wait(20)
