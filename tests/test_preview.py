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


def test_the_speed_schedules_design_points_each_solve_their_riccati_equation():
    """The law's gains at speed v are the first M(v) of one design at the lowest speed; at each
    design point that truncation is the augmented problem's own Riccati solution."""
    from controller_rt.preview import preview_gains
    p, dt = QuarterCarParams(), 1e-3
    model = discretise(continuous_model(p), dt)
    cfg = PreviewLawConfig()
    longest = preview_gains(model, p, cfg.weights, cfg.horizon(dt))
    assert len(longest) == cfg.horizon(dt) == cfg.horizon_at(cfg.min_speed_kmh, dt) == 619
    for speed in (40.0, 50.0, 80.0, 120.0):
        M = cfg.horizon_at(speed, dt)
        d = preview_design(model, p, cfg.weights, M)
        assert riccati_residual(d) < 1e-9, speed
        np.testing.assert_allclose(longest[:M], d["Kw"], rtol=1e-6, err_msg=str(speed))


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
    buf = PreviewBuffer(cfg, dt, fixed_speed_kmh=50.0)
    assert not buf.started and not buf.valid
    road = parse_road("iso8608:C", 50.0, 3)
    h = road.heights(np.arange(3000) * dt + 3.5 / road.speed_mps)
    for v in h[:1000]:
        buf.push(v)
    before = buf.velocities().copy()
    assert len(before) == cfg.horizon_at(50.0, dt) == 241 < buf.M     # M(50 km/h) of M(20)
    for _ in range(40):                                    # ten frames lost
        buf.push(np.nan)
    assert buf.valid and buf.age == 40
    np.testing.assert_allclose(buf.velocities()[:-40], before[40:], atol=1e-9)   # moved on
    assert not buf.velocities()[-(40 - 2 * cfg.smoothing_samples):].any()  # held: flat
    for _ in range(252):                                   # the look-ahead, 3.5 m at 50 km/h
        buf.push(np.nan)
    assert not buf.valid and not buf.velocities().any() and buf.velocity_now() == 0.0
    assert buf.why_not() == "no preview reading ahead of the wheel"


def interp_velocities(buf):
    """w[k..k+M(v)] by np.interp over the buffer's stored samples, oldest first, at the
    wheel's coming steps: the reference the kernel's walk of its rings is held to."""
    from suspension_hil import kernel
    q, s, dt = buf.row, buf.s, buf.dt
    size, pos = buf.size, int(q[kernel.Q_POS])
    positions = q[int(q[kernel.Q_P]) + pos:][:size]
    heights = q[int(q[kernel.Q_H]) + pos:][:size]
    M, step = buf.horizon_now, buf.speed * dt
    where = buf.x + step * (np.arange(M + 2 + 2 * s) - s)
    met = np.interp(where, positions, heights)
    return (met[2 * s + 1:2 * s + 2 + M] - met[:M + 1]) / ((2 * s + 1) * dt)


def test_the_velocities_are_np_interp_of_the_buffers_samples_bit_for_bit():
    """The kernel walks the ring once with the slopes kept as the samples came; that is
    np.interp over the stored samples at the wheel's coming steps, to the bit, at a noisy,
    drifting speed (samples unevenly apart) and across the ring's wrap."""
    cfg, dt = PreviewLawConfig(), 1e-3
    buf = PreviewBuffer(cfg, dt)
    rng = np.random.default_rng(11)
    road = parse_road("iso8608:C", 50.0, 5)
    h = road.heights(np.arange(4000) * dt)
    for k in range(4000):
        buf.push(h[k], 45.0 + 10.0 * k / 4000 + rng.normal(0, 0.5))
        if k % 97 or not buf.valid:
            continue
        expected = interp_velocities(buf)
        assert np.array_equal(buf.velocities(), expected[1:]), k
        assert buf.velocity_now() == expected[0]


def test_at_a_steady_speed_the_velocities_shift_and_equal_np_interp_to_rounding():
    """Between speed readings the buffer shifts the heights the wheel meets by one and
    interpolates only the farthest two; that equals np.interp over the stored samples (and the
    buffer computing every height anew) to rounding, through dropouts and the ring's wrap, and
    a second call at one x gives the same velocities."""
    from suspension_hil import kernel
    cfg, dt = PreviewLawConfig(), 1e-3
    buf = PreviewBuffer(cfg, dt)
    rng = np.random.default_rng(12)
    road = parse_road("iso8608:C", 50.0, 6)
    h = road.heights(np.arange(6000) * dt)
    h[rng.random(6000) < 0.1] = np.nan                      # dropouts: held samples
    q = buf.row
    shifted = checked = 0
    for k in range(6000):
        buf.push(h[k], 50.0 + rng.normal(0, 0.1) if k % 10 == 0 else np.nan)
        got = buf.velocities()
        shifted += bool(q[kernel.Q_SHIFTED])
        if k % 7 or not buf.valid:
            continue
        checked += 1
        np.testing.assert_array_equal(buf.velocities(), got)          # the same x: the same
        expected = interp_velocities(buf)
        np.testing.assert_allclose(got, expected[1:], rtol=0, atol=1e-12 * np.abs(expected).max())
        anew = q.copy()
        anew[kernel.Q_MET_OK] = 0.0
        n = kernel.preview_velocities(anew)
        w = int(anew[kernel.Q_W_AT])
        np.testing.assert_allclose(got, anew[w + 1:w + n], rtol=0,
                                   atol=1e-12 * np.abs(expected).max())
    assert shifted > 0.85 * 6000 and checked > 700        # a reading every 10 cycles


def test_the_road_ahead_is_placed_by_the_distance_the_measured_speed_tells():
    """On a ramp 30 -> 100 km/h in 12 s (1.6 m/s^2) the feed-forward the buffer gives is the
    one of the velocities the wheel meets where it will be, to a few per cent (4.2 %: what is
    left is the horizon's constant speed, 4.6 % alone); the old fixed 50 km/h is 135 % off."""
    from controller_rt.preview import preview_gains
    dt, n, L = 1e-3, 12_000, 3.5
    p = QuarterCarParams()
    from plant_rt.speed import distance_m, speeds_kmh
    v = speeds_kmh("ramp:30:100", 50.0, np.arange(n + 400) * dt, n * dt)
    x = distance_m(v, dt)
    road = parse_road("iso8608:C", 30.0, 5)
    cfg = PreviewLawConfig()
    Kw = preview_gains(discretise(continuous_model(p), dt), p, cfg.weights, cfg.horizon(dt))
    on_bus, fixed = PreviewBuffer(cfg, dt), PreviewBuffer(cfg, dt, fixed_speed_kmh=50.0)
    s, ff = cfg.smoothing_samples, {"bus": [], "fixed": [], "truth": []}
    for k in range(n):
        height = float(road.heights_at(np.array([x[k] + L]))[0])
        on_bus.push(height, v[k] if k % 10 == 0 else np.nan)   # VehicleSpeed every 10 ms
        fixed.push(height)
        if k > 1000 and k % 10 == 0:
            j = np.arange(1, on_bus.horizon_now + 1)
            hx = road.heights_at(np.concatenate((x[k + j + 1 + s], x[k + j - s])))
            ff["truth"].append(Kw[:len(j)] @ (hx[:len(j)] - hx[len(j):]) / ((2 * s + 1) * dt))
            ff["bus"].append(on_bus.weighted_velocity(Kw))
            ff["fixed"].append(fixed.weighted_velocity(Kw))
    truth = np.array(ff["truth"])

    def error(name):
        return np.sqrt(np.mean((np.array(ff[name]) - truth) ** 2) / np.mean(truth ** 2))
    assert on_bus.valid and error("bus") < 0.06, error("bus")
    assert error("fixed") > 0.3, error("fixed")


def test_without_a_valid_speed_the_preview_law_is_its_feedback_law_and_says_why():
    cfg, dt = PreviewLawConfig(), 1e-3
    buf = PreviewBuffer(cfg, dt)
    for k in range(500):
        buf.push(0.01 * np.sin(k / 50), 50.0 if k % 10 == 0 else np.nan)
    assert buf.valid
    for k in range(round(cfg.speed_timeout_s / dt) + 1):         # VehicleSpeed stops
        buf.push(0.0)
    assert not buf.valid and not buf.started and buf.speed_losses == 1
    assert buf.why_not() == "no valid vehicle speed"
    for k in range(300):                                         # back, but at 15 km/h
        buf.push(0.0, 15.0 if k % 10 == 0 else np.nan)
    assert not buf.valid and "outside the preview's range" in buf.why_not()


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
    at 1.2x tyre load instead of -37 %). The speed now comes over the bus, and that is said;
    a fixed speed (speed_source = "scenario") follows the plant's, or one set apart on purpose
    is kept, and either is said before the run."""
    s = resolve({"plant": {"speed_kmh": 80.0}, "controller": {"law": "lqr-preview"}})
    assert s.controller.preview.speed_source == "bus" and s.controller.preview.speed_kmh == 80.0
    apart = resolve({"plant": {"speed_kmh": 80.0},
                     "controller": {"law": "lqr-preview", "preview": {"speed_kmh": 50.0}}})
    assert apart.controller.preview.speed_kmh == 50.0
    (tmp_path / "bus.toml").write_text("[plant.preview]\nenabled = true\n")
    assert main(["sim", "--scenario", str(tmp_path / "bus.toml"), "--controller", "lqr-preview",
                 "--duration", "0.2", "--no-trace", "--json", "--speed", "80"]) == 0
    assert "places the road ahead by the measured speed (VehicleSpeed every 10 ms" \
        in capsys.readouterr().err
    with pytest.raises(ConfigError) as err:          # a preview law on the bus needs the frame
        resolve({"plant": {"preview": {"enabled": True}, "speed_sensor": {"enabled": False}},
                 "controller": {"law": "lqr-preview"}})
    assert err.value.field == "controller.preview.speed_source"
    (tmp_path / "s.toml").write_text("[plant.preview]\nenabled = true\n"
                                     "[controller.preview]\nspeed_kmh = 50.0\n"
                                     "speed_source = \"scenario\"\n")
    args = ["sim", "--scenario", str(tmp_path / "s.toml"), "--speed", "80", "--controller",
            "lqr-preview", "--duration", "0.2", "--no-trace", "--json"]
    assert main(args) == 0
    err = capsys.readouterr().err
    assert "times its preview for 50 km/h" in err and "drives 80 km/h" in err and "+60.0 %" in err
    (tmp_path / "plain.toml").write_text("[plant.preview]\nenabled = true\n"
                                         "[controller.preview]\nspeed_source = \"scenario\"\n")
    assert main(["sim", "--scenario", str(tmp_path / "plain.toml")] + args[3:]) == 0
    assert "times its preview for 80 km/h, the scenario's speed" in capsys.readouterr().err
