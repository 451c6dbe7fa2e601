import numpy as np
import pytest
from hypothesis import given, strategies as st

import control
from controller_rt import design
from controller_rt.controller import ControllerConfig, build_controller
from controller_rt.fuzzy import FuzzySwitching
from controller_rt.kalman import KalmanFilter
from suspension_hil.scenario import resolve
from suspension_hil.sim.lockstep import simulate
from suspension_hil.vehicle.model import QuarterCarParams, continuous_model, discretise

pytestmark = pytest.mark.unit


def test_lqr_gain_matches_python_control_and_the_paper_but_k4():
    ss = continuous_model(QuarterCarParams())
    k = design.paper_lqr_gain(ss)
    ref, _, _ = control.lqr(ss.A, ss.B.reshape(4, 1), 1e4 * np.eye(4), 1e-4)
    assert np.allclose(k, np.asarray(ref).ravel())
    printed = np.array(design.PAPER_PRINTED_GAIN)
    assert np.allclose(k[:3], printed[:3], rtol=2e-3)
    assert k[3] == pytest.approx(-printed[3], rel=2e-3)       # the printed sign is wrong
    assert np.all(np.linalg.eigvals(ss.A - np.outer(ss.B, k)).real < 0)
    assert np.any(np.linalg.eigvals(ss.A - np.outer(ss.B, printed)).real > 0)


def test_kalman_filter_converges_on_a_noisy_run(scenario):
    s = scenario(road="iso8608:C", law="passive", duration=4.0)
    tr = simulate(s)
    err = tr.x_hat - tr.x
    kf = build_controller(s.controller).kf
    # After one second the error is at (or below) the level the filter's covariance predicts.
    steady = err[1000:]
    predicted = np.sqrt(np.diag(kf.P_post))
    ratio = np.std(steady, axis=0) / predicted
    # Never overconfident; conservative where the 50 N of unmodelled force never came.
    assert np.all(ratio < 2.0) and np.all(ratio > 0.1), ratio
    # ... and far below the signals themselves.
    assert np.all(np.std(steady, axis=0) < 0.2 * np.std(tr.x[1000:], axis=0))


def test_kalman_filter_recovers_from_a_wrong_initial_state():
    """Fast in every observable direction; the car and road rising together (x2 = x4, the
    road velocity w = x2) is an equilibrium only the zero-mean road prior pulls back, slowly."""
    kf = build_controller(ControllerConfig(law="passive")).kf   # the designed Q and R
    m = kf.model
    kf.reset(np.array([0.05, 0.5, 0.01, -1.0]))
    x = np.zeros(4)
    for _ in range(1000):          # one second
        kf.update(m.C @ x, 0.0)
        kf.predict(0.0)
    assert abs(kf.x[0]) < 1e-3 and abs(kf.x[2]) < 1e-3 and abs(kf.x[1] - kf.x[3]) < 1e-2
    slow = np.max(np.abs(np.linalg.eigvals((np.eye(4) - kf.K @ m.C) @ m.Ad)))
    assert slow < 1.0
    for _ in range(40000):
        kf.update(m.C @ x, 0.0)
        kf.predict(0.0)
    assert np.max(np.abs(kf.x)) < 1e-2


def test_missing_measurement_carries_the_prediction_forward():
    m = discretise(continuous_model(QuarterCarParams()), 1e-3)
    kf = KalmanFilter(m, np.eye(4) * 1e-6, np.eye(3) * 1e-4)
    kf.reset(np.array([0.01, 0.1, 0.0, 0.0]))
    prior = kf.x
    assert np.array_equal(kf.update(None, 100.0), prior)
    assert np.allclose(kf.predict(100.0), m.Ad @ prior + m.Bd * 100.0)


@given(st.floats(-10, 10, allow_nan=False), st.floats(0.01, 5), st.floats(0.1, 10))
def test_fuzzy_term_reduces_to_saturation(sigma, phi, w):
    fz = FuzzySwitching(phi, w)
    assert fz(sigma) == pytest.approx(-w * np.clip(sigma / phi, -1, 1), abs=1e-12)
    assert sum(fz.memberships(sigma)) == pytest.approx(1.0)


def test_fapismc_designed_keeps_sigma_inside_its_boundary_layer(scenario):
    s = scenario(road="iso8608:C", law="fapismc-designed", duration=4.0)
    tr = simulate(s)
    phi = s.controller.fapismc_designed.phi
    assert np.max(np.abs(tr.sigma[50:])) < phi


def test_integral_surface_makes_the_equivalent_control_the_comfort_lqr():
    cfg = ControllerConfig(law="fapismc-designed")
    ss = continuous_model(cfg.params)
    m = discretise(ss, 1e-3)
    K = design.comfort_lqr_gain(m, cfg.params, cfg.comfort)
    a1, a2 = design.integral_sliding_surface(m, ss, K)
    assert a1 @ ss.B1 == pytest.approx(0.0, abs=1e-12)   # the road does not drive sigma
    x = np.array([0.01, -0.2, 0.003, 0.4])
    law = build_controller(cfg).law
    law.k_hat = 0.0                                        # no switching: u = u_eq
    assert law.step(x, np.zeros(3)) == pytest.approx(-K @ x, rel=1e-9)


def test_literal_adaptation_only_grows_and_bounded_stays_capped(scenario):
    lit = simulate(scenario(law="fapismc-paper", duration=2.0))
    assert np.all(np.diff(lit.k_hat) >= 0) and lit.k_hat[-1] > lit.k_hat[0]
    bounded = scenario(law="fapismc-paper", duration=2.0, controller={
        "fapismc_paper": {"adaptation": {"bounded": True, "k_max": 0.06}}})
    b = simulate(bounded)
    assert np.max(b.k_hat) <= 0.06 + 1e-12


@pytest.mark.parametrize("law", ["skyhook", "lqr-comfort", "fapismc-designed", "fapismc-preview"])
def test_a_wheel_that_flies_over_the_bump_leaves_no_law_latched(law):
    """On the unilateral tyre the bump throws the wheel off the road. The filter predicts the
    flight with the plant's tyre, and the sliding laws anchor anew in flight and at their
    limit; with the filter's linear tyre and no anti-windup the same run holds the actuator
    near its limit for seconds (the filter reads the flight as body and wheel moving
    together, and the integral and k_hat remember it)."""
    def run(fixed):
        ctrl = {"law": law}
        if not fixed:
            ctrl["kalman"] = {"tyre_contact": "linear"}
            ctrl["fapismc_designed"] = {"anti_windup": False}
        s = resolve({"run": {"duration_s": 3.0, "seed": 1},
                     "plant": {"road": "bump", "tyre_contact": "unilateral"},
                     "controller": ctrl})
        tr = simulate(s)
        assert tr.tyre_load_ratio.min() == -1.0            # the wheel did leave the road
        late = tr.t >= 2.0
        return (float(np.sqrt(np.mean(tr.force[late] ** 2))),
                float(np.abs(tr.x_hat[late, 1] - tr.x[late, 1]).max()))
    force_rms, vel_error = run(fixed=True)
    assert force_rms < 150.0 and vel_error < 0.05, (force_rms, vel_error)
    old_force_rms, old_vel_error = run(fixed=False)
    assert old_force_rms > 1000.0 and old_vel_error > 0.3, (old_force_rms, old_vel_error)
