"""The mapped plant driven cycle by cycle in this process (python-can's virtual bus, a clock
set by the test): Integer and Boolean FMU variables across the user's DBC and back, the types
checked against the signals before any run, the native quarter car on the user's contract,
model exchange, and `hil replay` of a recorded drive into the mapped plant."""
import json
import uuid

import can
import numpy as np
import pytest

from suspension_hil.can.codec import Codec
from suspension_hil.cli import main
from suspension_hil.config import ConfigError
from suspension_hil.fmu.build import build_fmu, passthrough_spec, quarter_car_spec
from suspension_hil.mapping import load
from suspension_hil.scenario import resolve
from tests.test_mapping import DBC, _map

TYPED = (("Real", None), ("Integer", (0, 3)), ("Real", None), ("Boolean", None))
SIGNALS = (("SpeedReq", "Speed"), ("GearReq", "Gear"), ("LevelReq", "Level"),
           ("ReadyReq", "Ready"))
E2E = ('[messages.PlantOut]\ne2e = "profile1"\ncrc = "OutCrc"\ncounter = "OutCnt"\n'
       '[messages.EcuCmd]\ne2e = "profile1"\ncrc = "CmdCrc"\ncounter = "CmdCnt"\n')


def typed_map(overrides: dict | None = None) -> str:
    """in_i <- EcuCmd, out_i -> PlantOut for the four pairs; `overrides` replaces an entry."""
    entries = {}
    for i, (req, back) in enumerate(SIGNALS, 1):
        entries[f"in_{i}"] = f'[[inputs]]\nvariable = "in_{i}"\nmessage = "EcuCmd"\nsignal = "{req}"\n'
        entries[f"out_{i}"] = (f'[[outputs]]\nvariable = "out_{i}"\nmessage = "PlantOut"\n'
                               f'signal = "{back}"\n')
    entries.update(overrides or {})
    return "".join(entries.values()) + E2E


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    out = tmp_path_factory.mktemp("typed")
    types, ranges = zip(*TYPED)
    built = {f"typed{v[0]}": build_fmu(passthrough_spec(4, types=types, ranges=ranges),
                                       out / f"typed{v[0]}.fmu", v) for v in ("2.0", "3.0")}
    built["wide"] = build_fmu(passthrough_spec(4, "Wide", types, ((None, (0, 7), None, None))),
                              out / "wide.fmu", "2.0")
    built["free"] = build_fmu(passthrough_spec(4, "Free", types), out / "free.fmu", "2.0")
    for v in ("2.0", "3.0"):
        built[f"qc_me{v[0]}"] = build_fmu(quarter_car_spec(), out / f"qc_me{v[0]}.fmu", v,
                                          kind="me")
    return built


@pytest.mark.unit
@pytest.mark.parametrize("fmu, overrides, field, words", [
    ("typed2", {"in_2": '[[inputs]]\nvariable = "in_2"\nmessage = "EcuCmd"\nsignal = "SpeedReq"\n'},
     "inputs[1].scale", "not whole numbers"),
    ("free", {}, "outputs[1].signal", "the FMU declares no min/max"),
    ("wide", {}, "outputs[1].signal", "has no choice for"),
    ("typed2", {"in_4": '[[inputs]]\nvariable = "in_4"\nmessage = "EcuCmd"\nsignal = "GearReq"\n'},
     "inputs[3].signal", "takes 0..1"),
    ("typed2", {"in_2": '[[inputs]]\nvariable = "in_2"\nmessage = "EcuCmd"\nsignal = "GearReq"\n'
                        'fail_safe = 0.5\n'}, "inputs[1].fail_safe", "takes whole values 0..3"),
    ("typed3", {"in_2": '[[inputs]]\nvariable = "in_2"\nsource = "time"\n'}, "inputs[1].source",
     "cannot drive Int32 'in_2'"),
    ("typed2", {"out_2": '[[outputs]]\nvariable = "out_2"\nmessage = "PlantOut"\n'
                         'signal = "Gear"\nscale = 0.5\n'}, "outputs[1].scale", "fall off"),
    ("typed2", {"out_4": '[[outputs]]\nvariable = "out_4"\nmessage = "PlantOut"\n'
                         'signal = "Ready"\noffset = 1.0\n'}, "outputs[3].signal", "carries 0..1"),
])
def test_integer_and_boolean_variables_are_checked_against_their_signals(fmus, tmp_path, fmu,
                                                                         overrides, field, words):
    with pytest.raises(ConfigError) as err:
        load(_map(tmp_path, typed_map(overrides)), DBC, str(fmus[fmu]))
    assert err.value.field == field and words in str(err.value), str(err.value)


@pytest.mark.unit
def test_a_mapping_whose_types_agree_loads(fmus, tmp_path):
    m = load(_map(tmp_path, typed_map()), DBC, str(fmus["typed3"]))
    assert m.fmu_inputs == ("in_1", "in_2", "in_3", "in_4")


class _Clock:
    t = 100.0

    def __call__(self):
        return self.t


def ecu_values(k: int) -> dict:
    return {"SpeedReq": (k % 41 - 20) * 0.37, "GearReq": k % 4, "LevelReq": (k % 50) * 0.5,
            "ReadyReq": (k // 3) % 2}


def drive(scenario, cycles: int, lead: int = 3):
    """The mapped plant of `scenario` for `cycles` cycles against an ECU sending EcuCmd each
    cycle (`lead` of them before the first); returns the node and every frame on the bus, in
    order, stamped with the test's clock (what a logger would have)."""
    from suspension_hil.runtime.lifecycle import Mode
    from suspension_hil.sim.linked import build_mapped_plant
    channel, clock = uuid.uuid4().hex, _Clock()
    buses = [can.Bus(interface="virtual", channel=channel) for _ in range(3)]
    plant_bus, ecu_bus, log_bus = buses
    ecu = Codec.from_file(DBC, protected={"EcuCmd", "PlantOut"})
    log = []

    def drain():
        while (msg := log_bus.recv(0)) is not None:
            msg.timestamp = clock.t
            log.append(msg)
    try:
        node = build_mapped_plant(scenario, plant_bus, clock, frame_timestamps=False)
        node.mode = Mode.WAIT
        node.model.read()
        period = 1.0 / scenario.plant.rate_hz
        start = clock.t
        for k in range(-lead, cycles):
            clock.t = start + (k + lead) * period          # the ECU sends; the plant is due
            enc = ecu.encode("EcuCmd", ecu_values(k))
            ecu_bus.send(can.Message(arbitration_id=enc.frame_id, data=enc.data,
                                     is_extended_id=False))
            drain()
            clock.t += period / 4                          # at its due time + a late wake
            while node.handle(0):
                pass
            if k >= 0:
                node.mode = Mode.ACTIVE
                node.cycle(k)
            drain()
        node.model.close()
    finally:
        for bus in buses:
            bus.shutdown()
    return node, log


def _scenario(tmp_path, text, fmu=None, duration=0.2, start=None):
    data = {"run": {"duration_s": duration}, "link": {"dbc": str(DBC),
                                                       "map": str(_map(tmp_path, text))}}
    if fmu:
        data["plant"] = {"fmu": str(fmu)}
    if start:
        data["plant"] = {**data.get("plant", {}), "fmu_start": start}
    return resolve(data)


@pytest.mark.unit
@pytest.mark.parametrize("version", ["2", "3"])
def test_integer_and_boolean_values_cross_the_bus_and_come_back_one_cycle_later(fmus, tmp_path,
                                                                               version):
    s = _scenario(tmp_path, typed_map(), fmus[f"typed{version}"])
    node, log = drive(s, 150)
    assert node.fail_safe_engaged == 0, node.events
    db = Codec.from_file(DBC, protected={"EcuCmd", "PlantOut"})
    back = [db.decode(m.arbitration_id, bytes(m.data)).values for m in log
            if m.arbitration_id == 929]
    assert len(back) == 150
    for k in range(1, 150):          # the value sent before cycle k - 1 comes back at cycle k
        want = ecu_values(k - 1)
        got = back[k]
        assert got["Speed"] == pytest.approx(want["SpeedReq"], abs=1e-9)
        assert int(got["Gear"]) == want["GearReq"] and got["Ready"] == want["ReadyReq"]
        assert got["Level"] == want["LevelReq"]
    trace = node.trace.arrays
    assert set(np.unique(trace["PlantOut.Ready"][:150])) == {0.0, 1.0}
    assert node.model.info.types["in_2"] in ("Integer", "Int32")


NATIVE = ('[[inputs]]\nvariable = "force"\nmessage = "EcuCmd"\nsignal = "SpeedReq"\n'
          'scale = 100.0\n'
          '[[inputs]]\nvariable = "road_velocity"\nsource = "road_velocity"\n'
          '[[outputs]]\nvariable = "susp_travel"\nmessage = "PlantOut"\nsignal = "Level"\n'
          'scale = 1000.0\n'
          '[[outputs]]\nvariable = "body_acc"\nmessage = "PlantOut"\nsignal = "Speed"\n' + E2E)


def _quarter_car_outputs(s, forces):
    """body_acc and susp_travel of plant_rt's quarter car under `forces` on the scenario's road,
    as the mapped plant samples them (outputs at k with force k, then the step)."""
    from plant_rt.quarter_car import QuarterCar
    car = QuarterCar(s.plant.actual_params(), 1.0 / s.plant.rate_hz)
    road = s.plant.road_spec(s.run.seed).heights(np.arange(s.steps + 1) / s.plant.rate_hz)
    w = np.diff(road) * s.plant.rate_hz
    out = []
    for k, f in enumerate(forces):
        acc, travel, _ = car.outputs(f)
        out.append((acc, travel))
        car.step(f, w[k])
    return np.array(out)


@pytest.mark.unit
@pytest.mark.parametrize("plant", ["native", "fmu-me2", "fmu-me3"])
def test_the_quarter_car_on_a_users_dbc_natively_or_as_a_model_exchange_fmu(fmus, tmp_path,
                                                                           plant):
    """No FMU: the native quarter car, under its exported FMU's variable names, on the user's
    DBC; with the model-exchange export (FMPy's forward Euler, 10 substeps) the same mapping
    gives the same drive to the Euler method's error."""
    text = NATIVE if plant == "native" else NATIVE.replace(
        "[messages.PlantOut]", '[fmu]\nsubsteps = 10\n[messages.PlantOut]')
    s = _scenario(tmp_path, text, None if plant == "native" else fmus[f"qc_me{plant[-1]}"],
                  duration=0.5)
    node, log = drive(s, 500)
    db = Codec.from_file(DBC, protected={"EcuCmd", "PlantOut"})
    back = np.array([[db.decode(m.arbitration_id, bytes(m.data)).values[n] for n in
                      ("Speed", "Level")] for m in log if m.arbitration_id == 929])
    forces = [100.0 * ecu_values(k)["SpeedReq"] for k in range(500)]   # received before k
    want = _quarter_car_outputs(s, forces)
    scale = np.abs(want).max(axis=0)
    err = np.abs(back - [[a, 1000.0 * t] for a, t in want]).max(axis=0)
    if plant == "native":
        assert err[0] <= 0.005 + 1e-9 and err[1] <= 0.25 + 1e-9, err    # the signals' steps
        assert node.fmu_report is None and node.model.report()["model"]
    else:
        assert err[0] <= 0.01 * scale[0] + 0.005, (err, scale)          # Euler, 0.1 ms steps
        rep = node.model.report()
        assert rep["interface"] == "model-exchange" and "x 10" in rep["solver"]


def _record(tmp_path, text, fmu, cycles=120, start=None):
    """A recorded drive: scenario.toml and can.log of a run folder."""
    from suspension_hil.runtime.record import write_text
    folder = tmp_path / "run"
    folder.mkdir()
    s = _scenario(tmp_path, text, fmu, duration=cycles / 1000.0, start=start)
    node, log = drive(s, cycles)
    lines = [f"({m.timestamp:.6f}) vcan0 {m.arbitration_id:03X}#{bytes(m.data).hex().upper()}"
             for m in log]
    write_text(folder / "can.log", "\n".join(lines) + "\n")
    from suspension_hil.rig.runfolder import write_scenario
    write_scenario(folder, s.to_dict())
    (folder / "plant.json").write_text(json.dumps({"cycles": cycles}))
    return folder


@pytest.mark.unit
def test_hil_replay_feeds_a_recorded_ecu_into_the_mapped_plant(fmus, tmp_path, capsys):
    folder = _record(tmp_path, typed_map(), fmus["typed2"])
    code = main(["replay", str(folder / "can.log"), "--tolerance", "0", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and out["same"] and out["recorded"] == 120 == out["identical"], out
    # a changed plant (another FMU with out_1 doubled) shows where it differs, by how much
    changed = folder.parent / "changed.toml"
    changed.write_text(typed_map({"out_1": '[[outputs]]\nvariable = "out_1"\nmessage = '
                                           '"PlantOut"\nsignal = "Speed"\nscale = 2.0\n'}))
    scenario = (folder / "scenario.toml").read_text()
    mapping = resolve(__import__("tomllib").loads(scenario)).link.map
    (folder / "changed.toml").write_text(scenario.replace(mapping, str(changed)))
    code = main(["replay", str(folder / "can.log"), "--scenario", str(folder / "changed.toml"),
                 "--tolerance", "0", "--json"])
    out = json.loads(capsys.readouterr().out)
    per = out["messages"]["PlantOut"]
    assert code == 1 and not out["same"] and per["first_difference"] is not None
    assert set(per["max_abs_diff"]) == {"Speed", "OutCrc"} and per["max_abs_diff"]["Speed"] > 0


@pytest.mark.unit
def test_hil_replay_refuses_a_log_that_does_not_hold_the_whole_run(fmus, tmp_path, capsys):
    folder = _record(tmp_path, typed_map(), fmus["typed2"], cycles=50)
    (folder / "plant.json").write_text(json.dumps({"cycles": 80}))
    code = main(["replay", str(folder / "can.log")])
    err = capsys.readouterr().err
    assert code == 2 and "a run of 80 cycles sends 80" in err and "holds 50" in err, err
