"""Bad input of every kind stops `hil` before anything runs: exit code 2 and a message that names
the field, never a traceback, never a silent default. (tests/test_rig.py checks that `hil rig`
starts no process on such input.)"""
import pytest

from suspension_hil.cli import main

pytestmark = pytest.mark.unit


def run(capsys, *argv):
    code = main(list(argv))
    return code, capsys.readouterr().err


@pytest.mark.parametrize("content, field, why", [
    ('controller = "fapismc-designed"\n', "controller", "must be a table"),
    ("controller = 5\n", "controller", "must be a table"),
    ("plant = []\n", "plant", "must be a table"),
    ("faults = 3\n", "faults", "array of tables"),
    ("[controller]\nkalman = 3\n", "controller.kalman", "must be a table"),
    ("[plant]\nsensors = 3\n", "plant.sensors", "must be a table"),
    ("[run]\nduration_s = 1e-6\n", "run.duration_s", "gives no cycle"),
    ("[run]\nduration_s = 1e6\n", "run.duration_s", "at most 7200000 cycles"),
    ("[run]\nseed = -1\n", "run.seed", "non-negative"),
    ('[timing.plant]\ncpus = "0"\n', "timing.plant.cpus", "must be a list"),
    ("[timing.controller]\nrt_priority = 100\n", "timing.controller.rt_priority", "0..99"),
])
@pytest.mark.parametrize("command", ["sim", "rig"])
def test_a_bad_scenario_is_an_error_naming_the_field(tmp_path, capsys, content, field, why,
                                                      command):
    bad = tmp_path / "bad.toml"
    bad.write_text(content)
    code, err = run(capsys, command, "--scenario", str(bad), "--out", str(tmp_path / "out"))
    assert code == 2 and f"{field} = " in err and why in err, err
    assert not (tmp_path / "out").exists()


def test_a_huge_duration_on_the_command_line_is_refused(capsys):
    code, err = run(capsys, "sim", "--duration", "1e6")
    assert code == 2 and "run.duration_s = 1000000.0" in err and "7200 s at 1000 Hz" in err


@pytest.mark.parametrize("command", ["sim", "rig"])
def test_files_that_are_not_utf8_are_named(tmp_path, capsys, command):
    bad = tmp_path / "latin1.toml"
    bad.write_bytes('[plant]\nroad = "bump"  # caf\xe9\n'.encode("latin-1"))
    code, err = run(capsys, command, "--scenario", str(bad))
    assert code == 2 and "scenario = " in err and "not UTF-8" in err and "0xe9" in err, err
    if command == "rig":
        code, err = run(capsys, "rig", "--faults", str(bad))
        assert code == 2 and "faults = " in err and "not UTF-8" in err, err


@pytest.mark.parametrize("command", ["sim", "rig", "reproduce"])
def test_an_out_that_is_a_file_is_named(tmp_path, capsys, command):
    taken = tmp_path / "taken"
    taken.write_text("not a folder")
    extra = ["--quick"] if command == "reproduce" else ["--duration", "0.01"]
    code, err = run(capsys, command, "--out", str(taken), *extra)
    assert code == 2 and "out = " in err and "is a file" in err, err
    code, err = run(capsys, command, "--out", str(taken / "below"), *extra)
    assert code == 2 and "is a file" in err, err
    assert taken.read_text() == "not a folder"
