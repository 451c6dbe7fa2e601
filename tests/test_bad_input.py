"""Bad input of every kind stops `hil` before anything runs: exit code 2 and a message that names
the field, never a traceback, never a silent default. (tests/test_rig.py checks that `hil rig`
starts no process on such input.)"""
import os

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


# --- the suite grown to a hundred: scenario values, options, files and paths ------------------
# (content of a scenario file, the field its message must name): run through `hil sim`, which
# resolves a scenario as `hil rig` and both nodes do.
BAD_VALUES = [
    ("[plant]\nspeed_kmh = 1e308\n", "plant.speed_kmh"),
    ("[plant]\nspeed_kmh = 0.0\n", "plant.speed_kmh"),
    ('[plant]\ntyre_contact = "sticky"\n', "plant.tyre_contact"),
    ('[plant]\nspeed_profile = "ramp:30"\n', "plant.speed_profile"),
    ('[plant]\nspeed_profile = "ramp:0:100"\n', "plant.speed_profile"),
    ('[plant]\nspeed_profile = "csv:/nonexistent/speed.csv"\n', "plant.speed_profile"),
    ('[plant]\nspeed_profile = "warp:9"\n', "plant.speed_profile"),
    ('[plant]\nroad = "sine:0.01:2"\nspeed_profile = "ramp:30:60"\n', "plant.road"),
    ('[plant.bump_stop]\nenabled = true\nclearance_m = -0.1\n', "plant.bump_stop.clearance_m"),
    ('[plant]\nrate_hz = 100.0\n[controller]\nrate_hz = 100.0\n[plant.bump_stop]\nenabled = true\n',
     "plant.bump_stop.stiffness_n_per_m2"),
    ('[controller.kalman]\ntyre_contact = "sticky"\n', "controller.kalman.tyre_contact"),
    ('[controller.fapismc_designed]\nanti_windup = "yes"\n', "controller.fapismc_designed.anti_windup"),
    ('[plant]\nroad = "step:0"\n', "plant.road"),
    ("[plant]\nspeed_kmh = -50.0\n", "plant.speed_kmh"),
    ("[plant]\nspeed_kmh = inf\n", "plant.speed_kmh"),
    ("[plant]\nspeed_kmh = nan\n", "plant.speed_kmh"),
    ('[plant]\nspeed_kmh = "fast"\n', "plant.speed_kmh"),
    ("[plant]\nrate_hz = 0.5\n", "plant.rate_hz"),
    ("[plant]\nrate_hz = 1e9\n", "plant.rate_hz"),
    ("[plant.params]\nms_kg = 0.0\n", "plant.params.ms_kg"),
    ("[plant.params]\nms_kg = 1e30\n", "plant.params.ms_kg"),
    ("[plant.params]\nmu_kg = -1.0\n", "plant.params.mu_kg"),
    ("[plant.params]\nks_n_per_m = 1e20\n", "plant.params.ks_n_per_m"),
    ("[plant.params]\nkt_n_per_m = 0.0\n", "plant.params.kt_n_per_m"),
    ("[plant.params]\ncs_n_s_per_m = -5.0\n", "plant.params.cs_n_s_per_m"),
    ("[plant.params]\nct_n_s_per_m = 1e9\n", "plant.params.ct_n_s_per_m"),
    ("[plant.params]\nmass = 300.0\n", "plant.params.mass"),
    ("[plant]\nsprung_mass_scale = 0.0\n", "plant.sprung_mass_scale"),
    ("[plant]\nsprung_mass_scale = 1000.0\n", "plant.sprung_mass_scale"),
    ("[plant.actuator]\nforce_limit_n = 0.0\n", "plant.actuator.force_limit_n"),
    ("[plant.actuator]\nforce_limit_n = 1e13\n", "plant.actuator.force_limit_n"),
    ("[plant.actuator]\nlag_s = -0.1\n", "plant.actuator.lag_s"),
    ("[plant.actuator]\nlag_s = 100.0\n", "plant.actuator.lag_s"),
    ("[plant.actuator]\nrate_limit_n_per_s = 0.0\n", "plant.actuator.rate_limit_n_per_s"),
    ('[plant]\nroad = "bump:5"\n', "plant.road"),
    ('[plant]\nroad = "bump:0.1:1e9"\n', "plant.road"),
    ('[plant]\nroad = "sine:0.01:1e6"\n', "plant.road"),
    ('[plant]\nroad = "step:3"\n', "plant.road"),
    ('[plant]\nroad = "iso8608:Z"\n', "plant.road"),
    ('[plant]\nroad = ""\n', "plant.road"),
    ('[plant]\nroad = "gravel"\n', "plant.road"),
    ('[plant]\nroad = "bump:x"\n', "plant.road"),
    ('[plant]\nroad = "bump:-0.1"\n', "plant.road"),
    ("[plant.sensors.body_acc]\nbits = 1\n", "plant.sensors.body_acc.bits"),
    ("[plant.sensors.susp_travel]\nnoise_std = -1.0\n", "plant.sensors.susp_travel.noise_std"),
    ("[plant.sensors.tyre_defl]\nfull_scale = 0.0\n", "plant.sensors.tyre_defl.full_scale"),
    ("[controller]\nforce_limit_n = 0.0\n", "controller.force_limit_n"),
    ('[controller]\nlaw = "nope"\n', "controller.law"),
    ("[controller]\nskyhook_c_n_s_per_m = -1.0\n", "controller.skyhook_c_n_s_per_m"),
    ("[controller]\nrate_hz = 500.0\n", "controller.rate_hz"),
    ("[controller.kalman]\nspeed_kmh = 1e308\n", "controller.kalman.speed_kmh"),
    ("[controller.kalman]\nforce_std_n = -1.0\n", "controller.kalman.force_std_n"),
    ("[controller.kalman]\nmeasurement_std = [1.0, 2.0]\n", "controller.kalman.measurement_std"),
    ("[link]\nstatus_period_s = 0.0\n", "link.status_period_s"),
    ("[link]\npeer_timeout_s = 1e9\n", "link.peer_timeout_s"),
    ("[link]\nlost_peer_s = -1.0\n", "link.lost_peer_s"),
    ("[link]\nstartup_timeout_s = nan\n", "link.startup_timeout_s"),
    ("[link]\nnominal_bitrate = 0\n", "link.nominal_bitrate"),
    ("[link.bus]\nport = 0\n", "link.bus.port"),
    ("[link.bus]\nport = 70000\n", "link.bus.port"),
    ('[link.bus]\nport = "abc"\n', "link.bus.port"),
    ('[link.bus]\ninterface = "nosuch"\n', "link.bus.interface"),
    ("[link.bus]\nbitrate = -1\n", "link.bus.bitrate"),
    ("[link.monitor]\ntimeout_cycles = 1.0\n", "link.monitor.timeout_cycles"),
    ("[link.monitor]\nrecover_frames = 0\n", "link.monitor.recover_frames"),
    ("[link.monitor]\nmax_errors = 0\n", "link.monitor.max_errors"),
    ('[link]\nsecoc_key_file = "/dev/zero"\n', "link.secoc_key_file"),
    ('[link]\nsecoc_key_file = "/"\n', "link.secoc_key_file"),
    ("[run]\nseed = 1.5\n", "run.seed"),
    ("[run]\ntrace_segment_s = 0.0\n", "run.trace_segment_s"),
    ("[run]\nunknown = 1\n", "run.unknown"),
    ("[timing]\nspin_us = -1.0\n", "timing.spin_us"),
    ('[timing]\noverrun = "panic"\n', "timing.overrun"),
    ("[timing]\ndeadline_fraction = 2.0\n", "timing.deadline_fraction"),
    ('[[faults]]\nkind = "explode"\n', "faults[0]"),
    ('[[faults]]\nkind = "drop"\nprobability = 2.0\n', "faults[0]"),
    ('[[faults]]\nkind = "drop"\nstart_s = 2.0\nstop_s = 1.0\n', "faults[0]"),
    ('[[checks]]\nquantity = "nothing"\nop = "<"\nvalue = 1.0\n', "checks[0]"),
    ("[nosuchsection]\nx = 1\n", "nosuchsection"),
]


@pytest.mark.parametrize("content, field", BAD_VALUES, ids=[f for _, f in BAD_VALUES])
def test_a_value_beyond_its_physical_or_logical_range_is_named(tmp_path, capsys, content, field):
    bad = tmp_path / "bad.toml"
    bad.write_text(content)
    code, err = run(capsys, "sim", "--scenario", str(bad), "--out", str(tmp_path / "out"))
    assert code == 2 and f"{field}" in err and "Traceback" not in err, err
    assert not (tmp_path / "out").exists()


def _fifo(tmp_path):
    path = tmp_path / "fifo.toml"
    os.mkfifo(path)
    return path


# (argv with {tmp} for the test's folder, what the message must name): options and paths
BAD_ARGS = [
    (["sim", "--speed", "1e308"], "plant.speed_kmh"),
    (["sim", "--speed", "inf"], "plant.speed_kmh"),
    (["sim", "--rate", "0"], "plant.rate_hz"),
    (["sim", "--rate", "abc"], "argument --rate"),
    (["sim", "--duration", "-1"], "run.duration_s"),
    (["sim", "--duration", "nan"], "run.duration_s"),
    (["sim", "--seed", "-5"], "run.seed"),
    (["sim", "--sprung-mass-scale", "0"], "plant.sprung_mass_scale"),
    (["sim", "--road", "nowhere"], "plant.road"),
    (["sim", "--controller", "nope"], "controller.law"),
    (["sim", "--out", ""], "argument --out"),
    (["rig", "--out", ""], "argument --out"),
    (["reproduce", "--out", "", "--quick"], "argument --out"),
    (["sim", "--scenario", ""], "argument --scenario"),
    (["sim", "--junit", ""], "argument --junit"),
    (["sim", "--junit", "{tmp}/no/such/folder/j.xml"], "junit"),
    (["rig", "--junit", "{tmp}/no/such/folder/j.xml", "--out", "{tmp}/o"], "junit"),
    (["rig", "--junit", "{tmp}", "--out", "{tmp}/o"], "junit"),
    (["sim", "--junit", "/proc/junit.xml"], "junit"),
    (["rig", "--log", "bus.txt", "--out", "{tmp}/o"], "--log"),
    (["rig", "--log", "", "--out", "{tmp}/o"], "argument --log"),
    (["rig", "--log", "/proc/bus.blf", "--out", "{tmp}/o"], "--log"),
    (["rig", "-c", "ff11::1%nosuchif", "-i", "hil_udp", "--out", "{tmp}/o"], "link.bus"),
    (["rig", "-c", "ff02::1", "-i", "hil_udp", "--out", "{tmp}/o"], "link.bus.channel"),
    (["rig", "-c", "vcan0", "-i", "hil_udp", "--out", "{tmp}/o"], "link.bus.channel"),
    (["rig", "-i", "nosuch", "--out", "{tmp}/o"], "link.bus.interface = 'nosuch'"),
    (["rig", "--faults", "{tmp}", "--out", "{tmp}/o"], "faults"),
    (["rig", "--faults", "/dev/zero", "--out", "{tmp}/o"], "faults"),
    (["rig", "--scenario", "/dev/zero", "--out", "{tmp}/o"], "scenario"),
    (["sim", "--scenario", "/dev/zero"], "scenario"),
    (["sim", "--scenario", "{tmp}"], "scenario"),
    (["sim", "--scenario", "{tmp}/none.toml"], "scenario"),
    (["replay", "{tmp}"], "log"),
    (["replay", "/dev/zero"], "log"),
    (["campaign", "/dev/zero", "--out", "{tmp}/c"], "campaign"),
    (["view", "{tmp}/none"], "run"),
    (["nosuchcommand"], "invalid choice"),
]


@pytest.mark.parametrize("argv, field", BAD_ARGS, ids=[" ".join(a) for a, _ in BAD_ARGS])
def test_a_bad_option_or_path_is_named_before_anything_runs(tmp_path, capsys, argv, field):
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    code, err = run(capsys, *argv)
    assert code == 2 and field in err and "Traceback" not in err, (code, err)
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("argv", [["sim", "--scenario"], ["rig", "--scenario"],
                                  ["rig", "--faults"], ["replay"]])
def test_a_fifo_is_refused_at_once_not_read_for_ever(tmp_path, argv):
    """A FIFO would block the read and ignore the stop signals: it is refused unopened (a
    subprocess, so that a hang is a timeout of this test, not of the suite)."""
    import subprocess
    import sys
    fifo = _fifo(tmp_path)
    r = subprocess.run([sys.executable, "-m", "suspension_hil.cli", *argv, str(fifo), "--out",
                        str(tmp_path / "o")] if argv[0] != "replay" else
                       [sys.executable, "-m", "suspension_hil.cli", "replay", str(fifo)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "not a regular file" in r.stderr, r.stderr
    assert "Traceback" not in r.stderr


def test_a_huge_scenario_file_is_refused_unread(tmp_path, capsys):
    big = tmp_path / "big.toml"
    with big.open("wb") as f:
        f.truncate(17 << 20)
    code, err = run(capsys, "sim", "--scenario", str(big))
    assert code == 2 and "scenario = " in err and "at most" in err, err


def test_the_suite_holds_a_hundred_malformed_inputs():
    """The issue's count: the cases of this file, each an exit 2 naming the field."""
    cases = (len(BAD_VALUES) + len(BAD_ARGS) + 4 + 1      # the grown suite
             + 11 * 2 + 1 + 2 + 3 * 2)                     # the first tests of this file
    assert cases >= 100, cases
