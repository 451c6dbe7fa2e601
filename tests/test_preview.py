"""Road preview, the law and the sensor: the sensor reads the road ahead, the preview gains solve their Riccati
equation, a preview law without a preview is its feedback law exactly, dropouts fade the
feed-forward instead of stepping it, and on a short seeded ISO C run the preview buys comfort
without paying in road holding."""
import numpy as np
import pytest

from controller_rt.controller import build_controller
from controller_rt.preview import PreviewBuffer, PreviewLawConfig, preview_design, riccati_residual
from plant_rt.plant import Plant, PlantConfig
from plant_rt.preview import PreviewConfig, preview_heights
from plant_rt.roads import parse_road
from suspension_hil.cli import main
from suspension_hil.config import ConfigError
from suspension_hil.scenario import resolve
from suspension_hil.sim.lockstep import simulate
from suspension_hil.sim.metrics import physical_metrics
from suspension_hil.vehicle.model import QuarterCarParams, continuous_model, discretise

pytestmark = pytest.mark.unit


def scenario(law, seed=1, duration=10.0, preview=True, **plant_preview):
    return resolve({"run": {"duration_s": duration, "seed": seed},
                    "plant": {"road": "iso8608:C", "preview": {"enabled": preview,
                                                               **plant_preview}},
                    "controller": {"law": law}})


def test_the_sensor_reads_the_road_a_look_ahead_in_front_of_the_wheel():
    road = parse_road("iso8608:C", 50.0, 3)
    ideal = PreviewConfig(enabled=True, noise_std_m=0.0, lsb_m=1e-12, dropout_rate=0.0)
    h = preview_heights(ideal, road, road.speed_mps, 1e-3, 2000, seed=1)
    ahead = road.heights(np.arange(2000) * 1e-3 + 3.5 / road.speed_mps)
    np.testing.assert_allclose(h, ahead, atol=1e-12)
    noisy = PreviewConfig(enabled=True)                     # the target conditions
    h = preview_heights(noisy, road, road.speed_mps, 1e-3, 40_000, seed=1)
    lost = np.isnan(h)
    assert 0.08 < lost.mean() < 0.12                        # 10 % of frames
    assert not (np.diff(lost.reshape(-1, 4).astype(int), axis=1)).any()   # whole frames
    err = h[~lost] - road.heights(np.arange(40_000) * 1e-3 + 3.5 / road.speed_mps)[~lost]
    assert np.std(err) == pytest.approx(0.002, rel=0.05)
    np.testing.assert_allclose(h[~lost] / 1e-4, np.round(h[~lost] / 1e-4), atol=1e-6)
    again = preview_heights(noisy, road, road.speed_mps, 1e-3, 40_000, seed=1)
    np.testing.assert_array_equal(np.isnan(again), lost)   # seeded
    # the plant's other random streams are untouched by switching the sensor on
    on, off = (Plant(PlantConfig(road="iso8608:C", preview=PreviewConfig(enabled=e)), 1, 500)
               for e in (True, False))
    assert [on.cycle(0.0).measured for _ in range(50)] == \
        [off.cycle(0.0).measured for _ in range(50)]


def test_the_preview_gains_solve_their_riccati_equation():
    from controller_rt import design
    p = QuarterCarParams()
    model = discretise(continuous_model(p), 1e-3)
    weights = PreviewLawConfig().weights
    short, long = (preview_design(model, p, weights, m) for m in (5, 240))
    for d in (short, long):
        assert riccati_residual(d) < 1e-9
        # the x block of the solution is the comfort LQR's: the feedback gain is the same
        np.testing.assert_allclose(d["K"][:4], design.comfort_lqr_gain(model, p, weights),
                                   rtol=1e-6)
    # a previewed sample's gain depends on how far ahead it is, not on how far one looks
    np.testing.assert_allclose(short["Kw"], long["Kw"][:5], rtol=1e-6)


@pytest.mark.parametrize("law, feedback", [("lqr-preview", "lqr-comfort"),
                                           ("fapismc-preview", "fapismc-designed")])
def test_a_preview_law_without_a_preview_is_its_feedback_law(law, feedback):
    weights = {"w_tyre": PreviewLawConfig().weights.w_tyre}
    off = resolve({"run": {"duration_s": 2.0}, "plant": {"road": "iso8608:C"},
                   "controller": {"law": law}})
    ref = resolve({"run": {"duration_s": 2.0}, "plant": {"road": "iso8608:C"},
                   "controller": {"law": feedback, "comfort": weights}})
    a, b = simulate(off), simulate(ref)
    np.testing.assert_array_equal(a.force_cmd, b.force_cmd)
    np.testing.assert_array_equal(a.x, b.x)


def test_a_dropout_fades_the_feed_forward_and_the_filter_keeps_the_last_samples():
    cfg, dt = PreviewLawConfig(), 1e-3
    buf = PreviewBuffer(cfg, dt)
    assert not buf.started and not buf.valid
    road = parse_road("iso8608:C", 50.0, 3)
    h = road.heights(np.arange(3000) * dt + 3.5 / road.speed_mps)
    for v in h[:1000]:
        buf.push(v)
    before = buf.velocities().copy()
    for _ in range(40):                                    # ten frames lost
        buf.push(np.nan)
    assert buf.valid and buf.age == 40
    np.testing.assert_array_equal(buf.velocities()[:-40], before[40:])   # moved on
    assert not buf.velocities()[-(40 - 2 * cfg.smoothing_samples):].any()  # held: flat
    for _ in range(buf.D):
        buf.push(np.nan)
    assert not buf.valid and not buf.velocities().any() and buf.velocity_now() == 0.0


def test_dropouts_degrade_gracefully_no_step_beyond_the_rate_limit():
    dt = 1e-3
    clean = simulate(scenario("fapismc-preview", dropout_rate=0.0))
    lossy = simulate(scenario("fapismc-preview", dropout_rate=0.5))
    rate_step = PlantConfig().actuator.rate_limit_n_per_s * dt
    for t in (clean, lossy):
        assert np.abs(np.diff(t.force_cmd)).max() <= rate_step
    m_clean, m_lossy = (physical_metrics(t, 1000.0, 50.0) for t in (clean, lossy))
    assert m_lossy["body_acc_wk_rms"] < 1.15 * m_clean["body_acc_wk_rms"]


def test_on_a_short_seeded_iso_c_run_preview_buys_comfort_without_lifting_the_wheel():
    passive = physical_metrics(simulate(scenario("passive")), 1000.0, 50.0)
    for law in ("lqr-preview", "fapismc-preview"):
        m = physical_metrics(simulate(scenario(law)), 1000.0, 50.0)
        assert m["body_acc_wk_rms"] < 0.62 * passive["body_acc_wk_rms"], law     # >= 38 %
        assert m["tyre_load_ratio_rms"] <= passive["tyre_load_ratio_rms"], law
        assert m["tyre_unloading_max"] < 1.0 and m["susp_travel_max"] <= 0.08, law


def test_a_preview_law_without_a_sensor_says_so_and_bad_settings_are_named(capsys):
    with pytest.raises(ConfigError) as err:
        PreviewLawConfig(look_ahead_m=0.01).horizon(1e-3)
    assert err.value.field == "preview.look_ahead_m"
    with pytest.raises(ConfigError) as err:
        resolve({"plant": {"preview": {"dropout_rate": 1.0}}})
    assert err.value.field == "plant.preview.dropout_rate"
    build_controller(scenario("lqr-preview").controller)
    assert main(["sim", "--controller", "lqr-preview", "--duration", "0.2"]) == 0
    assert "sees no road ahead" in capsys.readouterr().err        # a preview law without one


def test_the_preview_is_timed_for_the_scenarios_speed_and_a_different_one_is_said(capsys,
                                                                                    tmp_path):
    """`--speed 80` once left the preview laws timed for 50 km/h, silently (ISO B: -11 % Wk
    at 1.2x tyre load instead of -37 %). The controller's speeds now follow the plant's; one
    set apart on purpose is kept, and said before the run."""
    s = resolve({"plant": {"speed_kmh": 80.0}, "controller": {"law": "lqr-preview"}})
    assert s.controller.preview.speed_kmh == 80.0
    apart = resolve({"plant": {"speed_kmh": 80.0},
                     "controller": {"law": "lqr-preview", "preview": {"speed_kmh": 50.0}}})
    assert apart.controller.preview.speed_kmh == 50.0
    (tmp_path / "s.toml").write_text("[plant.preview]\nenabled = true\n"
                                     "[controller.preview]\nspeed_kmh = 50.0\n")
    args = ["sim", "--scenario", str(tmp_path / "s.toml"), "--speed", "80", "--controller",
            "lqr-preview", "--duration", "0.2", "--no-trace", "--json"]
    assert main(args) == 0
    err = capsys.readouterr().err
    assert "times its preview for 50 km/h" in err and "drives 80 km/h" in err and "+60.0 %" in err
    (tmp_path / "plain.toml").write_text("[plant.preview]\nenabled = true\n")
    assert main(["sim", "--scenario", str(tmp_path / "plain.toml")] + args[3:]) == 0
    assert "times its preview for 80 km/h, the scenario's speed" in capsys.readouterr().err
