"""Speed profiles (plant_rt.speed) and roads laid out in space: a road is the same road in
space whatever the speed, and lift-off per km follows the distance driven."""
import numpy as np
import pytest

from plant_rt.plant import Plant, seeds
from plant_rt.speed import distance_m, speeds_kmh
from suspension_hil.config import ConfigError
from suspension_hil.scenario import resolve
from suspension_hil.sim.lockstep import simulate
from suspension_hil.sim.metrics import scenario_metrics

pytestmark = pytest.mark.unit


def test_ramps_and_recorded_profiles_give_the_speed_at_any_time(tmp_path):
    t = np.array([0.0, 5.0, 10.0, 20.0])
    assert speeds_kmh("constant", 72.0, t, 20.0).tolist() == [72.0] * 4
    assert speeds_kmh("ramp:30:100", 0, t, 20.0) == pytest.approx([30, 47.5, 65, 100])
    assert speeds_kmh("ramp:30:100:10", 0, t, 20.0) == pytest.approx([30, 65, 100, 100])
    f = tmp_path / "speed.csv"
    f.write_text("t_s,speed_kmh\n# a recorded drive\n2,20\n6,60\n")
    assert speeds_kmh(f"csv:{f}", 0, t, 20.0) == pytest.approx([20, 50, 60, 60])
    f.write_text("0,20\n0,30\n")
    with pytest.raises(ConfigError, match="rise"):
        speeds_kmh(f"csv:{f}", 0, t, 20.0)
    # 36 km/h for 1 s at 1 kHz is 10 m; a ramp's distance is its mean speed's
    assert distance_m(np.full(1001, 36.0), 1e-3)[-1] == pytest.approx(10.0)
    assert distance_m(np.linspace(0.0, 72.0, 1001), 1e-3)[-1] == pytest.approx(10.0)


def _plant(profile, road="iso8608:C", seconds=10.0, seed=3):
    s = resolve({"run": {"duration_s": seconds, "seed": seed},
                 "plant": {"road": road, "speed_profile": profile,
                           "preview": {"enabled": True, "noise_std_m": 0.0, "lsb_m": 1e-9,
                                       "dropout_rate": 0.0}}})
    return s, Plant(s.plant, s.run.seed, s.steps)


def test_a_road_is_the_same_road_in_space_whatever_the_speed():
    _, slow = _plant("ramp:40:40")
    _, ramp = _plant("ramp:30:100")
    spec = resolve({"plant": {"road": "iso8608:C"}}).plant.road_spec(seeds(3)[0])
    # each run reads the one layout where its car is, the preview look_ahead_m further on
    for p in (slow, ramp):
        np.testing.assert_array_equal(p.road, spec.heights_at(p.distance_m))
        np.testing.assert_allclose(p.preview, spec.heights_at(p.distance_m[:-1] + 3.5),
                                   atol=1e-9)
    # the slow car covers 111 m in 10 s; the ramp car passes those points at other times
    at = np.linspace(5.0, 100.0, 50)
    np.testing.assert_allclose(np.interp(at, slow.distance_m, slow.road),
                               np.interp(at, ramp.distance_m, ramp.road), atol=2e-5)
    # at a constant speed the layout is the time-based road the paper's runs use
    s, const = _plant("constant")
    np.testing.assert_allclose(spec.heights_at(np.arange(s.steps + 1) * 1e-3 * 50 / 3.6),
                               const.road, atol=1e-12)


def test_the_bump_starts_where_the_car_is_at_the_profiles_first_speed():
    s, p = _plant("ramp:36:72", road="bump", seconds=3.0)
    start = int(np.argmax(p.road > 0))
    assert p.distance_m[start] == pytest.approx(0.5 * 10.0, abs=0.02)    # 0.5 s at 10 m/s
    assert p.road.max() == pytest.approx(0.1, abs=1e-4)


def test_liftoff_per_km_counts_the_distance_a_profile_drives():
    s = resolve({"run": {"duration_s": 5.0}, "plant": {"road": "iso8608:D",
                                                       "speed_profile": "ramp:36:108"},
                 "controller": {"law": "passive"}})
    m = scenario_metrics(simulate(s), s)
    km = 5.0 * 72.0 / 3600.0                       # the ramp's mean speed, 72 km/h
    assert m["tyre_liftoff_events"] > 0
    assert m["tyre_liftoff_events_per_km"] == pytest.approx(m["tyre_liftoff_events"] / km,
                                                            rel=1e-3)


def test_the_speed_sensor_reads_every_period_with_its_noise_bias_and_resolution():
    from plant_rt.speed import SpeedSensorConfig, speed_readings
    true = np.full(20_001, 80.0)
    cfg = SpeedSensorConfig(noise_std_kmh=0.2, bias_fraction=0.03, dropout_rate=0.1)
    r = speed_readings(cfg, true, 1000.0, 20_000, seed=4)
    at = np.arange(0, 20_000, 10)
    assert np.isnan(np.delete(r, at)).all()                       # only at the frame's cycles
    got = r[at]
    lost = np.isnan(got)
    assert 0.08 < lost.mean() < 0.12                              # marked invalid
    assert np.mean(got[~lost]) == pytest.approx(80.0 * 1.03, abs=0.03)   # reads 3 % fast
    assert np.std(got[~lost]) == pytest.approx(0.2, rel=0.1)
    np.testing.assert_allclose(got[~lost] / 0.01, np.round(got[~lost] / 0.01), atol=1e-6)
    np.testing.assert_array_equal(speed_readings(cfg, true, 1000.0, 20_000, seed=4), r)  # seeded
    with pytest.raises(ConfigError) as err:
        SpeedSensorConfig(period_s=0.0105).period_cycles(1000.0)
    assert err.value.field == "speed_sensor.period_s"
    with pytest.raises(ConfigError) as err:
        resolve({"plant": {"speed_sensor": {"bias_fraction": 0.9}}})
    assert err.value.field == "plant.speed_sensor.bias_fraction"


def test_the_plant_sends_its_speed_with_the_preview_sensor_and_leaves_the_rest_untouched():
    on = resolve({"plant": {"road": "iso8608:C", "preview": {"enabled": True}}})
    off = resolve({"plant": {"road": "iso8608:C"}})
    forced = resolve({"plant": {"road": "iso8608:C", "speed_sensor": {"enabled": True}}})
    assert on.plant.sends_speed and not off.plant.sends_speed and forced.plant.sends_speed
    a, b = Plant(forced.plant, 1, 100), Plant(off.plant, 1, 100)
    sa, sb = [a.cycle(0.0) for _ in range(30)], [b.cycle(0.0) for _ in range(30)]
    assert [s.measured for s in sa] == [s.measured for s in sb]   # other streams untouched
    speeds = [s.speed for s in sa]
    assert [k for k, v in enumerate(speeds) if v == v] == [0, 10, 20]
    assert speeds[10] == pytest.approx(50.0, abs=0.5)
