"""A vehicle FMU in the plant's place: the project's own quarter car exported as FMI 2.0 and 3.0
co-simulation FMUs (built here from their C source, nothing downloaded), FMPy's validation, the
FMU plant against the native one in lockstep, a pass-through FMU bit for bit, every kind of bad
FMU refused before a run, and a step that fails mid-run on the live rig."""
import json
import subprocess
import zipfile

import numpy as np
import pytest

from suspension_hil.cli import main
from suspension_hil.config import ConfigError
from suspension_hil.fmu.build import build_fmu, passthrough_spec, quarter_car_spec
from suspension_hil.scenario import resolve
from suspension_hil.sim.lockstep import simulate, simulate_objects
from tests.helpers.rig import HIL, PORT, ROOT, metrics, quiet_run, rig, scenario_file



@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    out = tmp_path_factory.mktemp("fmus")
    built = {}
    for version in ("2.0", "3.0"):
        v = version[0]
        built[f"qc{v}"] = build_fmu(quarter_car_spec(), out / f"quarter_car{v}.fmu", version)
        built[f"pt{v}"] = build_fmu(passthrough_spec(3), out / f"passthrough{v}.fmu", version)
        built[f"fail{v}"] = build_fmu(quarter_car_spec(test_failure=True),
                                      out / f"failing{v}.fmu", version)
    return built


@pytest.mark.unit
@pytest.mark.parametrize("name", ["qc2", "qc3", "pt2", "pt3"])
def test_the_fmus_built_here_pass_fmpys_validation(fmus, name):
    from fmpy.validation import validate_fmu
    assert validate_fmu(str(fmus[name])) == []


def _close(a, b, rtol=1e-9):
    """Equal to `rtol` of the signal's own scale (values cross zero, so not point by point)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    scale = np.max(np.abs(a))
    assert np.max(np.abs(a - b)) <= rtol * scale, np.max(np.abs(a - b)) / scale


@pytest.mark.unit
@pytest.mark.parametrize("version", ["2", "3"])
@pytest.mark.parametrize("road, law", [("bump", "fapismc-designed"), ("iso8608:C", "lqr-comfort"),
                                       ("step:-0.05", "passive")])    # a wheel that lifts
def test_the_quarter_car_fmu_equals_the_native_plant_in_lockstep(fmus, version, road, law):
    base = {"run": {"duration_s": 3.0}, "plant": {"road": road, "sprung_mass_scale": 1.1},
            "controller": {"law": law}}
    if road.startswith("step"):                     # the wheel flies: the tyre that lets it
        base["plant"]["tyre_contact"] = "unilateral"
    native = simulate_objects(resolve(base))
    fmu = simulate(resolve(base, {"plant": {"fmu": str(fmus[f"qc{version}"])}}))
    for field in ("x", "y_true", "tyre_load_ratio", "force"):
        _close(getattr(native, field), getattr(fmu, field))
    np.testing.assert_array_equal(native.y_meas, fmu.y_meas)     # the ADC absorbs 1e-14


@pytest.mark.unit
@pytest.mark.parametrize("version", ["2", "3"])
def test_a_pass_through_fmu_gives_each_input_back_one_step_later_bit_for_bit(fmus, version):
    from suspension_hil.fmu.model import FmuModel
    names = [f"in_{i}" for i in (1, 2, 3)]
    model = FmuModel(fmus[f"pt{version}"], tuple(names), ("out_1", "out_2", "out_3"), steps=50)
    rng = np.random.default_rng(3)
    sent = rng.standard_normal((50, 3)) * 10.0 ** rng.integers(-300, 300, (50, 3))
    got = []
    try:
        for row in sent:
            model.values_in[:] = row.tolist()
            model.step()
            got.append(list(model.values_out))
    finally:
        model.close()
    assert np.array_equal(np.array(got), sent)     # out after the step = in before it
    assert model.report()["cost_us"]["p50"] > 0


def _zip(path, files):
    with zipfile.ZipFile(path, "w") as z:
        for name, data in files.items():
            z.writestr(name, data)
    return path


@pytest.mark.unit
def test_every_bad_fmu_is_refused_before_a_run_naming_what_is_wrong(fmus, tmp_path, capsys):
    good = zipfile.ZipFile(fmus["qc2"])
    md = good.read("modelDescription.xml").decode()
    binary = good.read("binaries/linux64/QuarterCar.so")
    cases = {
        "not a zip": (tmp_path / "text.fmu", "not a zip archive"),
        "no description": (_zip(tmp_path / "empty.fmu", {"x.txt": "x"}), "does not parse"),
        "garbage description": (_zip(tmp_path / "garbage.fmu", {
            "modelDescription.xml": "<fmiModelDescription><nope"}), "does not parse"),
        "no binary here": (_zip(tmp_path / "windows.fmu", {
            "modelDescription.xml": md, "binaries/win64/QuarterCar.dll": b"MZ"}),
            "no binary for this platform (linux64); it has: win64"),
        "fails to instantiate": (_zip(tmp_path / "guid.fmu", {
            "modelDescription.xml": md.replace('guid="{', 'guid="{0'),
            "binaries/linux64/QuarterCar.so": binary}), "failed to instantiate"),
    }
    (tmp_path / "text.fmu").write_text("not an FMU")
    for what, (path, words) in cases.items():
        code = main(["sim", "--plant-fmu", str(path), "--duration", "0.1"])
        err = capsys.readouterr().err
        assert code == 2 and "plant.fmu = " in err and words in err, (what, err)
        assert "Traceback" not in err


@pytest.mark.unit
def test_a_mapping_to_variables_the_fmu_lacks_or_an_input_nobody_drives_is_refused(fmus,
                                                                                     tmp_path):
    with pytest.raises(ConfigError, match="has no variable 'bodyacc'"):
        simulate(resolve({"run": {"duration_s": 0.1}, "plant": {
            "fmu": str(fmus["qc2"]), "fmu_variables": {"body_acc": "bodyacc"}}}))
    with pytest.raises(ConfigError, match="FMU inputs nobody drives: road_velocity"):
        simulate(resolve({"run": {"duration_s": 0.1}, "plant": {
            "fmu": str(fmus["qc2"]), "fmu_variables": {"road_velocity": ""}}}))
    with pytest.raises(ConfigError, match="'ms_kg' is a parameter, not an output"):
        simulate(resolve({"run": {"duration_s": 0.1}, "plant": {
            "fmu": str(fmus["qc3"]), "fmu_variables": {"tyre_defl": "ms_kg"}}}))
    with pytest.raises(ConfigError, match="has no variable 'mass'"):
        simulate(resolve({"run": {"duration_s": 0.1}, "plant": {
            "fmu": str(fmus["qc2"]), "fmu_start": {"mass": 1.0}}}))


@pytest.mark.unit
def test_the_fmu_start_values_set_the_fmus_parameters_and_are_recorded(fmus, tmp_path, capsys):
    out = tmp_path / "sim"
    code = main(["sim", "--plant-fmu", str(fmus["qc2"]), "--duration", "0.5", "--out", str(out),
                 "--no-trace"])
    assert code == 0, capsys.readouterr().err
    info = json.loads((out / "fmu.json").read_text())
    assert info["start"]["ms_kg"] == 290.0 and info["fmi_version"] == "2.0"
    assert len(info["sha256"]) == 64
    heavier = simulate(resolve({"run": {"duration_s": 0.5}, "plant": {
        "fmu": str(fmus["qc2"]), "fmu_start": {"ms_kg": 400.0}}}))
    native = simulate_objects(resolve({"run": {"duration_s": 0.5}, "plant": {
        "params": {"ms_kg": 400.0}}}))
    _close(native.x, heavier.x)


@pytest.mark.unit
def test_hil_export_fmu_writes_the_quarter_car_that_fmpy_accepts(tmp_path, capsys):
    for version in ("2.0", "3.0"):
        path = tmp_path / f"qc{version}.fmu"
        assert main(["export-fmu", str(path), "--fmi-version", version]) == 0
        assert "validated by FMPy: no problems" in capsys.readouterr().out
        assert zipfile.is_zipfile(path)


@pytest.mark.rig
def test_the_fmu_plant_on_the_rig_is_within_the_rig_vs_sim_bounds(fmus, tmp_path):
    """On a quiet run (tests/helpers/rig.quiet_run: a host stall of several ms during the bump,
    seen in CI, puts the plant in fail-safe for 10 cycles and moves the force RMS by 18 %)."""
    def run_once(k):
        r, out = rig(tmp_path, "--scenario", str(scenario_file(tmp_path, port=PORT + 70)),
                     "--plant-fmu", str(fmus["qc3"]), "--no-trace", name=f"try{k}")
        assert r.returncode == 0, (r.stderr, metrics(out)["failure"])
        return metrics(out), out
    m, out, calm, tries = quiet_run(run_once)
    plant = json.loads((out / "plant.json").read_text())
    assert plant["fmu"]["fmi_version"] == "3.0" and plant["fmu"]["cycles"] == 3000
    assert plant["fmu"]["cost_us"]["p50"] > 0
    assert calm, (tries, "this machine is too loaded to compare the rig with hil sim")
    for key in ("body_acc_wk_rms", "force_rms"):
        assert abs(m["rig_vs_sim"][key]) < 0.05, m["rig_vs_sim"]


@pytest.mark.rig
def test_an_fmu_whose_step_fails_mid_run_gives_a_fail_safe_and_a_complete_folder(fmus,
                                                                                 tmp_path):
    scenario = scenario_file(tmp_path, port=PORT + 71,
                             extra='[plant.fmu_start]\nfail_at_s = 1.5\n')
    r, out = rig(tmp_path, "--scenario", str(scenario), "--plant-fmu", str(fmus["fail2"]),
                 "--no-trace")
    assert r.returncode == 1 and "Traceback" not in r.stderr
    m = metrics(out)
    assert "the FMU's step at t = 1.5" in m["failure"], m["failure"]
    plant = json.loads((out / "plant.json").read_text())
    assert plant["stopped_by"] == "plant model failed" and plant["fail_safe_engaged"] >= 1
    assert 1400 <= plant["cycles"] <= 1501
    assert all(state.startswith(("present", "written")) for name, state in m["files"].items()
               if name != "recording.rrd"), m["files"]


@pytest.mark.unit
def test_the_plant_fmu_on_the_command_line_of_a_subprocess(fmus, tmp_path):
    r = subprocess.run(HIL + ["sim", "--plant-fmu", str(fmus["qc2"]), "--duration", "1",
                              "--json"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["metrics"]["body_acc_rms"] > 0
