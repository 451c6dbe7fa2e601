"""A plant FMU on a user's contract: a mapping checked against both sides before any run, and
a pass-through FMU (FMI 2.0 and 3.0) on a DBC of another shape than ours (other IDs, one
extended; big-endian signals; a signal with choices) against an ECU on the bus, its values
crossing the bus and coming back bit for bit one cycle later."""
import json
from pathlib import Path

import cantools
import can
import numpy as np
import pytest

from suspension_hil.cli import main
from suspension_hil.config import ConfigError
from suspension_hil.fmu.build import build_fmu, passthrough_spec, quarter_car_spec
from suspension_hil.mapping import load
from tests.helpers.rig import PORT, ROOT, metrics, rig

DATA = Path(__file__).parent / "data" / "contract"
DBC, MAP = DATA / "other.dbc", DATA / "passthrough.toml"
GEARS = {"Park", "Reverse", "Neutral", "Drive"}


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    out = tmp_path_factory.mktemp("mapped")
    return {v[0]: build_fmu(passthrough_spec(3), out / f"pt{v[0]}.fmu", v) for v in ("2.0", "3.0")} | {
        "qc": build_fmu(quarter_car_spec(), out / "qc.fmu", "2.0")}


def _map(tmp_path, text, name="map.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


GOOD_IN = ('[[inputs]]\nvariable = "in_1"\nmessage = "EcuCmd"\nsignal = "SpeedReq"\n'
           '[[inputs]]\nvariable = "in_2"\nmessage = "EcuCmd"\nsignal = "GearReq"\n'
           '[[inputs]]\nvariable = "in_3"\nmessage = "EcuCmd"\nsignal = "LevelReq"\n')
OUT = '[[outputs]]\nvariable = "out_1"\nmessage = "PlantOut"\nsignal = "Speed"\n'


@pytest.mark.unit
@pytest.mark.parametrize("text, field, words", [
    (GOOD_IN + '[[outputs]]\nvariable = "out_9"\nmessage = "PlantOut"\nsignal = "Speed"\n',
     "outputs[0].variable", "has no such variable"),
    (GOOD_IN + '[[outputs]]\nvariable = "out_1"\nmessage = "Nope"\nsignal = "Speed"\n',
     "outputs[0].message", "not in other.dbc"),
    (GOOD_IN + '[[outputs]]\nvariable = "out_1"\nmessage = "PlantOut"\nsignal = "Sped"\n',
     "outputs[0].signal", "not in message PlantOut of other.dbc"),
    (GOOD_IN + '[[outputs]]\nvariable = "in_1"\nmessage = "PlantOut"\nsignal = "Speed"\n',
     "outputs[0].variable", "is a input of FMU"),
    ('[[inputs]]\nvariable = "in_1"\nmessage = "EcuCmd"\nsignal = "SpeedReq"\n' + OUT,
     "inputs", "inputs that no [[inputs]] entry drives"),
    (GOOD_IN + '[[inputs]]\nvariable = "in_1"\nsource = "time"\n' + OUT, "inputs",
     "driven by one entry only"),
    (GOOD_IN + '[[outputs]]\nvariable = "out_1"\nmessage = "EcuCmd"\nsignal = "SpeedReq"\n',
     "inputs", "cannot also drive"),
    (GOOD_IN + OUT + '[messages.PlantOut]\ne2e = "profile1"\ncrc = "Speed"\ncounter = "OutCnt"\n',
     "messages.PlantOut.crc", "profile 1 puts the crc at bits 0-7"),
    (GOOD_IN + OUT + '[messages.PlantOut]\ne2e = "profile2"\n', "messages.PlantOut.e2e",
     "one of none, profile1"),
    (GOOD_IN + OUT + '[messages.Other]\ne2e = "none"\n', "messages.Other",
     "is not mapped"),
    (GOOD_IN + '[[outputs]]\nvariable = "out_1"\nmessage = "PlantOut"\nsignal = "Speed"\n'
     'scale = 0.0\n', "outputs[0].scale", "must not be 0"),
    (GOOD_IN + '[[outputs]]\nvariable = "out_1"\nsource = "time"\n', "outputs[0].source",
     "outputs go into signals"),
    (GOOD_IN + OUT + '[fmu.start]\nnosuch = 1.0\n', "fmu.start.nosuch", "has no variable"),
    ('extra = 1\n' + GOOD_IN + OUT, "extra", "unknown table"),
])
def test_a_bad_mapping_is_refused_naming_the_field_and_both_sides(fmus, tmp_path, text, field,
                                                                   words):
    with pytest.raises(ConfigError) as err:
        load(_map(tmp_path, text), DBC, str(fmus["2"]))
    assert err.value.field == field and words in str(err.value), str(err.value)


@pytest.mark.unit
def test_the_rig_refuses_a_mapping_before_anything_starts(fmus, tmp_path, capsys):
    bad = _map(tmp_path, GOOD_IN + '[[outputs]]\nvariable = "out_1"\nmessage = "X"\nsignal = "Y"\n')
    out = tmp_path / "o"
    code = main(["rig", "--dbc", str(DBC), "--map", str(bad), "--plant-fmu", str(fmus["2"]),
                 "--controller", "external", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and "outputs[0].message = 'X'" in err and not out.exists(), err
    code = main(["rig", "--dbc", str(DBC), "--map", str(MAP), "--plant-fmu", str(fmus["2"]),
                 "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and "--controller external" in err, err
    code = main(["rig", "--dbc", str(DBC), "--plant-fmu", str(fmus["2"]), "--controller",
                 "external", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and "link.map" in err, err


class EcuOnTheBus:
    """The user's ECU (tests/helpers/ecu.py) as a process beside the rig: what it sent and
    heard is read back when it is done."""

    def __init__(self, port, seconds, out, delay_s=0.0):
        import subprocess
        import sys
        self.out = out
        self.proc = subprocess.Popen([sys.executable, "-m", "tests.helpers.ecu", str(port),
                                      str(seconds), str(out), str(delay_s)], cwd=ROOT)
        self.sent, self.heard = [], []

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.proc.wait(120)
        got = json.loads(self.out.read_text())
        self.sent = [bytes.fromhex(d) for d in got["sent"]]
        self.heard = [can.Message(arbitration_id=i, is_extended_id=e, data=bytes.fromhex(d))
                      for i, e, d in got["heard"]]


@pytest.mark.rig
@pytest.mark.parametrize("version", ["2", "3"])
def test_a_pass_through_fmu_on_another_dbc_gives_the_ecus_values_back_one_cycle_later(
        fmus, tmp_path, version):
    port = PORT + 80 + int(version)
    scenario = tmp_path / "s.toml"
    scenario.write_text(f'[run]\nduration_s = 2.0\n[link]\npeer_timeout_s = 30.0\n'
                        f'[link.bus]\nport = {port}\n'
                        '[[checks]]\nquantity = "signals.PlantOut.Speed.abs_max"\nop = "<="\n'
                        'value = 30.0\n')
    with EcuOnTheBus(port, 25, tmp_path / "ecu.json") as ecu:
        r, out = rig(tmp_path, "--scenario", str(scenario), "--dbc", str(DBC), "--map", str(MAP),
                     "--plant-fmu", str(fmus[version]), "--controller", "external",
                     *(["--no-trace"] if version == "2" else []))
    m = metrics(out)
    assert r.returncode == 0, (r.stderr, m["failure"])
    assert m["link_verdict"]["verdict"] == "clean" and m["bus"]["log"]["verdict"] == "complete"
    trace = np.load(out / "plant_trace.npz")
    assert len(trace["t"]) == 2000
    for sent, back in (("EcuCmd.SpeedReq", "PlantOut.Speed"), ("EcuCmd.GearReq", "PlantOut.Gear"),
                       ("EcuCmd.LevelReq", "PlantOut.Level")):
        took = np.isfinite(trace[sent][:-1])     # cycles whose EcuCmd the monitor vouched for
        assert took.mean() > 0.95, took.mean()   # (a late ECU thread: the fail-safe value, 0)
        assert np.array_equal(trace[back][1:][took], trace[sent][:-1][took]), sent   # bit for bit
        assert np.all(trace[back][1:][~took] == 0.0)
    db = cantools.database.load_file(str(DBC))
    plant_out, cmd = db.get_message_by_name("PlantOut"), db.get_message_by_name("EcuCmd")
    frames = [msg for msg in ecu.heard if msg.arbitration_id == plant_out.frame_id]
    assert len(frames) >= 1500
    raw_sent = {cmd.decode(d, scaling=False)["SpeedReq"] for d in ecu.sent}
    raw_back = [plant_out.decode(bytes(f.data), scaling=False) for f in frames]
    assert {v["Speed"] for v in raw_back[-1000:]} <= raw_sent     # raw bits, not rounded
    assert {str(plant_out.decode(bytes(f.data))["Gear"]) for f in frames[-1000:]} <= GEARS
    info = [msg for msg in ecu.heard if msg.is_extended_id]
    assert info and all(msg.arbitration_id == db.get_message_by_name("PlantInfo").frame_id
                        for msg in info)
    assert m["checks"][0]["state"] == "pass", m["checks"]
    assert json.loads((out / "fmu.json").read_text())["fmi_version"] == f"{version}.0"
    if version == "3":
        from suspension_hil.runtime.trace import verify
        assert verify(out / "recording.rrd").returncode == 0


@pytest.mark.rig
def test_an_ecu_that_falls_silent_engages_the_mapped_plants_fail_safe(fmus, tmp_path):
    """The ECU sends for a second, then stops: the plant's EcuCmd monitor times out and the FMU
    inputs take their fail_safe values, counted and in the events; the run completes."""
    port = PORT + 84
    scenario = tmp_path / "s.toml"
    scenario.write_text(f'[run]\nduration_s = 3.0\n[link]\npeer_timeout_s = 30.0\n'
                        f'[link.bus]\nport = {port}\n')
    with EcuOnTheBus(port, 1.5, tmp_path / "ecu.json", delay_s=4.0):
        r, out = rig(tmp_path, "--scenario", str(scenario), "--dbc", str(DBC), "--map", str(MAP),
                     "--plant-fmu", str(fmus["2"]), "--controller", "external", "--no-trace")
    plant = json.loads((out / "plant.json").read_text())
    assert plant["fail_safe_engaged"] >= 1, plant["events"]
    assert any("EcuCmd not valid" in what for _, what in plant["events"])
    trace = np.load(out / "plant_trace.npz")
    safe = trace["fail_safe"] > 0
    assert safe.any() and np.all(trace["PlantOut.Level"][1:][safe[:-1]] == 0.0)
    assert r.returncode in (0, 1) and "Traceback" not in r.stderr


@pytest.mark.rig
def test_an_ecu_that_never_comes_leaves_a_complete_folder_that_says_so(fmus, tmp_path):
    """No ECU on the bus: the FMU plant gives up after link.peer_timeout_s having stepped
    nothing; the run fails with a folder whose report says no step was made (it raised on the
    FMU's empty step timing), never a traceback."""
    scenario = tmp_path / "s.toml"
    scenario.write_text(f'[run]\nduration_s = 2.0\n[link]\npeer_timeout_s = 2.0\n'
                        f'[link.bus]\nport = {PORT + 128}\n')
    r, out = rig(tmp_path, "--scenario", str(scenario), "--dbc", str(DBC), "--map", str(MAP),
                 "--plant-fmu", str(fmus["2"]), "--controller", "external", "--no-trace")
    assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr
    assert json.loads((out / "fmu.json").read_text())["cycles"] == 0
    report = (out / "report.md").read_text()
    assert "no step was made" in report and "**Failure:" in report, report
    assert metrics(out)["complete"] is False


@pytest.mark.rig
def test_the_native_plant_on_a_users_dbc_with_desk_logs_and_a_replay_of_its_log(tmp_path):
    """No FMU: the native quarter car, mapped by its exported FMU's variable names, against the
    ECU on the user's DBC; a BLF desk log beside can.log holds every frame; `hil replay` of
    can.log feeds the recorded ECU into the plant again and gets the recorded frames back."""
    port = PORT + 86
    mapping = _map(tmp_path, '[[inputs]]\nvariable = "force"\nmessage = "EcuCmd"\n'
                             'signal = "SpeedReq"\nscale = 100.0\n'
                             '[[inputs]]\nvariable = "road_velocity"\nsource = "road_velocity"\n'
                             '[[outputs]]\nvariable = "body_acc"\nmessage = "PlantOut"\n'
                             'signal = "Speed"\n'
                             '[[outputs]]\nvariable = "susp_travel"\nmessage = "PlantOut"\n'
                             'signal = "Level"\nscale = 1000.0\n'
                             '[messages.PlantOut]\ne2e = "profile1"\ncrc = "OutCrc"\n'
                             'counter = "OutCnt"\n'
                             '[messages.EcuCmd]\ne2e = "profile1"\ncrc = "CmdCrc"\n'
                             'counter = "CmdCnt"\n')
    scenario = tmp_path / "s.toml"
    scenario.write_text(f'[run]\nduration_s = 2.0\n[plant]\nroad = "bump"\n'
                        f'[link]\npeer_timeout_s = 30.0\n[link.bus]\nport = {port}\n')
    with EcuOnTheBus(port, 25, tmp_path / "ecu.json"):
        r, out = rig(tmp_path, "--scenario", str(scenario), "--dbc", str(DBC), "--map",
                     str(mapping), "--controller", "external", "--no-trace",
                     "--log", str(tmp_path / "bus.blf"))
    m = metrics(out)
    assert r.returncode == 0, (r.stderr, m["failure"])
    assert m["bus"]["log"]["verdict"] == "complete" and m["fmu"]["model"] == "the native quarter car"
    assert "the native quarter car on other.dbc" in (out / "report.md").read_text()
    log_frames = (out / "can.log").read_text().count("\n")
    assert len(list(can.BLFReader(str(tmp_path / "bus.blf")))) == log_frames
    trace = np.load(out / "plant_trace.npz")
    assert np.abs(trace["PlantOut.Speed"]).max() > 0.1        # the body moves on the bump
    assert main(["replay", str(out / "can.log"), "--tolerance", "0"]) == 0   # frame for frame
