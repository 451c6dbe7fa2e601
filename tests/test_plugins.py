"""Users' control laws as plugins: the example package installed from examples/ is a controller
like the built-in ones in `hil sim` and `hil rig`; broken plugins are named before any run."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from suspension_hil.config import ConfigError
from suspension_hil.scenario import resolve
from suspension_hil.sim.lockstep import simulate
from tests.helpers.rig import HIL, PORT, ROOT, metrics, rig

EXAMPLE = ROOT / "examples" / "groundhook-law"


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """The example package installed the ordinary way (pip, offline) into a folder of its
    own, which the tests put on the path: the environment itself is left as it was."""
    target = tmp_path_factory.mktemp("plugins")
    r = subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps",
                        "--no-build-isolation", "--no-index", "--target", str(target),
                        str(EXAMPLE)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    return target


@pytest.mark.unit
def test_the_example_plugin_with_no_groundhook_is_the_built_in_skyhook(installed, monkeypatch):
    monkeypatch.syspath_prepend(str(installed))
    base = {"run": {"duration_s": 2.0}, "plant": {"road": "iso8608:C"}}
    plugin = simulate(resolve({**base, "controller": {
        "law": "groundhook", "options": {"c_sky": 2500.0, "c_ground": 0.0}}}))
    builtin = simulate(resolve({**base, "controller": {"law": "skyhook",
                                                       "skyhook_c_n_s_per_m": 2500.0}}))
    np.testing.assert_array_equal(plugin.force, builtin.force)
    np.testing.assert_array_equal(plugin.x, builtin.x)
    assert np.all(np.isnan(builtin.sigma)) and np.all(np.isfinite(plugin.sigma[1:]))
    # its own named signals are trace columns, and Rerun entities under /control/law
    cols = plugin.columns()
    np.testing.assert_array_equal(cols["law_sky_n"] + cols["law_ground_n"], plugin.force_cmd)
    assert not np.any(cols["law_ground_n"])
    from suspension_hil.signals import rerun_signals
    assert set(rerun_signals(cols, "plant", "controller")["/control/law"]) == {"sky_n", "ground_n"}


BROKEN = {
    "noimport": ("no_such_module_anywhere:make", "failed to load: ModuleNotFoundError"),
    "raises": ("broken_laws:raises", "failed to load: ValueError: c_sky must be positive"),
    "nostep": ("broken_laws:no_step", "gives a law without step()"),
    "nan": ("broken_laws:nan_force", "must return a finite number"),
    "badsignals": ("broken_laws:bad_signals", "`signals` must map names"),
    "stepfails": ("broken_laws:step_fails", "a step from rest raised ZeroDivisionError"),
}


@pytest.fixture
def broken(tmp_path, monkeypatch):
    """Plugins declared the way an installed package declares them (a dist-info folder with
    entry_points.txt), each broken in its own way."""
    info = tmp_path / "broken_laws-0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: broken-laws\nVersion: 0\n")
    (info / "entry_points.txt").write_text(
        "[suspension_hil.laws]\n" + "".join(f"{n} = {v}\n" for n, (v, _) in BROKEN.items()))
    (tmp_path / "broken_laws.py").write_text('''
class _NoStep:
    def reset(self): pass
class _Nan(_NoStep):
    def step(self, x, innovation): return float("nan")
class _Fails(_NoStep):
    def step(self, x, innovation): return 1 / 0
def raises(context): raise ValueError("c_sky must be positive")
def no_step(context): return _NoStep()
def nan_force(context): return _Nan()
def step_fails(context): return _Fails()
class _BadSignals(_Nan):
    signals = {"not a name": 1.0}
    def step(self, x, innovation): return 0.0
def bad_signals(context): return _BadSignals()
''')
    monkeypatch.syspath_prepend(str(tmp_path))
    return tmp_path


@pytest.mark.unit
@pytest.mark.parametrize("name", sorted(BROKEN))
def test_a_broken_plugin_is_named_before_any_run(broken, name):
    from controller_rt.controller import build_controller
    s = resolve({"controller": {"law": name}})            # the name is known...
    with pytest.raises(ConfigError) as err:
        build_controller(s.controller)                    # ...and loading it says what broke
    assert err.value.field == "controller.law" and err.value.value == name
    assert f"plugin {name!r}" in str(err.value) and BROKEN[name][1] in str(err.value)


@pytest.mark.unit
def test_an_unknown_law_lists_the_installed_plugins(installed, monkeypatch):
    monkeypatch.syspath_prepend(str(installed))
    with pytest.raises(ConfigError, match="known: passive, .*groundhook"):
        resolve({"controller": {"law": "groundhog"}})


@pytest.mark.rig
def test_the_example_plugin_runs_in_hil_sim_and_hil_rig(installed, tmp_path):
    env = {**os.environ, "PYTHONPATH": str(installed)}
    r = subprocess.run(HIL + ["sim", "--controller", "groundhook", "--road", "iso8608:C",
                              "--duration", "2", "--json"], cwd=ROOT, capture_output=True,
                       text=True, timeout=300, env=env)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["scenario"]["controller"]["law"] == "groundhook"
    scenario = tmp_path / "s.toml"
    scenario.write_text(f'[run]\nduration_s = 2.0\n[plant]\nroad = "iso8608:C"\n[controller]\n'
                        f'law = "groundhook"\n[controller.options]\nc_ground = 500.0\n'
                        f'[link.bus]\nport = {PORT + 40}\n')
    r, out = rig(tmp_path, "--scenario", str(scenario), "--no-trace", env=env)
    assert r.returncode == 0, r.stderr
    m = metrics(out)
    assert m["complete"] and json.loads((out / "controller.json").read_text())["law"] == "groundhook"
    assert m["metrics"]["force_rms"] > 0
    # the plugin's law on the bus: CmdLaw 255, its sigma (the body velocity) in the trace
    ctrl = np.load(out / "controller_trace.npz")
    assert np.isfinite(ctrl["sigma"]).mean() > 0.9
    assert np.abs(ctrl["law_ground_n"]).max() > 0 and "law_sky_n" in np.load(out / "traces.npz")


@pytest.mark.rig
def test_hil_rig_refuses_a_broken_plugin_before_starting_anything(broken, tmp_path):
    env = {**os.environ, "PYTHONPATH": str(broken)}
    r = subprocess.run(HIL + ["rig", "--controller", "nostep", "--out", str(tmp_path / "run")],
                       cwd=ROOT, capture_output=True, text=True, timeout=120, env=env)
    assert r.returncode == 2 and "plugin 'nostep'" in r.stderr, r.stderr
    assert not (tmp_path / "run").exists()
