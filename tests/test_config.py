import math

import pytest

from pathlib import Path

from suspension_hil.config import ConfigError, load_toml
from suspension_hil.cli import main
from suspension_hil.scenario import resolve

pytestmark = pytest.mark.unit


@pytest.mark.parametrize("data, field, value", [
    ({"controller": {"law": "pid"}}, "controller.law", "pid"),
    ({"plant": {"road": "cobbles"}}, "road", "cobbles"),
    ({"plant": {"road": "iso8608:Z"}}, "road.class", "Z"),
    ({"plant": {"params": {"ms_kg": -290.0}}}, "plant.params.ms_kg", -290.0),
    ({"plant": {"params": {"ks_n_per_m": math.nan}}}, "plant.params.ks_n_per_m", None),
    ({"plant": {"rate_hz": 0.5}}, "plant.rate_hz", 0.5),
    ({"run": {"duration_s": -1.0}}, "run.duration_s", -1.0),
    ({"plant": {"mass": 3.0}}, "plant.mass", 3.0),
    ({"plant": {"sensors": {"body_acc": {"bits": 1}}}}, "plant.sensors.body_acc.bits", 1),
    ({"lidar": {}}, "lidar", {}),
    ({"controller": {"rate_hz": 500.0}}, "controller.rate_hz", 500.0),
])
def test_bad_configuration_names_the_field_and_value(data, field, value):
    with pytest.raises(ConfigError) as info:
        resolve(data)
    err = info.value
    assert err.field.endswith(field), err
    if value is not None:
        assert err.value == value
    else:
        assert math.isnan(err.value)
    assert field.split(".")[-1] in str(err)


def test_cli_rejects_bad_input_with_a_message_and_exit_2(capsys):
    assert main(["sim", "--controller", "pid", "--duration", "0.1"]) == 2
    err = capsys.readouterr().err
    assert "controller.law" in err and "'pid'" in err
    assert main(["sim", "--rate", "0.2", "--duration", "0.1"]) == 2
    assert "rate_hz = 0.2" in capsys.readouterr().err


def test_unreadable_scenario_file_is_named(tmp_path, capsys):
    missing = tmp_path / "nope.toml"
    assert main(["sim", "--scenario", str(missing)]) == 2
    assert "nope.toml" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text("[plant\nroad = 1")
    assert main(["sim", "--scenario", str(bad)]) == 2
    assert "not valid TOML" in capsys.readouterr().err


@pytest.mark.parametrize("path", sorted((Path(__file__).parents[1] / "scenarios").glob("*.toml")))
def test_shipped_scenarios_load(path):
    s = resolve(load_toml(path))
    assert s.steps > 0
