import numpy as np
import pytest
from scipy.integrate import solve_ivp

from plant_rt.actuator import Actuator, ActuatorConfig
from plant_rt.quarter_car import QuarterCar
from plant_rt.roads import parse_road
from plant_rt.sensors import SensorConfig, Sensors
from suspension_hil.vehicle.model import QuarterCarParams, continuous_model, tyre_load_ratio
from suspension_hil.scenario import resolve
from suspension_hil.sim.lockstep import simulate

pytestmark = pytest.mark.unit


@pytest.mark.parametrize("contact, tolerance, tyre_m", [("linear", 5e-3, 1e-4),
                                                        ("unilateral", 4e-2, 2e-3)])
def test_discrete_plant_matches_scipy_continuous_simulation(contact, tolerance, tyre_m):
    """ZOH-discretised plant vs solve_ivp on eq (2), bump road (the 10 cm bump lifts the wheel)
    and a held force signal; the unilateral tyre against the continuous model with the tyre's
    force max(0, F_static + dF), which the plant holds over each step."""
    from suspension_hil.vehicle.model import static_tyre_load
    p = QuarterCarParams(ct_n_s_per_m=50.0)  # ct != 0 exercises B1's second entry
    dt, n = 1e-3, 1500
    road = parse_road("bump", 50.0, 0)
    t = np.arange(n + 1) * dt
    zr = road.heights(t)
    force = 400 * np.sign(np.sin(2 * np.pi * 3 * t[:-1]))  # piecewise constant over steps
    car = QuarterCar(p, dt, contact)
    xs = [car.x]
    for k in range(n):
        xs.append(car.step(force[k], (zr[k + 1] - zr[k]) / dt))
    xs = np.array(xs)

    ss = continuous_model(p)
    V, L, A, t0 = road.speed_mps, road.length_m, road.height_m, road.start_s
    t1 = t0 + L / V

    def zr_dot(tt):
        if t0 <= tt <= t1:
            return 0.5 * A * (2 * np.pi * V / L) * np.sin(2 * np.pi * V / L * (tt - t0))
        return 0.0

    fs = static_tyre_load(p)

    def f(tt, x):
        k = min(int(tt / dt), n - 1)
        lift = fs - (p.kt_n_per_m * x[2] + p.ct_n_s_per_m * (x[3] - zr_dot(tt)))
        g = -lift if contact == "unilateral" and lift < 0 else 0.0
        return ss.A @ x + ss.B * force[k] + ss.B1 * zr_dot(tt) + ss.G * g

    sol = solve_ivp(f, (0, t[-1]), np.zeros(4), t_eval=t, rtol=1e-9, atol=1e-12,
                    max_step=dt / 4)
    ref = sol.y.T
    scale = np.max(np.abs(ref), axis=0)
    err = np.max(np.abs(xs - ref), axis=0) / scale
    # The only approximation is the road's mean velocity per step (exact in height), and the
    # lifted tyre's correction held over the step: first order where the wheel lifts and lands
    # (2.8 % of the tyre deflection's scale, 1.3 mm, at 1 kHz: a wheel landing at ~1 m/s a
    # step early or late)
    assert np.all(err < tolerance), err
    assert np.max(np.abs(xs[:, 2] - ref[:, 2])) < tyre_m


def test_the_scalar_step_is_the_discrete_model_to_rounding():
    """The plant steps the ZOH model in plain floats; numpy's matrix products agree (the linear
    tyre: these random states are metres off the road)."""
    car = QuarterCar(QuarterCarParams(ct_n_s_per_m=30.0), 1e-3, "linear")
    m, rng = car.model, np.random.default_rng(4)
    x = rng.normal(size=4)
    car.reset(x)
    for _ in range(200):
        f, w = rng.normal() * 500, rng.normal() * 0.3
        assert np.allclose(car.outputs(f), car.ss.C @ x + car.ss.D * f, rtol=1e-12, atol=1e-15)
        x = m.Ad @ x + m.Bd * f + m.Ed * w
        assert np.allclose(car.step(f, w), x, rtol=1e-12, atol=1e-15)


def test_output_matrix_is_body_acceleration():
    p = QuarterCarParams()
    car = QuarterCar(p, 1e-3)
    car.reset(np.array([0.01, 0.2, -0.003, -0.5]))
    f = 300.0
    y = car.outputs(f)
    ss = continuous_model(p)
    xdot = ss.A @ np.array(car.x) + ss.B * f
    assert y[0] == pytest.approx(xdot[1])          # body acceleration
    assert y[1] == pytest.approx(0.01) and y[2] == pytest.approx(-0.003)


def test_tyre_load_ratio_is_minus_one_when_the_static_load_is_lost():
    p = QuarterCarParams()
    static = (p.ms_kg + p.mu_kg) * 9.81 / p.kt_n_per_m
    lifted = np.array([[0.0, 0.0, static, 0.0]])          # tyre extended by its static deflection
    assert tyre_load_ratio(p, lifted, 0.0)[0] == pytest.approx(-1.0)
    assert tyre_load_ratio(p, -lifted, 0.0)[0] == pytest.approx(1.0)   # compressed as much


def test_tyre_damping_adds_its_force_when_ct_is_set():
    p = QuarterCarParams(ct_n_s_per_m=200.0)
    x = np.array([[0.0, 0.0, 0.0, 0.5]])                 # wheel rising at 0.5 m/s on a flat road
    f_static = (p.ms_kg + p.mu_kg) * 9.81
    assert tyre_load_ratio(p, x, 0.0)[0] == pytest.approx(-200.0 * 0.5 / f_static)
    assert tyre_load_ratio(p, x, 0.5)[0] == 0.0           # road rising with it: no damper force


def test_the_tyre_metrics_tell_compression_from_unloading():
    """ISO C, seed 1, passive: the largest |dF| is a compression peak; the largest unloading,
    which says whether the wheel lifts, is smaller."""
    from suspension_hil.scenario import resolve
    from suspension_hil.sim.lockstep import simulate
    from suspension_hil.sim.metrics import scenario_metrics
    s = resolve({"run": {"duration_s": 10.0, "seed": 1}, "plant": {"road": "iso8608:C"},
                 "controller": {"law": "passive"}})
    tr = simulate(s)
    m = scenario_metrics(tr, s)
    assert m["tyre_load_ratio_max"] == pytest.approx(np.max(tr.tyre_load_ratio), rel=1e-12)
    assert m["tyre_load_ratio_max"] == pytest.approx(0.999, abs=1e-3)      # compression
    assert m["tyre_unloading_max"] == pytest.approx(0.738, abs=1e-3)      # the wheel stays down
    assert m["tyre_liftoff_fraction"] == 0.0
    assert m["tyre_load_ratio_rms"] == pytest.approx(np.sqrt(np.mean(tr.tyre_load_ratio ** 2)))


def test_sensors_quantize_clip_and_flag():
    cfg = SensorConfig()
    s = Sensors(cfg, seed=3)
    y, flags = s.measure(np.array([100.0, 0.01, 0.0]))   # acc beyond 50 m/s^2 full scale
    y = np.array(y)
    assert y[0] == pytest.approx(50.0, abs=cfg.body_acc.lsb)
    assert s.clipped.tolist() == [1, 0, 0]
    assert flags == 0b001                               # this sample's flags, as sent on CAN
    _, flags = s.measure(np.array([0.0, 0.01, 0.0]))
    assert flags == 0 and s.clipped.tolist() == [1, 0, 0]
    lsb = np.array([c.lsb for c in cfg.channels()])
    assert np.allclose(np.round(y / lsb) * lsb, y)


def test_sensor_noise_is_seeded_and_has_the_configured_std():
    a = Sensors(SensorConfig(), seed=5)
    b = Sensors(SensorConfig(), seed=5)
    ya = np.array([a.measure(np.zeros(3))[0] for _ in range(4000)])
    yb = np.array([b.measure(np.zeros(3))[0] for _ in range(4000)])
    assert np.array_equal(ya, yb)
    assert np.std(ya[:, 0]) == pytest.approx(0.05, rel=0.08)


def test_actuator_limits_force_and_rate_and_lags():
    act = Actuator(ActuatorConfig(force_limit_n=1000, rate_limit_n_per_s=1e5), 1e-3)
    forces = [act.step(5000.0) for _ in range(20)]
    assert forces[0] == pytest.approx(100.0)           # 1e5 N/s * 1 ms
    assert max(forces) == 1000.0 and act.saturated > 0
    lag = Actuator(ActuatorConfig(lag_s=0.01, rate_limit_n_per_s=1e9), 1e-3)
    f = [lag.step(100.0) for _ in range(10)]
    assert f[-1] == pytest.approx(100 * (1 - np.exp(-0.01 / 0.01)), rel=1e-6)


def test_the_tyre_pushes_and_never_pulls_and_a_step_down_lifts_the_wheel():
    """Off a 5 cm kerb at 80 km/h: the unilateral tyre's load never goes below 0 (ratio -1) and
    the lift-off metrics count the flight; the paper's linear tyre pulls the wheel back (its
    unloading past 1 is a state no tyre can be in) and lands it sooner."""
    from suspension_hil.scenario import resolve
    from suspension_hil.sim.lockstep import simulate_objects
    from suspension_hil.sim.metrics import scenario_metrics
    runs = {}
    for contact in ("unilateral", "linear"):
        s = resolve({"run": {"duration_s": 2.0}, "plant": {"road": "step:-0.05",
                                                          "speed_kmh": 80.0,
                                                          "tyre_contact": contact},
                     "controller": {"law": "passive"}})
        tr = simulate_objects(s)
        runs[contact] = (tr, scenario_metrics(tr, s))
    tr, m = runs["unilateral"]
    assert tr.tyre_load_ratio.min() == -1.0 and m["tyre_unloading_max"] == 1.0
    assert m["tyre_liftoff_events"] >= 1 and m["tyre_liftoff_time_s"] > 0.01
    assert m["tyre_liftoff_longest_s"] <= m["tyre_liftoff_time_s"]
    lin_tr, lin = runs["linear"]
    assert lin["tyre_unloading_max"] > 2.0                       # the linear tyre's pull
    assert lin["tyre_liftoff_longest_s"] < m["tyre_liftoff_longest_s"]   # pulled back sooner
    before = tr.x[:400]                                          # on the road: the same car
    np.testing.assert_array_equal(before, lin_tr.x[:400])


def test_liftoff_counts_each_flight_and_its_length():
    from suspension_hil.sim.metrics import liftoff
    ratio = np.array([0, -1, -1, 0, 0, -1, -1, -1, 0.5, -1.0])
    # 10 ms at 36 km/h is 0.1 m: 3 flights are 30 000 per km, their 6 ms 60 s per km
    m = liftoff(ratio, 1000.0, 36.0)
    assert m == pytest.approx({"tyre_liftoff_events": 3.0, "tyre_liftoff_time_s": 0.006,
                               "tyre_liftoff_longest_s": 0.003,
                               "tyre_liftoff_events_per_km": 30000.0,
                               "tyre_liftoff_s_per_km": 60.0}, rel=1e-12)
    # the same road twice as long, with the same flights per metre: the rates stay
    long = liftoff(np.concatenate([ratio, ratio]), 1000.0, 36.0)
    assert long["tyre_liftoff_events"] == 6.0
    assert long["tyre_liftoff_events_per_km"] == pytest.approx(m["tyre_liftoff_events_per_km"])


def test_bump_stops_push_back_only_beyond_their_clearance_and_progressively():
    from suspension_hil.kernel import bump_stop_force
    k = 1.25e7
    assert bump_stop_force(0.079, 0.08, k) == 0.0 and bump_stop_force(-0.08, 0.08, k) == 0.0
    assert bump_stop_force(0.10, 0.08, k) == pytest.approx(-5000.0)     # against the travel
    assert bump_stop_force(-0.10, 0.08, k) == pytest.approx(5000.0)
    assert bump_stop_force(0.12, 0.08, k) == pytest.approx(4 * bump_stop_force(0.10, 0.08, k))


def test_with_bump_stops_the_bump_costs_force_not_travel():
    """Passive over the paper's bump passes 0.08 m of travel; with the stops there the travel
    beyond it is bought with body acceleration, and until the first touch the car is the
    same bit for bit."""
    def run(enabled):
        s = resolve({"run": {"duration_s": 3.0, "seed": 1}, "plant": {
            "road": "bump", "bump_stop": {"enabled": enabled, "clearance_m": 0.08}},
            "controller": {"law": "passive"}})
        return simulate(s)
    free, stopped = run(False), run(True)
    first = int(np.argmax(np.abs(free.x[:, 0]) > 0.08))
    assert first > 0 and np.abs(free.x[:, 0]).max() > 0.10
    np.testing.assert_array_equal(stopped.x[:first + 1], free.x[:first + 1])
    assert np.abs(stopped.x[:, 0]).max() < np.abs(free.x[:, 0]).max() - 0.004
    assert np.abs(stopped.y_true[:, 0]).max() > 1.5 * np.abs(free.y_true[:, 0]).max()
